"""SGPA: structure-guided prior adaptation (Chen & Dou, "SGPA: Structure-Guided Prior
Adaptation for Category-Level 6D Object Pose Estimation", ICCV 2021; public code
github.com/ck-kai/SGPA), on SPD's deformation framework (Tian et al., ECCV 2020).

Inputs (the batch of :mod:`training.models.registry`): ``points`` (B, N, 3) camera-frame
metres (not centred), ``rgb`` (B, 3, H, W) in [0, 1] with ``choose`` (B, N) (each point's
pixel in the flattened crop), ``prior`` (B, P, 3) the category prior in NOCS, ``cls_id`` (B,)
1-based. Network:

- colour: PSPNet (:mod:`training.models.pspnet`) -> 32-d per pixel, sampled at ``choose``,
  Conv1d 32 -> d (64), ReLU: S_o (B, d, N);
- geometry: PointNet++ MSG (:class:`training.models.pointnet2.Pointnet2MSG`, FP to d per
  point) on the points (G_o) and a second one on the prior (G_r);
- key points: Conv1d 2d -> 256 -> n (256), softmax over the N points: E (B, n, N), the key
  points E P_o and the low-rank keys / values E G_o, E S_o;
- prior adaptor: one 4-head attention, query G_r, key E G_o, value E S_o -> S_r (B, d, P);
- heads as SPD: global features Conv1d 2d -> 128 -> 1024, ReLU, mean over points (instance
  and prior); assignment A (B, N, P) from [F_o, g_o, g_r] per object point and deformation
  D (B, P, 3) from [F_r, g_r, g_o] per prior point, each 2176 -> 512 -> 256 -> 6 x (P or 3)
  with the instance's category selected; NOCS of the points = softmax(A) (prior + D).

Pose: ``X_cam = s R X_nocs + t`` fitted from (NOCS, points) without gradient: a batched
Umeyama fit while training, SPD's RANSAC + Umeyama at prediction (``model.eval()``); size =
s x the extents (2 max |x| per axis, as SPD's evaluation) of the reconstruction prior + D.
"""
from __future__ import annotations

import math
from itertools import pairwise

import torch
from pydantic import Field, model_validator
from torch import nn
from torch.nn import functional as F

from nocsforge_core.config import StrictModel
from nocsforge_core.categories import BY_NAME
from training.models.base import N_CLASSES, PoseModel
from training.models.pointnet2 import Pointnet2MSG
from training.models.pose_fit import canonical_y_rotation, fit_poses, squared_chamfer
from training.models.pspnet import PSPNet

SGPA_SYMMETRIC = frozenset(BY_NAME[n].cls_id for n in ("bottle", "bowl", "can"))
# The normalisation of SPD's / SGPA's data loader (torchvision's ImageNet statistics).
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)


class SGPAConfig(StrictModel):
    """Hyper-parameters of :class:`SGPAModel` (the ``model.params`` block); the defaults are
    the paper's / public code's (23.3 M parameters)."""

    n_prior: int = Field(1024, ge=4, description="points of the category prior (P)")
    n_keypoints: int = Field(256, ge=1, description="key points n: the rank of the low-rank attention")
    feat_dim: int = Field(64, ge=4, description="d: per-point geometry and colour width, the attention's d_model")
    n_heads: int = Field(4, ge=1)
    keypoint_hidden: int = Field(256, ge=1)
    global_dim: int = Field(1024, ge=1)
    global_hidden: int = Field(128, ge=1)
    head_hidden: tuple[int, int] = (512, 256)
    psp_width: int = Field(64, ge=1, description="ResNet-18 base width of the PSPNet (64 = ResNet-18)")
    psp_dim: int = Field(32, ge=1, description="PSPNet output channels per pixel")
    psp_dropout: float = Field(0.15, ge=0, lt=1)
    normalise_rgb: bool = True
    pn_npoints: tuple[int, ...] = (512, 256, 128, 64)
    pn_radii: tuple[tuple[float, ...], ...] = ((0.01, 0.02), (0.02, 0.04), (0.04, 0.08), (0.08, 0.16))
    pn_nsamples: tuple[tuple[int, ...], ...] = ((16, 32), (16, 32), (16, 32), (16, 32))
    pn_sa_mlps: tuple[tuple[tuple[int, ...], ...], ...] = (
        ((16, 16, 32), (32, 32, 64)), ((64, 64, 128), (64, 96, 128)),
        ((128, 196, 256), (128, 196, 256)), ((256, 256, 512), (256, 384, 512)))
    pn_fp_mlps: tuple[tuple[int, ...], ...] = ((64, 64), (128, 128), (256, 256), (512, 512))
    deform_init_std: float = Field(1e-4, ge=0)
    corr_threshold: float = Field(0.1, gt=0, description="smooth-L1 threshold of the correspondence loss (NOCS units)")
    w_corr: float = Field(1.0, ge=0)
    w_cd: float = Field(5.0, ge=0)
    w_entropy: float = Field(1e-4, ge=0)
    w_deform: float = Field(0.01, ge=0)
    w_kp: float = Field(1.0, ge=0)
    ransac_seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _consistent(self) -> SGPAConfig:
        if self.feat_dim % self.n_heads:
            raise ValueError(f"feat_dim ({self.feat_dim}) must be a multiple of n_heads ({self.n_heads})")
        if self.pn_fp_mlps and self.pn_fp_mlps[0][-1] != self.feat_dim:
            raise ValueError(f"pn_fp_mlps[0][-1] ({self.pn_fp_mlps[0][-1]}) must equal feat_dim ({self.feat_dim})")
        n = len(self.pn_npoints)
        if not n == len(self.pn_radii) == len(self.pn_nsamples) == len(self.pn_sa_mlps) == len(self.pn_fp_mlps):
            raise ValueError("pn_npoints, pn_radii, pn_nsamples, pn_sa_mlps and pn_fp_mlps need one entry per level")
        return self


def conv_stack(dims: list[int], last_act: bool = True) -> nn.Sequential:
    """1x1 Conv1d layers with ReLU between (and after the last unless ``last_act`` is off)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(pairwise(dims)):
        layers.append(nn.Conv1d(a, b, 1))
        if i < len(dims) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PriorAdaptor(nn.Module):
    """Multi-head attention (Vaswani et al., NeurIPS 2017) from prior points to key points:
    query G_r (B, d, P), key E G_o (B, d, n), value E S_o (B, d, n) -> S_r (B, d, P).

    Linear projections d -> d for q, k, v and the output; per head, softmax over the n key
    points of q k^T / sqrt(d / heads). As the public code: no FFN, residual or norm after it.
    """

    def __init__(self, d_model: int, n_heads: int) -> None:
        super().__init__()
        self.h, self.d_k = n_heads, d_model // n_heads
        self.q, self.k, self.v, self.out = (nn.Linear(d_model, d_model) for _ in range(4))

    def forward(self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
                return_attention: bool = False):
        B = query.shape[0]

        def heads(x: torch.Tensor, proj: nn.Linear) -> torch.Tensor:  # (B, d, L) -> (B, h, L, d_k)
            return proj(x.transpose(1, 2)).view(B, -1, self.h, self.d_k).transpose(1, 2)

        q, k, v = heads(query, self.q), heads(key, self.k), heads(value, self.v)
        attn = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(self.d_k), dim=-1)  # (B, h, P, n)
        y = (attn @ v).transpose(1, 2).reshape(B, -1, self.h * self.d_k)
        y = self.out(y).transpose(1, 2)
        return (y, attn) if return_attention else y


class PerCategoryConv(nn.Module):
    """The last layer of SPD's heads, Conv1d c_in -> N_CLASSES x c_out, evaluated only for each
    instance's category (the same output as the full layer followed by the selection, with
    1 / N_CLASSES of its work). x (B, c_in, L), cls_id (B,) 1-based -> (B, c_out, L)."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.c_out = c_out
        self.conv = nn.Conv1d(c_in, N_CLASSES * c_out, 1)

    def forward(self, x: torch.Tensor, cls_id: torch.Tensor) -> torch.Tensor:
        w = self.conv.weight.view(N_CLASSES, self.c_out, -1)[cls_id - 1]  # (B, c_out, c_in)
        b = self.conv.bias.view(N_CLASSES, self.c_out)[cls_id - 1]
        return w @ x + b[:, :, None]


class SGPAModel(PoseModel):
    """SGPA (see the module docstring). ``forward`` returns ``nocs`` (B, N, 3), ``R``, ``t``,
    ``size`` and the model's own ``assign`` (B, N, P) logits, ``deform`` (B, P, 3),
    ``shape`` (B, P, 3) = prior + deform (NOCS) and ``keypoints`` (B, n, 3) camera metres."""

    Config = SGPAConfig
    needs_rgb = True
    needs_prior = True
    needs_model_points = True
    symmetric_ids = SGPA_SYMMETRIC
    reference = ("Chen & Dou, SGPA, ICCV 2021 (github.com/ck-kai/SGPA); heads and losses of SPD, "
                 "Tian et al., ECCV 2020")
    faithful = "partial"
    departures = (
        "prior adaptor: no feed-forward network after the attention (as the public code; the paper says FFN)",
        "PointNet++: the reference module's unused classification layer (8.6 k parameters each) is left out",
        ("symmetric classes: the ground truth NOCS are canonicalised about y in the loss from the batch R "
         "(SPD's data loader does it when reading), so augmented rotations stay consistent"),
        ("deformation head: the last bias starts at 0 (the code keeps torch's U(+-1/16) default, a constant "
         "shift of up to 0.06 NOCS at initialisation)"),
        "prediction: a RANSAC failure falls back to a plain Umeyama fit (SPD writes an identity pose)",
        "RANSAC draws its 5-point samples without replacement (nocsforge_readers.pose_recovery)",
        "R, t, size are fitted in every forward (batched Umeyama while training); the code fits only at evaluation",
        ("Adam's moments carry across the LR decays (after 40k and 80k steps); SGPA's code re-creates Adam at each "
        "decay, restarting them"),
        ("cpu recipe: ~1/40 of the width, 64 x 64 crops, 384 points, a 256-point prior from a small autoencoder, "
        "lr 1e-3 with cosine decay over 1,272 steps (the gpu recipe is the code's)"),
    )

    def __init__(self, config: SGPAConfig | None = None, **params) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else SGPAConfig(**params)
        d, g = cfg.feat_dim, cfg.global_dim
        self.psp = PSPNet(cfg.psp_width, cfg.psp_dim, dropout=cfg.psp_dropout)
        self.colour = conv_stack([cfg.psp_dim, d])

        def pointnet() -> Pointnet2MSG:
            return Pointnet2MSG(0, cfg.pn_npoints, cfg.pn_radii, cfg.pn_nsamples, cfg.pn_sa_mlps, cfg.pn_fp_mlps)

        self.geometry = pointnet()
        self.prior_geometry = pointnet()
        self.keypoints = conv_stack([2 * d, cfg.keypoint_hidden, cfg.n_keypoints], last_act=False)
        self.adaptor = PriorAdaptor(d, cfg.n_heads)
        self.instance_global = conv_stack([2 * d, cfg.global_hidden, g])
        self.prior_global = conv_stack([2 * d, cfg.global_hidden, g])
        h1, h2 = cfg.head_hidden
        self.assign_trunk = conv_stack([2 * d + 2 * g, h1, h2])
        self.assign_out = PerCategoryConv(h2, cfg.n_prior)
        self.deform_trunk = conv_stack([2 * d + 2 * g, h1, h2])
        self.deform_out = PerCategoryConv(h2, 3)
        nn.init.normal_(self.deform_out.conv.weight, 0.0, cfg.deform_init_std)
        nn.init.zeros_(self.deform_out.conv.bias)  # so that D starts at ~0 (see departures)
        self.register_buffer("rgb_mean", torch.tensor(RGB_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("rgb_std", torch.tensor(RGB_STD).view(1, 3, 1, 1), persistent=False)

    # -- blocks -----------------------------------------------------------------------
    def instance_features(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(G_o (B, d, N), S_o (B, d, N), g_o (B, global_dim)) of the observed instance."""
        points, rgb, choose = batch["points"], batch["rgb"], batch["choose"]
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"batch['points'] must be (B, N, 3), got {tuple(points.shape)}")
        if choose.shape != points.shape[:2]:
            raise ValueError(f"batch['choose'] must be (B, N) = {tuple(points.shape[:2])}, got {tuple(choose.shape)}")
        geo = self.geometry(points.contiguous())
        img = (rgb - self.rgb_mean) / self.rgb_std if self.config.normalise_rgb else rgb
        fmap = self.psp(img).flatten(2)  # (B, psp_dim, H * W)
        picked = torch.gather(fmap, 2, choose.long()[:, None, :].expand(-1, fmap.shape[1], -1))
        col = self.colour(picked)
        g = self.instance_global(torch.cat([geo, col], dim=1)).mean(dim=2)
        return geo, col, g

    def encode(self, batch: dict) -> torch.Tensor:
        """The instance's average-pooled global feature g_o (B, global_dim)."""
        return self.instance_features(batch)[2]

    def forward(self, batch: dict) -> dict:
        cfg = self.config
        points, prior, cls = batch["points"], batch["prior"], batch["cls_id"]
        if prior.ndim != 3 or prior.shape[1:] != (cfg.n_prior, 3):
            raise ValueError(f"batch['prior'] must be (B, {cfg.n_prior}, 3) (model.params.n_prior), "
                             f"got {tuple(prior.shape)}")
        if len(cls) and (int(cls.min()) < 1 or int(cls.max()) > N_CLASSES):
            raise ValueError(f"batch['cls_id'] must lie in 1..{N_CLASSES} (the heads are per category), "
                             f"got {sorted(set(cls.tolist()))}")
        geo_o, col_o, g_o = self.instance_features(batch)
        f_o = torch.cat([geo_o, col_o], dim=1)  # (B, 2d, N)
        E = torch.softmax(self.keypoints(f_o), dim=2)  # (B, n, N): each key point a convex combination
        keypoints = E @ points
        kp_geo = geo_o @ E.transpose(1, 2)  # (B, d, n)
        kp_col = col_o @ E.transpose(1, 2)
        geo_r = self.prior_geometry(prior.contiguous())
        col_r = self.adaptor(geo_r, kp_geo, kp_col)
        f_r = torch.cat([geo_r, col_r], dim=1)  # (B, 2d, P)
        g_r = self.prior_global(f_r).mean(dim=2)
        N, P = points.shape[1], prior.shape[1]
        a_in = torch.cat([f_o, g_o[:, :, None].expand(-1, -1, N), g_r[:, :, None].expand(-1, -1, N)], dim=1)
        assign = self.assign_out(self.assign_trunk(a_in), cls).transpose(1, 2)  # (B, N, P)
        d_in = torch.cat([f_r, g_r[:, :, None].expand(-1, -1, P), g_o[:, :, None].expand(-1, -1, P)], dim=1)
        deform = self.deform_out(self.deform_trunk(d_in), cls).transpose(1, 2)  # (B, P, 3)
        shape = prior + deform
        nocs = torch.softmax(assign, dim=2) @ shape
        keys = None
        if "frame_id" in batch and "inst_id" in batch:
            keys = [(str(f), int(i)) for f, i in zip(batch["frame_id"], batch["inst_id"])]
        s, R, t = fit_poses(nocs.detach(), points.detach(), robust=not self.training, choose=batch.get("choose"),
                            keys=keys, seed=cfg.ransac_seed)
        extents = 2.0 * shape.detach().abs().amax(dim=1)
        size = (s.abs()[:, None] * extents).clamp_min(1e-4)
        return {"nocs": nocs, "R": R, "t": t, "size": size, "assign": assign, "deform": deform,
                "shape": shape, "keypoints": keypoints}

    # -- loss -------------------------------------------------------------------------
    def target_nocs(self, batch: dict) -> torch.Tensor:
        """The ground-truth NOCS (B, N, 3), rotated about y to SPD's canonical rotation for the
        classes in ``symmetric_ids``, so any y-rotation of their labels gives one target."""
        nocs, cls = batch["nocs"], batch["cls_id"]
        sym = torch.isin(cls, torch.tensor(sorted(self.symmetric_ids), device=cls.device))
        if not bool(sym.any()):
            return nocs
        S = canonical_y_rotation(batch["R"].to(nocs.dtype))
        return torch.where(sym[:, None, None], nocs @ S, nocs)

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SPD's losses + SGPA's key-point loss (parts unweighted; total weighted by the config):
        ``corr`` smooth-L1 (threshold 0.1) of the NOCS, summed over xyz, mean over points;
        ``cd`` squared Chamfer of prior + D to ``model_points``; ``entropy`` of softmax(A)'s
        rows; ``deform`` mean |D|; ``kp`` the Chamfer of the key points to the points, both
        ways, camera metres squared (the code adds the symmetric Chamfer in each direction)."""
        cfg = self.config
        assign = pred["assign"]
        corr = F.smooth_l1_loss(pred["nocs"], self.target_nocs(batch), reduction="none",
                                beta=cfg.corr_threshold).sum(dim=2).mean()
        logp = torch.log_softmax(assign, dim=2)
        entropy = -(logp.exp() * logp).sum(dim=2).mean()
        parts = {
            "corr": corr,
            "cd": squared_chamfer(pred["shape"], batch["model_points"]),
            "entropy": entropy,
            "deform": pred["deform"].norm(dim=2).mean(),
            "kp": squared_chamfer(pred["keypoints"], batch["points"]) + squared_chamfer(batch["points"], pred["keypoints"]),
        }
        total = (cfg.w_corr * parts["corr"] + cfg.w_cd * parts["cd"] + cfg.w_entropy * parts["entropy"]
                 + cfg.w_deform * parts["deform"] + cfg.w_kp * parts["kp"])
        return total, parts
