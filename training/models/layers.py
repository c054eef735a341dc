"""Building blocks shared by the estimators: the 6D rotation parametrisation (Zhou et al.,
CVPR 2019), a symmetry-aware NOCS loss, and PointNet++ set abstraction (Qi et al., NeurIPS
2017: farthest point sampling + kNN grouping + shared MLPs + max pooling)."""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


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

