"""LA-Net (Wang, Liu, Guo, Ma, Song, "LA-Net: An End-to-End Category-Level Object Attitude
Estimation Network Based on Multi-Scale Feature Fusion and an Attention Mechanism",
Electronics 13(14) 2809, 2024), built on HS-Pose (Zheng et al., CVPR 2023; public code
github.com/Lynne-Zheng-Linfang/HS-Pose, from which the encoder, heads and losses are taken as
facts). Points only (+ the category).

Architecture (paper section 3, HS-Pose's ``FaceRecon`` / ``PoseR`` / ``PoseTs``):

- input: ``n_points`` (1028) object points in the camera frame (metres), centred at their
  mean (no scaling, as HS-Pose);
- encoder: surface graph conv (128) -> graph conv (128) -> pool /4 -> graph conv (256) ->
  graph conv (256) -> pool /4 -> **PSA** -> graph conv (512) -> **local max-pool** ->
  global max (the 512-d ``encode`` feature); 20 neighbours (capped at N/8 after the pools, as
  HS-Pose), 7 supports; BatchNorm + ReLU after the graph convs 1-3 and ReLU after the first,
  as HS-Pose. Every graph conv has HS-Pose's STE 1x1 branch **and** LA-Net's LS-Layer (a 1x1
  Conv1d with bias on the layer input, summed: ``F_out = G(F) + L(F)``, paper Eq. 6);
- PSA (paper Eqs. 7-10): S scales ``F_s = f_s(X)`` each C -> C, SE weights
  ``w_s = sigmoid(W2 relu(W1 mean_N F_s))`` (reduction r), softmax over the scales per channel,
  ``F = sum_s alpha_s * F_s``;
- per-point features of all levels copied to the input points by nearest pooled vertex,
  concatenated with the category one-hot (1286-d); two FS-Net rotation heads (Conv1d
  1286 -> 1024 -> 256, max over points, 256 -> 256 -> 4) give the y ("green") and x ("red")
  axes of R with a confidence each; a third head on features + centred points (1289-d) gives
  t as a residual to the points' mean and size as a residual to the category mean size.
- R at prediction: the two unit vectors made orthogonal in their common plane, each moved by
  a share of the correction set by the other's confidence (HS-Pose / GPV-Pose's
  ``get_vertical_rot_vec``), then ``R = [x, y, x cross y]``; for y-symmetric instances y is
  kept and x is only orthogonalised.

Losses (HS-Pose's ``fs_net_loss``, L1, HS-Pose's weights): y axis (8), x axis for
non-symmetric instances (8), orthogonality |y . x| for non-symmetric (4), confidence
``|c - exp(-13.7 |v - v_gt|^2)|`` (1), t in metres (8), size residual in metres (8).
Symmetric = the nocsforge rule (bottle, bowl, can; a mug whose handle is hidden), which is
GPV-Pose / HS-Pose's data-loader rule too.
"""
from __future__ import annotations

import math

import torch
from pydantic import Field
from torch import nn
from torch.nn import functional as F

from nocsforge_core.config import StrictModel
from training.models.base import N_CLASSES, PoseModel, symmetric_mask
from training.models.gcn3d import (
    GraphConv,
    GraphPool,
    SurfaceConv,
    conv_points,
    local_max,
    upsample_nearest,
)


class LANetConfig(StrictModel):
    """Hyper-parameters of :class:`LANet`; defaults are the paper's (and HS-Pose's)."""

    n_points: int = Field(1028, ge=16, description="points the network sees (strided subset / repeat)")
    widths: tuple[int, int, int, int, int] = (128, 128, 256, 256, 512)
    supports: int = Field(7, ge=1)
    neighbours: int = Field(20, ge=2)
    pool_rate: int = Field(4, ge=2)
    pool_neighbours: int = Field(4, ge=1)
    psa_neighbours: tuple[int, ...] = Field((1, 4, 8, 16), min_length=1,
                                            description="receptive field (nearest vertices) of each PSA scale")
    psa_reduction: int = Field(16, ge=1)
    max_pool_neighbours: int = Field(4, ge=1, description="window of the max-pool after the last graph conv")
    head_hidden: tuple[int, int] = (1024, 256)
    dropout: float = Field(0.2, ge=0, lt=1)
    w_rot_y: float = Field(8.0, ge=0)
    w_rot_x: float = Field(8.0, ge=0)
    w_rot_reg: float = Field(4.0, ge=0)
    w_conf: float = Field(1.0, ge=0)
    w_t: float = Field(8.0, ge=0)
    w_size: float = Field(8.0, ge=0)


class PointPSA(nn.Module):
    """Pyramid Split Attention (Zhang et al., EPSANet 2021) for point features, as LA-Net's
    Eqs. 7-10: S multi-scale branches, an SE weight per branch, softmax across branches.

    A point cloud has no pixel grid, so the scale of branch s is a neighbourhood: a 1x1 conv
    followed by a max over the ``neighbours[s]`` nearest vertices (1 = the point itself)."""

    def __init__(self, channels: int, neighbours: tuple[int, ...], reduction: int) -> None:
        super().__init__()
        self.neighbours = neighbours
        hidden = max(channels // reduction, 1)
        self.branches = nn.ModuleList(nn.Conv1d(channels, channels, 1) for _ in neighbours)
        self.se = nn.ModuleList(nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(), nn.Linear(hidden, channels),
                                              nn.Sigmoid()) for _ in neighbours)

    def forward(self, vertices: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        feats, weights = [], []
        for k, branch, se in zip(self.neighbours, self.branches, self.se):
            f = conv_points(branch, x)
            f = local_max(f, vertices, k)
            feats.append(f)
            weights.append(se(f.mean(dim=1)))
        alpha = torch.softmax(torch.stack(weights, 0), dim=0)  # (S, B, C)
        return sum(a[:, None, :] * f for a, f in zip(alpha, feats))


def fsnet_head(c_in: int, hidden: tuple[int, int], c_out: int, dropout: float) -> nn.ModuleDict:
    """FS-Net's pose head (HS-Pose ``Rot_green`` / ``Pose_Ts``): two 1x1 convs, a max over the
    points, a 1x1 conv, dropout, the output conv."""
    return nn.ModuleDict({
        "point": nn.Sequential(nn.Conv1d(c_in, hidden[0], 1), nn.BatchNorm1d(hidden[0]), nn.ReLU(),
                               nn.Conv1d(hidden[0], hidden[1], 1), nn.BatchNorm1d(hidden[1]), nn.ReLU()),
        "glob": nn.Sequential(nn.Conv1d(hidden[1], hidden[1], 1), nn.BatchNorm1d(hidden[1]), nn.ReLU(),
                              nn.Dropout(dropout), nn.Conv1d(hidden[1], c_out, 1)),
    })


def run_head(head: nn.ModuleDict, x: torch.Tensor) -> torch.Tensor:
    """x (B, N, C) -> (B, c_out)."""
    h = head["point"](x.transpose(1, 2)).amax(dim=2, keepdim=True)
    return head["glob"](h)[..., 0]


def confident_orthogonal(y: torch.Tensor, x: torch.Tensor, c_y: torch.Tensor, c_x: torch.Tensor,
                         keep_y: torch.Tensor) -> torch.Tensor:
    """R (B, 3, 3) from unit y and x axes (B, 3) and their confidences (B,).

    In the plane of y and x, both move (in opposite senses) so that they become orthogonal;
    y takes the share ``c_x / (c_x + c_y)`` of the correction (the less confident vector moves
    more). ``keep_y`` (B,) bool: y stays (symmetric instances). Columns (x, y, x cross y).
    """
    cos = (y * x).sum(-1).clamp(-1 + 1e-6, 1 - 1e-6)
    phi = torch.acos(cos)
    u = F.normalize(x - cos[:, None] * y, dim=-1, eps=1e-8)
    share_y = torch.where(keep_y, torch.zeros_like(c_y), c_x / (c_x + c_y + 1e-8))
    corr = math.pi / 2 - phi
    a_y = -corr * share_y
    a_x = phi + corr * (1 - share_y)
    y2 = torch.cos(a_y)[:, None] * y + torch.sin(a_y)[:, None] * u
    x2 = torch.cos(a_x)[:, None] * y + torch.sin(a_x)[:, None] * u
    return torch.stack([x2, y2, torch.cross(x2, y2, dim=-1)], dim=-1)


class LANet(PoseModel):
    """LA-Net: HS-Pose's 3D graph-conv encoder + LS-Layer + PSA + max-pool, decoupled rotation.

    Reads ``points`` (B, N, 3) camera metres and ``cls_id``; the loss reads ``R``, ``t``,
    ``size``, ``handle_visible``. See the module docstring for the architecture and losses.
    """

    Config = LANetConfig
    reference = ("Wang et al., LA-Net, Electronics 13(14) 2809, 2024; built on HS-Pose (Zheng et al., CVPR 2023, "
                 "github.com/Lynne-Zheng-Linfang/HS-Pose)")
    faithful = "partial"
    departures = (
        ("LS-Layer: a Conv1d(k=1, bias) on each graph conv's input summed with its output, added beside HS-Pose's "
        "STE branch (the paper does not say whether it replaces it; both linear, so it mainly adds a bias)"),
        ("PSA scales are point neighbourhoods (1x1 conv + max over 1/4/8/16 nearest vertices), not 2D kernels "
        "3/5/7/9; reduction 16; applied after the second pool without a residual; the spatial/channel attention "
        "of the paper's Fig. 6 is not added (its Eqs. 7-10 are what is implemented)"),
        ("Max-Pooling at the last graph conv: a max over each vertex's 4 nearest vertices before HS-Pose's global "
        "max (the paper gives no window)"),
        ("losses: HS-Pose's fs_net_loss terms only (rotation y/x, orthogonality, confidence, t, size); GPV-Pose's "
        "geometric losses (face reconstruction, point matching, symmetry, box) and their training-only heads "
        "(recon_head, face_head) are left out"),
        ("graph pooling keeps every 4th vertex at evaluation (HS-Pose: random also at test) for deterministic "
        "predictions"),
        ("optimiser: Ranger as RAdam + Lookahead (k 6, alpha 0.5) with lessw2020's betas 0.95 / 0.999 and eps 1e-5, "
        "without Ranger's gradient centralisation (training.optim)"),
        ("gpu recipes: the cosine decay starts at 28 % of the run as LA-Net's text says; HS-Pose's code starts it at "
        "72 % (schedule.anneal_start: 0.72)"),
        ("gpu recipes: HS-Pose's 2-D mask augmentation (erosion of the detection mask before back-projection) is "
        "not applied, as training reads cached back-projected points; its box scale, R/t, box cage and point "
        "noise are on"),
        ("cpu recipe: lr 1e-3, 256 points, widths /8, 2,120 steps, box scale and R/t augmentation only, cosine from "
        "72 %, trained on the quick dataset's train split (the gpu recipes train CAMERA25 and REAL275 separately)"),
    )

    def __init__(self, config: LANetConfig | None = None, **params) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else LANetConfig(**params)
        w = cfg.widths
        self.conv0 = SurfaceConv(w[0], cfg.supports)
        self.conv1 = GraphConv(w[0], w[1], cfg.supports)
        self.conv2 = GraphConv(w[1], w[2], cfg.supports)
        self.conv3 = GraphConv(w[2], w[3], cfg.supports)
        self.conv4 = GraphConv(w[3], w[4], cfg.supports)
        # LS-Layer: the parallel linear branch of each graph conv.
        self.ls = nn.ModuleList(nn.Conv1d(c_in, c_out, 1) for c_in, c_out in zip((3, *w[:4]), w))
        self.bn = nn.ModuleList(nn.BatchNorm1d(c) for c in w[1:4])
        self.pool1 = GraphPool(cfg.pool_rate, cfg.pool_neighbours)
        self.pool2 = GraphPool(cfg.pool_rate, cfg.pool_neighbours)
        self.psa = PointPSA(w[3], cfg.psa_neighbours, cfg.psa_reduction)
        self.feature_dim = w[4]
        fused = sum(w) + N_CLASSES
        self.rot_y = fsnet_head(fused, cfg.head_hidden, 4, cfg.dropout)
        self.rot_x = fsnet_head(fused, cfg.head_hidden, 4, cfg.dropout)
        self.ts = fsnet_head(fused + 3, cfg.head_hidden, 6, cfg.dropout)

    def _sample(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"batch['points'] must be (B, N, 3), got {tuple(points.shape)}")
        n = points.shape[1]
        if n == self.config.n_points:
            return points
        # Strided (repeating when fewer): spatially even for any point order.
        idx = torch.linspace(0, n - 1, self.config.n_points, device=points.device).round().long()
        return points[:, idx]

    def _features(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(per-point fused features (B, N, 1286), global feature (B, 512), centred points, mean)."""
        cfg = self.config
        pts = self._sample(batch["points"])
        mean = pts.mean(dim=1)
        v0 = pts - mean[:, None]
        k = cfg.neighbours
        fm0 = torch.relu(self.conv0(v0, k) + conv_points(self.ls[0], v0))
        fm1 = torch.relu(conv_points(self.bn[0], self.conv1(v0, fm0, k) + conv_points(self.ls[1], fm0)))
        v1, p1 = self.pool1(v0, fm1)
        k1 = max(min(k, v1.shape[1] // 8), 1)
        fm2 = torch.relu(conv_points(self.bn[1], self.conv2(v1, p1, k1) + conv_points(self.ls[2], p1)))
        fm3 = torch.relu(conv_points(self.bn[2], self.conv3(v1, fm2, k1) + conv_points(self.ls[3], fm2)))
        v2, p2 = self.pool2(v1, fm3)
        p2 = self.psa(v2, p2)
        k2 = max(min(k, v2.shape[1] // 8), 1)
        fm4 = self.conv4(v2, p2, k2) + conv_points(self.ls[4], p2)
        fm4 = local_max(fm4, v2, cfg.max_pool_neighbours)
        g = fm4.amax(dim=1)
        one_hot = F.one_hot(batch["cls_id"] - 1, N_CLASSES).to(v0.dtype)[:, None].expand(-1, v0.shape[1], -1)
        feat = torch.cat([fm0, fm1, upsample_nearest(fm2, v0, v1), upsample_nearest(fm3, v0, v1),
                          upsample_nearest(fm4, v0, v2), one_hot], dim=-1)
        return feat, g, v0, mean

    def encode(self, batch: dict) -> torch.Tensor:
        """The global feature (B, 512): the max over vertices after the last graph conv."""
        return self._features(batch)[1]

    def forward(self, batch: dict) -> dict:
        feat, _, v0, mean = self._features(batch)
        gy, gx = run_head(self.rot_y, feat), run_head(self.rot_x, feat)
        y, x = F.normalize(gy[:, 1:], dim=-1, eps=1e-6), F.normalize(gx[:, 1:], dim=-1, eps=1e-6)
        c_y, c_x = torch.sigmoid(gy[:, 0]), torch.sigmoid(gx[:, 0])
        ts = run_head(self.ts, torch.cat([feat, v0], dim=-1))
        sym = symmetric_mask(batch["cls_id"], batch.get("handle_visible"))
        R = confident_orthogonal(y, x, c_y, c_x, sym)
        size_res = ts[:, 3:]
        size = (self.mean_size[batch["cls_id"]] + size_res).clamp_min(1e-4)
        return {"R": R, "t": mean + ts[:, :3], "size": size, "rot_y": y, "rot_x": x, "conf_y": c_y, "conf_x": c_x,
                "size_res": size_res}

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """HS-Pose's fs_net_loss (L1; see the module docstring); parts are unweighted."""
        cfg = self.config
        sym = symmetric_mask(batch["cls_id"], batch.get("handle_visible"))
        keep = (~sym).to(pred["rot_y"].dtype)
        n_valid = keep.sum().clamp_min(1.0)
        y_gt, x_gt = batch["R"][..., 1], batch["R"][..., 0]
        err_y = (pred["rot_y"] - y_gt).abs().mean(-1)
        err_x = (pred["rot_x"] - x_gt).abs().mean(-1)
        conf_y_gt = torch.exp(-13.7 * (pred["rot_y"] - y_gt).square().sum(-1)).detach()
        conf_x_gt = torch.exp(-13.7 * (pred["rot_x"] - x_gt).square().sum(-1)).detach()
        parts = {
            "rot_y": err_y.mean(),
            "rot_x": (err_x * keep).sum() / n_valid,
            "rot_reg": ((pred["rot_y"] * pred["rot_x"]).sum(-1).abs() * keep).sum() / n_valid,
            "conf": (pred["conf_y"] - conf_y_gt).abs().mean() + ((pred["conf_x"] - conf_x_gt).abs() * keep).mean(),
            "t": (pred["t"] - batch["t"]).abs().mean(),
            "size": (pred["size_res"] - (batch["size"] - self.mean_size[batch["cls_id"]])).abs().mean(),
        }
        weights = {"rot_y": cfg.w_rot_y, "rot_x": cfg.w_rot_x, "rot_reg": cfg.w_rot_reg, "conf": cfg.w_conf,
                   "t": cfg.w_t, "size": cfg.w_size}
        total = sum(weights[k] * v for k, v in parts.items())
        return total, parts
