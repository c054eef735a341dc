"""GSNet ("GSNet: Model Reconstruction Network for Category-level 6D Object Pose and Size
Estimation"): RGB + points + a category prior; reconstructs the instance model M (NOCS) and a
correspondence matrix A so that the NOCS of the observed points is ``P = A M`` (Eq. 2); the
pose comes from RANSAC + Umeyama on (P, points). No public code and no widths: a documented
re-design on SPD's skeleton (Tian et al., ECCV 2020), which the paper follows for the
symmetric loss; every choice is listed in ``GSNet.departures``.

- Instance branch: a CNN (dilated ResNet-18 + PSP, 32-d per pixel) at the chosen pixels; on
  the centred points a 3D graph conv pair (HS-Pose's surface conv + graph conv,
  :mod:`training.models.gcn3d`) and the spherical substitute :class:`SphericalGridConv`; a
  DenseFusion-style fusion (per-point concat -> 1x1 convs -> average-pooled global feature).
- Prior branch: the same graph and spherical convs on the prior points ``prior`` (B, P, 3)
  NOCS; 1x1 convs -> global feature.
- Heads (SPD): A = softmax over the prior points of an MLP on [instance local, instance
  global, prior global]; deformation D = MLP on [prior local, prior global, instance global];
  ``M = prior + D``; ``P = A M``. As SPD's, the last layer of each head is per category (it
  outputs one slice per category and the instance's own is kept; ``per_category_heads``).
- Loss (Eq. 5): 5 x Chamfer(M, model points) (Eq. 3, squared distances, both directions
  averaged) + 1 x correspondence smooth-L1 with threshold 0.1 (Eq. 4); for y-symmetric
  instances against the ground-truth NOCS rotated about y by the best-matching angle, so any
  y rotation of the ground truth costs the same.
- ``forward`` also returns R, t, size fitted (no grad) by RANSAC + Umeyama on (P, points):
  ``X_cam = s R X_nocs + t``, then refined by similarity ICP of the points to M (a stated
  departure: ``A M`` is shrunk towards the centre, which inflates Umeyama's scale); size =
  s * 2 * the 98th percentile of |M| per axis (SPD's max, robust to M's stray points).
- The prior is SPD's, not GSNet's own: the paper trains a prior autoencoder of its own (3D
  graph conv + point network); here ``batch["prior"]`` comes from :mod:`training.priors`
  (``mean_embedding``: SPD's autoencoder decoding the category's mean embedding, the gpu recipe;
  ``medoid``: the category's most central training model, the cpu recipe), a stated departure.
"""
from __future__ import annotations

import itertools
import math

import torch
from pydantic import Field
from torch import nn
from torch.nn import functional as F

from nocsforge_core.config import StrictModel
from nocsforge_core.categories import SYMMETRIC_IDS
from training.models.base import N_CLASSES, PoseModel, symmetric_mask
from training.models.gcn3d import GraphConv, SurfaceConv, conv_points
from training.models.pose_fit import fit_poses, points_seed, refine_to_model, umeyama_batch
from training.models.resnet_psp import ResNetPSP


class GSNetConfig(StrictModel):
    """Hyper-parameters of :class:`GSNet` (the paper gives none: SPD-sized defaults)."""

    n_prior: int = Field(1024, ge=8, description="prior / reconstructed model points")
    rgb_dim: int = Field(32, ge=4)
    cnn_base: int = Field(64, ge=4)
    psp_channels: int = Field(512, ge=16)
    gcn_dims: tuple[int, int] = (64, 128)
    supports: int = Field(7, ge=1)
    neighbours: int = Field(20, ge=2)
    sph_dim: int = Field(64, ge=4)
    sph_grid: tuple[int, int] = Field((16, 32), description="latitude x longitude cells")
    local_dim: int = Field(256, ge=8)
    global_dim: int = Field(1024, ge=8)
    head_dims: tuple[int, int] = (512, 256)
    per_category_heads: bool = Field(True, description="SPD's per-category last layers of the assignment and "
                                     "deformation heads (False: one shared head for all categories)")
    w_chamfer: float = Field(5.0, ge=0)
    w_corr: float = Field(1.0, ge=0)
    corr_beta: float = Field(0.1, gt=0)
    ransac: bool = Field(True, description="RANSAC around Umeyama (False: plain Umeyama on all points)")
    refine_iters: int = Field(20, ge=0, description="similarity ICP iterations of the points to M after "
                              "RANSAC (prediction only; 0: the paper's RANSAC + Umeyama alone)")
    extent_quantile: float = Field(0.98, gt=0.5, le=1.0, description="size = s * 2 * this quantile of |M| per "
                                   "axis (1.0: SPD's max)")


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B,) Chamfer distance of Eq. 3 between point sets a (B, n, 3) and b (B, m, 3): squared
    nearest distances, each direction averaged (as SPD's implementation)."""
    d = torch.cdist(a, b).square()
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


class SphericalGridConv(nn.Module):
    """Stand-in for the paper's (unspecified) spherical convolution.

    Centred points are binned by direction on a latitude x longitude grid; a point MLP of
    (cos latitude, radius) is max-pooled into the cells; two 3x3 convs run on the grid with
    circular padding in longitude and edge padding in latitude; each point reads its cell back
    and concatenates its own feature. So the features are invariant to rotations about y by
    whole longitude cells (the rotation invariance the paper asks of its spherical branch, on a
    discrete grid). Input (B, N, 3) (centred, any scale), output (B, N, c_out).
    """

    def __init__(self, c_out: int, grid: tuple[int, int], hidden: int | None = None) -> None:
        super().__init__()
        self.lat, self.lon = grid
        h = hidden or c_out
        self.point = nn.Sequential(nn.Linear(2, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU())
        self.convs = nn.ModuleList([nn.Conv2d(h, h, 3), nn.Conv2d(h, h, 3)])
        self.out = nn.Linear(2 * h, c_out)

    def cells(self, pts: torch.Tensor) -> torch.Tensor:
        r = pts.norm(dim=-1).clamp_min(1e-9)
        lat = torch.acos((pts[..., 1] / r).clamp(-1, 1))  # from +y (NOCS up)
        lon = torch.atan2(pts[..., 2], pts[..., 0]) + math.pi
        i = (lat / math.pi * self.lat).long().clamp(0, self.lat - 1)
        j = (lon / (2 * math.pi) * self.lon).long().clamp(0, self.lon - 1)
        return i * self.lon + j

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        B, _N, _ = pts.shape
        r = pts.norm(dim=-1, keepdim=True)
        f = self.point(torch.cat([pts[..., 1:2] / r.clamp_min(1e-9), r], dim=-1))  # (B, N, h) >= 0
        cell = self.cells(pts)
        grid = torch.zeros(B, self.lat * self.lon, f.shape[-1], device=f.device, dtype=f.dtype)
        grid = grid.scatter_reduce(1, cell[..., None].expand_as(f), f, reduce="amax", include_self=True)
        g = grid.transpose(1, 2).reshape(B, -1, self.lat, self.lon)
        for conv in self.convs:
            g = F.pad(g, (1, 1, 0, 0), mode="circular")
            g = torch.relu(conv(F.pad(g, (0, 0, 1, 1), mode="replicate")))
        back = torch.gather(g.flatten(2), 2, cell[:, None].expand(-1, g.shape[1], -1)).transpose(1, 2)
        return self.out(torch.cat([f, back], dim=-1))


class GeometryBranch(nn.Module):
    """Graph convs + spherical substitute on centred points -> (B, N, gcn_dims[1] + sph_dim)."""

    def __init__(self, cfg: GSNetConfig) -> None:
        super().__init__()
        self.k = cfg.neighbours
        self.surface = SurfaceConv(cfg.gcn_dims[0], cfg.supports)
        self.conv = GraphConv(cfg.gcn_dims[0], cfg.gcn_dims[1], cfg.supports)
        self.bn = nn.BatchNorm1d(cfg.gcn_dims[1])
        self.sph = SphericalGridConv(cfg.sph_dim, cfg.sph_grid)

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        f0 = torch.relu(self.surface(pts, self.k))
        f1 = torch.relu(conv_points(self.bn, self.conv(pts, f0, self.k)))
        return torch.cat([f1, self.sph(pts)], dim=-1)


def conv_mlp(dims: list[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(dims)):
        layers.append(nn.Conv1d(a, b, 1))
        if i < len(dims) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class GSNet(PoseModel):
    """GSNet: instance (RGB + points) and prior features -> A, M; NOCS = A M; RANSAC-Umeyama pose."""

    Config = GSNetConfig
    needs_rgb = True
    needs_prior = True
    needs_model_points = True
    symmetric_ids = SYMMETRIC_IDS
    reference = "GSNet: Model Reconstruction Network for Category-level 6D Object Pose and Size Estimation " \
                "(no public code); skeleton of SPD (Tian et al., ECCV 2020)"
    faithful = "partial"
    departures = (
        ("spherical convolution (unspecified in the paper) replaced by SphericalGridConv: points binned on a "
        "16x32 latitude/longitude grid, 2D convs with circular longitude padding; invariant to y rotations by whole "
        "cells only, not a true SO(3) spherical convolution"),
        "no spherical convolution on the RGB patch: RGB features are the CNN's only",
        ("all widths are SPD's where SPD has the part (32-d colour, 1024-d globals, heads 512-256), chosen "
        "elsewhere (graph convs 64/128, spherical 64); the paper gives none"),
        ("fusion: per-point concat of colour and geometry, 1x1 convs to 256, average-pooled 1024-d global "
        "(DenseFusion-style, as SPD)"),
        ("symmetric instances: the correspondence term aligns the ground-truth NOCS about y to the prediction "
        "(closed-form best angle) rather than SPD's re-alignment from the ground-truth rotation"),
        ("the prior is SPD's (training.priors: mean_embedding, SPD's autoencoder decoding the category's mean "
        "embedding, in the gpu recipe), not GSNet's own graph-conv prior autoencoder, which is not implemented; "
        "the cpu recipe uses the medoid prior (the most central training model per category, SGPA's "
        "nearest-neighbour ablation): data.prior.kind"),
        ("the cpu recipe shares the heads' last layers across categories (per_category_heads: false, the setting "
        "its README row was measured with); the default and the gpu recipe have SPD's per-category heads"),
        ("size = s * 2 * the 98th percentile of |M| per axis of the reconstructed model (SPD's rule is the max; "
         "the paper does not say): a few stray points of M inflated SPD's max by 1.13x (median, cpu recipe)"),
        ("at prediction the RANSAC + Umeyama pose is refined by 20 iterations of similarity ICP of the observed "
         "points to M (nearest 90 % of pairs): the soft correspondences A M are shrunk towards the centre (spread "
         "0.75 of the ground truth's), which made Umeyama's scale 1.33x too large; the paper uses RANSAC + "
         "Umeyama alone (refine_iters: 0, extent_quantile: 1.0); its settings were chosen on the quick "
         "dataset's val split"),
        ("the gpu recipe is SPD's (batch 32, 75k steps, lr x0.6 / 0.3 / 0.1 / 0.01 after 15k / 30k / 45k / 60k): "
        "GSNet publishes none"),
    )

    def __init__(self, config: GSNetConfig | None = None, **params) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else GSNetConfig(**params)
        geo = cfg.gcn_dims[1] + cfg.sph_dim
        self.cnn = ResNetPSP(cfg.rgb_dim, cfg.cnn_base, cfg.psp_channels)
        self.inst_geo = GeometryBranch(cfg)
        self.prior_geo = GeometryBranch(cfg)
        self.inst_local = conv_mlp([geo + cfg.rgb_dim, cfg.local_dim])
        self.inst_global = conv_mlp([cfg.local_dim, 512, cfg.global_dim])
        self.prior_local = conv_mlp([geo, cfg.local_dim])
        self.prior_global = conv_mlp([cfg.local_dim, 512, cfg.global_dim])
        h = cfg.head_dims
        self.n_heads = N_CLASSES if cfg.per_category_heads else 1
        self.assign = conv_mlp([cfg.local_dim + 2 * cfg.global_dim, h[0], h[1], self.n_heads * cfg.n_prior],
                               last_act=False)
        self.deform = conv_mlp([cfg.local_dim + 2 * cfg.global_dim, h[0], h[1], self.n_heads * 3], last_act=False)
        nn.init.normal_(self.deform[-1].weight, 0.0, 1e-4)  # start at the prior (as SPD)
        nn.init.zeros_(self.deform[-1].bias)
        self.feature_dim = cfg.global_dim

    def _features(self, batch: dict) -> tuple[torch.Tensor, ...]:
        points, prior = batch["points"], batch["prior"]
        if prior.shape[1] != self.config.n_prior:
            raise ValueError(f"batch['prior'] must have n_prior={self.config.n_prior} points, got {prior.shape[1]}")
        centred = points - points.mean(dim=1, keepdim=True)
        fmap = self.cnn(batch["rgb"]).flatten(2)
        rgb = torch.gather(fmap, 2, batch["choose"][:, None].expand(-1, fmap.shape[1], -1))  # (B, C, N)
        inst = self.inst_local(torch.cat([self.inst_geo(centred).transpose(1, 2), rgb], dim=1))
        inst_g = self.inst_global(inst).mean(dim=2, keepdim=True)
        pri = self.prior_local(self.prior_geo(prior).transpose(1, 2))
        pri_g = self.prior_global(pri).mean(dim=2, keepdim=True)
        return inst, inst_g, pri, pri_g

    def encode(self, batch: dict) -> torch.Tensor:
        """(B, global_dim): the instance's average-pooled global feature."""
        return self._features(batch)[1][..., 0]

    def forward(self, batch: dict) -> dict:
        inst, inst_g, pri, pri_g = self._features(batch)
        N, P = inst.shape[2], pri.shape[2]
        a_in = torch.cat([inst, inst_g.expand(-1, -1, N), pri_g.expand(-1, -1, N)], dim=1)
        A = torch.softmax(self._own_head(self.assign(a_in), batch["cls_id"]).transpose(1, 2), dim=-1)  # (B, N, P)
        d_in = torch.cat([pri, pri_g.expand(-1, -1, P), inst_g.expand(-1, -1, P)], dim=1)
        M = batch["prior"] + self._own_head(self.deform(d_in), batch["cls_id"]).transpose(1, 2)
        nocs = A @ M
        R, t, size = self.fit_pose(nocs.detach(), batch["points"], M.detach())
        return {"R": R, "t": t, "size": size, "nocs": nocs, "A": A, "M": M}

    def _own_head(self, out: torch.Tensor, cls_id: torch.Tensor) -> torch.Tensor:
        """(B, C, L) of a head's (B, n_heads * C, L) output: the instance's category's slice (SPD's
        per-category heads; the one slice when they are shared)."""
        if self.n_heads == 1:
            return out
        B, _, L = out.shape
        out = out.view(B, self.n_heads, -1, L)
        return out[torch.arange(B, device=out.device), (cls_id - 1).clamp(0, self.n_heads - 1)]

    def fit_pose(self, nocs: torch.Tensor, points: torch.Tensor, model: torch.Tensor):
        """RANSAC + Umeyama per instance (no grad): ``points ~ s R nocs + t``, then
        ``refine_iters`` of :func:`refine_to_model` against M; size = s * 2 * the
        ``extent_quantile`` of |M| per axis. RANSAC is seeded by the instance's own input
        points, so a prediction depends neither on the global RNG nor on how instances are
        batched (a study's evaluation batches across frames, ``nocsforge predict`` per frame).
        In training the batched least-squares fit alone: the losses do not use the pose, and
        RANSAC's per-instance loop was two thirds of a CPU step."""
        cfg = self.config
        extent = 2 * torch.quantile(model.abs(), cfg.extent_quantile, dim=1)
        if self.training:
            s_t, R_t, t_t = umeyama_batch(nocs, points.detach())
            return R_t, t_t, s_t[:, None] * extent
        pts = points.detach()
        seeds = [points_seed(p) for p in pts.cpu().numpy()]
        s, R, t = fit_poses(nocs.double(), pts.double(), robust=cfg.ransac, seeds=seeds)
        s, R, t = refine_to_model(s, R, t, pts, model, cfg.refine_iters)
        dt = nocs.dtype
        return R.to(dt), t.to(dt), (s[:, None] * extent).to(dt)

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Eq. 5: 5 x Chamfer(M, model points) + 1 x correspondence smooth-L1 (threshold 0.1)."""
        cfg = self.config
        sym = symmetric_mask(batch["cls_id"], batch.get("handle_visible"))
        full = F.smooth_l1_loss(pred["nocs"], batch["nocs"], beta=cfg.corr_beta, reduction="none").sum(-1).mean(-1)

        symm = F.smooth_l1_loss(pred["nocs"], align_about_y(batch["nocs"], pred["nocs"]), beta=cfg.corr_beta,
                                reduction="none").sum(-1).mean(-1)
        parts = {"chamfer": chamfer(pred["M"], batch["model_points"]).mean(),
                 "corr": torch.where(sym, symm, full).mean()}
        return cfg.w_chamfer * parts["chamfer"] + cfg.w_corr * parts["corr"], parts


@torch.no_grad()
def align_about_y(gt: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    """``gt`` (B, N, 3) NOCS rotated about NOCS y by the one angle per instance that best
    matches ``pred`` (B, N, 3) in least squares (closed form: the angle maximising
    sum <R_y gt, pred>). One rotation for all points: comparing each point's (radius, y)
    alone would let every predicted point sit anywhere on its circle, which no rigid pose
    explains (the fitted translation was then 8.9 cm off, median, on the quick dataset)."""
    num = (gt[..., 2] * pred[..., 0] - gt[..., 0] * pred[..., 2]).sum(-1)
    den = (gt[..., 0] * pred[..., 0] + gt[..., 2] * pred[..., 2]).sum(-1)
    theta = torch.atan2(num, den)[:, None]
    c, s = torch.cos(theta), torch.sin(theta)
    x = c * gt[..., 0] + s * gt[..., 2]
    z = -s * gt[..., 0] + c * gt[..., 2]
    return torch.stack([x, gt[..., 1], z], dim=-1)
