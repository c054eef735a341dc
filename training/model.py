"""Pose/size estimators: the model interface, the registry and the baseline.

Every model takes the batch dict of the instance contract (``points`` (B, N, 3) metres in the
OpenCV camera frame, ``cls_id`` (B,) 1-based, ``handle_visible`` (B,), optional ``rgb``
(B, 3, Hc, Wc) and category prior points) and returns a dict of predictions:

- ``R`` (B, 3, 3) rotation NOCS -> camera, ``t`` (B, 3) metres, ``size`` (B, 3) metric box
  extents (metres), optionally ``nocs`` (B, N, 3) NOCS coordinates of the input points.

It owns its loss, ``loss(pred, batch) -> (total, {name: part})``, and exposes
``encode(batch) -> (B, F)`` features (a domain-gap report computes a Frechet distance on them).
A stronger architecture (Query6DoF's learnable category queries, SGPA, ...) subclasses
:class:`PoseModel`, declares its ``Config`` and registers itself in :data:`MODELS`.

The baseline follows the direct-regression family: a PointNet++-style encoder (Qi et al.,
NeurIPS 2017: farthest point sampling + kNN grouping + shared MLPs + max pooling) over points
centred at their centroid and divided by the category's mean diagonal; category conditioning
by an embedding concatenated to the global feature and per-category output layers (as NOCS /
SPD keep per-category outputs); rotation in the continuous 6D representation (Zhou et al.,
CVPR 2019) ordered y-first, so that for y-symmetric instances the loss can supervise the y
axis alone (the GPV-Pose green-vector idea, Di et al., CVPR 2022); translation as a residual
to the points' centroid and size as a residual to the category mean (FS-Net, Chen et al.,
CVPR 2021); an optional per-point NOCS head (Wang et al., CVPR 2019) whose output a
Umeyama fit turns into a pose at prediction time.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn
from torch.nn import functional as F

from nocsforge.categories import CATEGORIES, is_symmetric

N_CLASSES = len(CATEGORIES)  # ids 1..6; index 0 of the per-class tables is unused


def default_mean_sizes() -> torch.Tensor:
    """(N_CLASSES + 1, 3) metres: a cube of the middle of each category's diagonal range.

    Only a fallback: training replaces it with the mean sizes of its training data
    (``PoseModel.set_size_prior``) and the checkpoint stores those.
    """
    table = torch.zeros(N_CLASSES + 1, 3)
    table[0] = 0.1
    for c in CATEGORIES:
        diag = 0.5 * (c.diagonal_range_m[0] + c.diagonal_range_m[1])
        table[c.cls_id] = diag / np.sqrt(3.0)
    return table


def symmetric_mask(cls_id: torch.Tensor, handle_visible: torch.Tensor | None) -> torch.Tensor:
    """(B,) bool: rotation about NOCS y is unobservable (nocsforge.categories.is_symmetric)."""
    ids = range(N_CLASSES + 1)
    if_visible = torch.tensor([is_symmetric(c, True) for c in ids], device=cls_id.device)
    if_hidden = torch.tensor([is_symmetric(c, False) for c in ids], device=cls_id.device)
    if handle_visible is None:
        return if_visible[cls_id]
    return torch.where(handle_visible.bool(), if_visible[cls_id], if_hidden[cls_id])


def rotation_from_6d(y_raw: torch.Tensor, x_raw: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt of two 3-vectors (Zhou et al., CVPR 2019), y first.

    y_raw, x_raw: (B, 3). Returns R (B, 3, 3) with columns (x, y, z), y = y_raw / |y_raw|,
    x = the part of x_raw orthogonal to y, z = x cross y (so det R = +1). Ordering y first
    means the y column does not depend on x_raw: a y-only loss leaves x free.
    """
    y = F.normalize(y_raw, dim=-1, eps=1e-8)
    x = F.normalize(x_raw - (x_raw * y).sum(-1, keepdim=True) * y, dim=-1, eps=1e-8)
    z = torch.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def symmetric_nocs_distance(pred: torch.Tensor, target: torch.Tensor, symmetric: torch.Tensor) -> torch.Tensor:
    """(B,) mean smooth-L1 between NOCS maps (B, N, 3); for y-symmetric instances compare
    (radius about y, y) so that any rotation about y of the target costs nothing."""
    def about_y(n: torch.Tensor) -> torch.Tensor:
        r = torch.sqrt(n[..., 0] ** 2 + n[..., 2] ** 2 + 1e-12)
        return torch.stack([r, n[..., 1]], dim=-1)

    full = F.smooth_l1_loss(pred, target, reduction="none", beta=0.05).mean(dim=(1, 2))
    sym = F.smooth_l1_loss(about_y(pred), about_y(target), reduction="none", beta=0.05).mean(dim=(1, 2))
    return torch.where(symmetric, sym, full)


class PoseModel(nn.Module):
    """The interface every estimator implements (see the module docstring).

    Holds the per-category mean size table ``mean_size`` (N_CLASSES + 1, 3) metres as a
    buffer, so it travels in the state dict and so in checkpoints.
    """

    Config: ClassVar[type[BaseModel]]

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean_size", default_mean_sizes())

    def set_size_prior(self, mean_size: torch.Tensor | np.ndarray) -> None:
        """Replace the (N_CLASSES + 1, 3) metre table of category mean sizes."""
        table = torch.as_tensor(np.asarray(mean_size), dtype=torch.float32)
        if table.shape != (N_CLASSES + 1, 3) or not bool((table[1:] > 0).all()):
            raise ValueError(f"mean_size must be a positive ({N_CLASSES + 1}, 3) table, got {tuple(table.shape)}")
        self.mean_size.copy_(table.to(self.mean_size.device))

    def forward(self, batch: dict) -> dict:  # pragma: no cover - interface
        raise NotImplementedError

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # pragma: no cover
        raise NotImplementedError

    def encode(self, batch: dict) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError


def farthest_point_sample(xyz: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, k) of k farthest points of xyz (B, N, 3), starting at point 0.

    Hand-written: torch has no FPS op and torch_cluster / pytorch3d are heavy CUDA-built
    extras; k sequential batched steps are cheap at these sizes. Deterministic (no RNG).
    """
    B, N, _ = xyz.shape
    if k >= N:
        return torch.arange(N, device=xyz.device).expand(B, N)
    idx = torch.empty(B, k, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), device=xyz.device, dtype=xyz.dtype)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(k):
        idx[:, i] = far
        d = ((xyz - xyz[rows, far][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        far = dist.argmax(-1)
    return idx


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C) indexed by idx (B, ...) -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def mlp(dims: list[int], last_act: bool = True, norm: bool = True) -> nn.Sequential:
    """Linear layers on the last axis with (LayerNorm +) ReLU between. LayerNorm rather than
    BatchNorm: per-sample, so identical in train/eval and under data parallelism."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2 or last_act:
            layers += [nn.LayerNorm(b), nn.ReLU()] if norm else [nn.ReLU()]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One PointNet++ set-abstraction level: FPS centres, kNN groups, shared MLP, max pool.

    xyz (B, N, 3), feats (B, N, C) or None -> centres (B, k, 3), feats (B, k, C_out).
    Grouped coordinates are relative to their centre.
    """

    def __init__(self, n_centres: int, k: int, c_in: int, dims: list[int]) -> None:
        super().__init__()
        self.n_centres, self.k = n_centres, k
        self.mlp = mlp([c_in + 3, *dims], norm=False)  # no norm: the grouped tensor is the hot spot

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            centre_idx = farthest_point_sample(xyz, self.n_centres)
            centres = gather_points(xyz, centre_idx)
            k = min(self.k, xyz.shape[1])
            group_idx = torch.cdist(centres, xyz).topk(k, dim=-1, largest=False).indices  # (B, k', K)
        rel = gather_points(xyz, group_idx) - centres[:, :, None, :]
        grouped = rel if feats is None else torch.cat([rel, gather_points(feats, group_idx)], dim=-1)
        return centres, self.mlp(grouped).max(dim=2).values


class BaselineConfig(BaseModel):
    """Hyper-parameters of :class:`BaselineModel` (the ``model.params`` block of a config)."""

    model_config = ConfigDict(extra="forbid")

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

    def __init__(self, config: BaselineConfig | None = None, **params) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else BaselineConfig(**params)
        w = cfg.width
        self.sa1 = SetAbstraction(cfg.centres[0], cfg.neighbours[0], 0, [w, w, 2 * w])
        self.sa2 = SetAbstraction(cfg.centres[1], cfg.neighbours[1], 2 * w, [2 * w, 4 * w])
        self.glob = mlp([4 * w + 3, 4 * w, 8 * w])
        self.feature_dim = 8 * w
        self.embed = nn.Embedding(N_CLASSES + 1, cfg.embed_dim)
        self.trunk = mlp([8 * w + cfg.embed_dim, 4 * w, 2 * w])
        # Per-category output layers: 6 (rotation) + 3 (t residual) + 3 (size residual).
        self.head = nn.Linear(2 * w, (N_CLASSES + 1) * 12)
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
        out = self.head(self.trunk(gc)).view(-1, N_CLASSES + 1, 12)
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
        sym = symmetric_mask(batch["cls_id"], batch.get("handle_visible"))
        R_gt = batch["R"]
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


MODELS: dict[str, type[PoseModel]] = {"baseline": BaselineModel}


def build_model(name: str, params: dict | None = None) -> PoseModel:
    """A registered model from its name and its ``Config`` parameters (validated)."""
    if name not in MODELS:
        raise KeyError(f"model.name: unknown model {name!r}; expected one of {sorted(MODELS)}")
    cls = MODELS[name]
    return cls(cls.Config(**(params or {})))
