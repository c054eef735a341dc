"""The baseline estimator, of the direct-regression family.

A PointNet++-style encoder (Qi et al., NeurIPS 2017) over points centred at their centroid
and divided by the category's mean diagonal; category conditioning by an embedding
concatenated to the global feature and per-category output layers (as NOCS / SPD keep
per-category outputs); rotation in the continuous 6D representation (Zhou et al., CVPR 2019)
ordered y-first, so that for y-symmetric instances the loss can supervise the y axis alone
(the GPV-Pose green-vector idea, Di et al., CVPR 2022); translation as a residual to the
points' centroid and size as a residual to the category mean (FS-Net, Chen et al., CVPR
2021); an optional per-point NOCS head (Wang et al., CVPR 2019) whose output a Umeyama fit
turns into a pose at prediction time.
"""
from __future__ import annotations

import torch
from pydantic import Field
from torch import nn

from nocsforge_core.config import StrictModel
from training.models.base import PoseModel
from training.models.layers import SetAbstraction, mlp, rotation_from_6d, symmetric_nocs_distance


class BaselineConfig(StrictModel):
    """Hyper-parameters of :class:`BaselineModel` (the ``model.params`` block of a config)."""

    n_sample: int = Field(512, ge=16, description="points the encoder sees (strided subset of the input)")
    width: int = Field(64, ge=8, description="channels of the first level; later levels scale it")
    centres: tuple[int, int] = (128, 32)
    neighbours: tuple[int, int] = (32, 16)
    embed_dim: int = Field(32, ge=1, description="category embedding size")
    nocs_head: bool = False
    w_rot: float = Field(1.0, ge=0)
    w_t: float = Field(1.0, ge=0)
    w_size: float = Field(1.0, ge=0)
    w_nocs: float = Field(1.0, ge=0)


class BaselineModel(PoseModel):
    """PointNet++-style encoder + category conditioning + direct pose/size heads.

    Input frame: ``p = (points - centroid) / d_c`` with ``d_c = ||mean_size[cls]||`` (so
    shapes are of order 1 whatever the category). Outputs decode as
    ``t = centroid + d_c * t_res``, ``size = mean_size[cls] + d_c * size_res``,
    ``R = rotation_from_6d(...)``. Reads ``points``, ``cls_id`` (and, for the loss, ``R``,
    ``t``, ``size``, ``handle_visible``, ``nocs``); an RGB crop or prior points in the batch
    are left unused.
    """

    Config = BaselineConfig
    supports_category_sets = True  # the embedding and the heads have one row per category of the set

    def __init__(self, config: BaselineConfig | None = None, **params) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else BaselineConfig(**params)
        w = cfg.width
        self.sa1 = SetAbstraction(cfg.centres[0], cfg.neighbours[0], 0, [w, w, 2 * w])
        self.sa2 = SetAbstraction(cfg.centres[1], cfg.neighbours[1], 2 * w, [2 * w, 4 * w])
        self.glob = mlp([4 * w + 3, 4 * w, 8 * w])
        self.feature_dim = 8 * w
        self.embed = nn.Embedding(self.n_classes + 1, cfg.embed_dim)
        self.trunk = mlp([8 * w + cfg.embed_dim, 4 * w, 2 * w])
        # Per-category output layers: 6 (rotation) + 3 (t residual) + 3 (size residual).
        self.head = nn.Linear(2 * w, (self.n_classes + 1) * 12)
        if cfg.nocs_head:
            # PointNet-segmentation style: a per-point feature plus the global feature.
            self.nocs_point = mlp([3, w, w])
            self.nocs_global = nn.Linear(8 * w + cfg.embed_dim, w)
            self.nocs_out = mlp([w, w, 3], last_act=False)

    # -- frames ------------------------------------------------------------------------
    def normalisation(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(centroid (B, 3) metres, d_c (B,) metres) of the input frame."""
        points = batch["points"]
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"batch['points'] must be (B, N, 3), got {tuple(points.shape)}")
        return points.mean(dim=1), self.mean_size[batch["cls_id"]].norm(dim=-1)

    def encode_residuals(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground truth (t, size) of the batch as the residuals the heads predict."""
        centroid, d = self.normalisation(batch)
        t_res = (batch["t"] - centroid) / d[:, None]
        size_res = (batch["size"] - self.mean_size[batch["cls_id"]]) / d[:, None]
        return t_res, size_res

    def decode(self, batch: dict, t_res: torch.Tensor, size_res: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inverse of :meth:`encode_residuals`: metric (t (B, 3), size (B, 3))."""
        centroid, d = self.normalisation(batch)
        t = centroid + d[:, None] * t_res
        size = (self.mean_size[batch["cls_id"]] + d[:, None] * size_res).clamp_min(1e-4)
        return t, size

    # -- network -----------------------------------------------------------------------
    def _global(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        centroid, d = self.normalisation(batch)
        p = (batch["points"] - centroid[:, None, :]) / d[:, None, None]
        n = p.shape[1]
        if n > self.config.n_sample:
            # Strided subset: spatially even for any point order (row-major pixels included).
            sub = torch.linspace(0, n - 1, self.config.n_sample, device=p.device).round().long()
            p_enc = p[:, sub]
        else:
            p_enc = p
        xyz, f = self.sa1(p_enc, None)
        xyz, f = self.sa2(xyz, f)
        g = self.glob(torch.cat([xyz, f], dim=-1)).amax(dim=1)
        return g, p, torch.cat([g, self.embed(batch["cls_id"])], dim=-1)

    def encode(self, batch: dict) -> torch.Tensor:
        """Global point-cloud feature (B, 8 * width) before category conditioning."""
        return self._global(batch)[0]

    def forward(self, batch: dict) -> dict:
        _, p, gc = self._global(batch)
        cls = batch["cls_id"]
        out = self.head(self.trunk(gc)).view(-1, self.n_classes + 1, 12)
        out = out[torch.arange(len(cls), device=cls.device), cls]
        R = rotation_from_6d(out[:, 0:3], out[:, 3:6])
        t_res, size_res = out[:, 6:9], out[:, 9:12]
        t, size = self.decode(batch, t_res, size_res)
        pred = {"R": R, "t": t, "size": size, "t_res": t_res, "size_res": size_res}
        if self.config.nocs_head:
            h = self.nocs_point(p) + self.nocs_global(gc)[:, None, :]
            pred["nocs"] = self.nocs_out(torch.relu(h))
        return pred

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Weighted sum of: rotation (|y_p - y_gt| + |x_p - x_gt| with the x term dropped
        for y-symmetric instances), L1 of the translation and size residuals (units of the
        category mean diagonal), and the symmetry-aware NOCS loss when the head is on."""
        cfg = self.config
        sym = self.symmetric(batch)  # the category set's rule
        # the ground truth turned by the element of its discrete symmetry group nearest the
        # prediction (a set with boxes, n-fold categories); NOCS: batch["R"] itself
        R_gt = self.nearest_symmetric_rotation(pred["R"], batch["R"], batch["cls_id"], sym)
        err_y = (pred["R"][..., 1] - R_gt[..., 1]).norm(dim=-1)
        err_x = (pred["R"][..., 0] - R_gt[..., 0]).norm(dim=-1)
        rot = (err_y + torch.where(sym, torch.zeros_like(err_x), err_x)).mean()
        t_gt, size_gt = self.encode_residuals(batch)
        parts = {
            "rot": rot,
            "t": (pred["t_res"] - t_gt).abs().sum(-1).mean(),
            "size": (pred["size_res"] - size_gt).abs().sum(-1).mean(),
        }
        total = cfg.w_rot * parts["rot"] + cfg.w_t * parts["t"] + cfg.w_size * parts["size"]
        if cfg.nocs_head:
            parts["nocs"] = symmetric_nocs_distance(pred["nocs"], batch["nocs"], sym).mean()
            total = total + cfg.w_nocs * parts["nocs"]
        return total, parts
