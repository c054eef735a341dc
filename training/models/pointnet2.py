"""PointNet++ (Qi et al., "PointNet++: Deep Hierarchical Feature Learning on Point Sets in a
Metric Space", NeurIPS 2017) in pure torch: farthest point sampling, ball query, grouping,
3-NN inverse-distance interpolation, multi-scale-grouping set abstraction (MSG), feature
propagation, and the segmentation-style MSG backbone several pose estimators share
(SPD, SGPA, Query6DoF).

Hand-written because the reference implementations are compiled CUDA extensions (and
torch_cluster / pytorch3d are heavy CUDA-built extras); the ops keep the CUDA kernels'
semantics so that a model trained here behaves like its published counterpart:

- FPS starts at index 0 and takes the point with the largest distance to the chosen set
  (first index on ties); no RNG, so deterministic.
- Ball query returns, per centre, the first ``nsample`` point indices *in index order*
  strictly inside the radius, padded with the first hit; a centre with no point inside gets
  index 0 (the kernel's zero-initialised output). A centre drawn from ``xyz`` always finds
  itself, so it gets itself when it has no other neighbour.
- Grouped coordinates are relative to the centre and not divided by the radius.
- Interpolation weights are 1 / (L2 distance + 1e-8), normalised to sum to 1.

Shapes: coordinates ``xyz`` (B, N, 3) metres; features (B, C, N) (channels first, as the
CUDA modules); index tensors int64. The shared MLPs are 1x1 Conv2d without bias + BatchNorm
+ ReLU, Kaiming-normal initialised, as the reference ``SharedMLP``.

API (stable: other estimators import it): :func:`furthest_point_sample`, :func:`index_points`,
:func:`gather_features`, :func:`ball_query`, :func:`query_and_group`, :func:`three_nn`,
:func:`interpolation_weights`, :func:`three_interpolate`, :class:`SharedMLP`,
:class:`PointnetSAModuleMSG`, :class:`PointnetFPModule`, :class:`Pointnet2MSG`.
"""
from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import torch
from torch import nn

from training.models.layers import farthest_point_sample

# The reference MSG configuration (SPD / SGPA / Query6DoF code): 4 levels.
NPOINTS = (512, 256, 128, 64)
RADII = ((0.01, 0.02), (0.02, 0.04), (0.04, 0.08), (0.08, 0.16))
NSAMPLES = ((16, 32), (16, 32), (16, 32), (16, 32))
SA_MLPS = (((16, 16, 32), (32, 32, 64)), ((64, 64, 128), (64, 96, 128)),
           ((128, 196, 256), (128, 196, 256)), ((256, 256, 512), (256, 384, 512)))
FP_MLPS = ((128, 128), (128, 128), (256, 256), (512, 512))


def furthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """(B, npoint) int64 indices of iterative farthest points of ``xyz`` (B, N, 3), starting
    at index 0 as the CUDA op does (squared distances, first index on ties).

    With ``npoint >= N`` it returns all N indices in order (the CUDA op would repeat points).
    """
    return farthest_point_sample(xyz, npoint)


def index_points(xyz: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Points ``xyz`` (B, N, C) at ``idx`` (B, ...) -> (B, ..., C)."""
    B = xyz.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(xyz, 1, flat[..., None].expand(-1, -1, xyz.shape[-1]))
    return out.reshape(*idx.shape, xyz.shape[-1])


def gather_features(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Channels-first ``features`` (B, C, N) at ``idx`` (B, ...) -> (B, C, ...)."""
    B, C, _ = features.shape
    flat = idx.reshape(B, 1, -1).expand(-1, C, -1)
    return torch.gather(features, 2, flat).reshape(B, C, *idx.shape[1:])


@torch.no_grad()
def ball_query(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """(B, S, nsample) int64: per centre of ``new_xyz`` (B, S, 3), the first ``nsample`` indices
    (in index order) of the points of ``xyz`` (B, N, 3) with squared distance < radius**2,
    padded with the first such index; 0 everywhere for a centre with none (CUDA semantics)."""
    N = xyz.shape[1]
    # Exact pairwise distances (no matmul trick) so that a point at the centre is at 0.
    d = torch.cdist(new_xyz, xyz, compute_mode="donot_use_mm_for_euclid_dist")
    inside = d * d < radius * radius
    order = torch.arange(N, device=xyz.device).expand_as(inside)
    key = torch.where(inside, order, torch.full_like(order, N))
    k = min(nsample, N)
    first = key.topk(k, dim=-1, largest=False, sorted=True).values  # the k smallest, ascending
    if k < nsample:  # fewer points than samples: the rest is padding anyway
        first = torch.cat([first, first.new_full((*first.shape[:2], nsample - k), N)], dim=-1)
    head = first[..., :1]
    head = torch.where(head == N, torch.zeros_like(head), head)
    return torch.where(first == N, head.expand_as(first), first)


def query_and_group(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor,
                    features: torch.Tensor | None = None, use_xyz: bool = True) -> torch.Tensor:
    """Ball-query groups: (B, 3 + C, S, nsample) with the coordinates relative to their centre
    (metres) first, then the grouped ``features`` (B, C, N); (B, 3, S, nsample) without them."""
    idx = ball_query(radius, nsample, xyz, new_xyz)
    rel = gather_features(xyz.transpose(1, 2), idx) - new_xyz.transpose(1, 2)[..., None]
    if features is None:
        if not use_xyz:
            raise ValueError("query_and_group: without features, use_xyz must be True")
        return rel
    grouped = gather_features(features, idx)
    return torch.cat([rel, grouped], dim=1) if use_xyz else grouped


@torch.no_grad()
def three_nn(unknown: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The 3 nearest ``known`` (B, m, 3) points of each ``unknown`` (B, n, 3) point:
    L2 distances (B, n, 3) ascending and their indices (B, n, 3) int64."""
    d = torch.cdist(unknown, known, compute_mode="donot_use_mm_for_euclid_dist")
    dist, idx = d.topk(min(3, known.shape[1]), dim=-1, largest=False, sorted=True)
    return dist, idx


def interpolation_weights(dist: torch.Tensor) -> torch.Tensor:
    """Inverse-distance weights (B, n, 3) from L2 distances (B, n, 3), summing to 1 per row."""
    recip = 1.0 / (dist + 1e-8)
    return recip / recip.sum(dim=-1, keepdim=True)


def three_interpolate(features: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted sum of the ``features`` (B, C, m) at ``idx`` (B, n, 3) with ``weight``
    (B, n, 3) -> (B, C, n)."""
    return (gather_features(features, idx) * weight[:, None]).sum(dim=-1)


class SharedMLP(nn.Sequential):
    """1x1 Conv2d (no bias) + BatchNorm2d + ReLU per layer on (B, C, S, K); ``dims`` includes
    the input width."""

    def __init__(self, dims: Sequence[int]) -> None:
        layers: list[nn.Module] = []
        for a, b in pairwise(dims):
            conv = nn.Conv2d(a, b, 1, bias=False)
            nn.init.kaiming_normal_(conv.weight)
            layers += [conv, nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
        super().__init__(*layers)


class PointnetSAModuleMSG(nn.Module):
    """Set abstraction with multi-scale grouping: FPS centres, one ball query + shared MLP +
    max pool per scale, the scales' features concatenated.

    ``mlps[i]`` are the widths after the input (which is ``in_channels`` + 3 with ``use_xyz``).
    forward: ``xyz`` (B, N, 3), ``features`` (B, C_in, N) or None -> centres (B, npoint, 3),
    features (B, sum of the last widths, npoint).
    """

    def __init__(self, npoint: int, radii: Sequence[float], nsamples: Sequence[int],
                 mlps: Sequence[Sequence[int]], in_channels: int = 0, use_xyz: bool = True) -> None:
        super().__init__()
        if not len(radii) == len(nsamples) == len(mlps):
            raise ValueError("PointnetSAModuleMSG: radii, nsamples and mlps need one entry per scale")
        self.npoint, self.radii, self.nsamples, self.use_xyz = npoint, tuple(radii), tuple(nsamples), use_xyz
        c0 = in_channels + (3 if use_xyz else 0)
        self.mlps = nn.ModuleList(SharedMLP([c0, *m]) for m in mlps)
        self.out_channels = sum(m[-1] for m in mlps)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            new_xyz = index_points(xyz, furthest_point_sample(xyz, self.npoint))
        out = []
        for radius, nsample, mlp in zip(self.radii, self.nsamples, self.mlps):
            grouped = query_and_group(radius, nsample, xyz, new_xyz, features, self.use_xyz)
            out.append(mlp(grouped).amax(dim=-1))
        return new_xyz, torch.cat(out, dim=1)


class PointnetFPModule(nn.Module):
    """Feature propagation: 3-NN inverse-distance interpolation of the coarse ``known``
    features onto the ``unknown`` points, concatenated with their skip features, shared MLP.

    ``mlp`` includes the input width (C_known + C_skip). forward: ``unknown`` (B, n, 3),
    ``known`` (B, m, 3), ``unknown_feats`` (B, C_skip, n) or None, ``known_feats``
    (B, C_known, m) -> (B, mlp[-1], n).
    """

    def __init__(self, mlp: Sequence[int]) -> None:
        super().__init__()
        self.mlp = SharedMLP(mlp)

    def forward(self, unknown: torch.Tensor, known: torch.Tensor, unknown_feats: torch.Tensor | None,
                known_feats: torch.Tensor) -> torch.Tensor:
        dist, idx = three_nn(unknown, known)
        feats = three_interpolate(known_feats, idx, interpolation_weights(dist))
        if unknown_feats is not None:
            feats = torch.cat([feats, unknown_feats], dim=1)
        return self.mlp(feats[..., None])[..., 0]


class Pointnet2MSG(nn.Module):
    """The segmentation-style PointNet++ MSG backbone: 4 SA levels, 4 FP levels back to the
    input points. Defaults: the reference configuration (centres 512/256/128/64, radii
    (.01,.02) (.02,.04) (.04,.08) (.08,.16) m, 16/32 neighbours, FP [128,128] [128,128]
    [256,256] [512,512]).

    forward: ``xyz`` (B, N, 3) metres, optional ``features`` (B, input_channels, N) ->
    per-point features (B, fp_mlps[0][-1], N). ``out_channels`` gives that width.
    """

    def __init__(self, input_channels: int = 0, npoints: Sequence[int] = NPOINTS,
                 radii: Sequence[Sequence[float]] = RADII, nsamples: Sequence[Sequence[int]] = NSAMPLES,
                 sa_mlps: Sequence[Sequence[Sequence[int]]] = SA_MLPS,
                 fp_mlps: Sequence[Sequence[int]] = FP_MLPS) -> None:
        super().__init__()
        if not len(npoints) == len(radii) == len(nsamples) == len(sa_mlps) == len(fp_mlps):
            raise ValueError("Pointnet2MSG: npoints, radii, nsamples, sa_mlps and fp_mlps need one entry per level")
        self.sa = nn.ModuleList()
        skip = [input_channels]
        c = input_channels
        for npoint, r, k, m in zip(npoints, radii, nsamples, sa_mlps):
            module = PointnetSAModuleMSG(npoint, r, k, m, in_channels=c)
            self.sa.append(module)
            c = module.out_channels
            skip.append(c)
        self.fp = nn.ModuleList()
        for i, m in enumerate(fp_mlps):
            coarse = fp_mlps[i + 1][-1] if i + 1 < len(fp_mlps) else c
            self.fp.append(PointnetFPModule([coarse + skip[i], *m]))
        self.out_channels = fp_mlps[0][-1]

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        xyzs, feats = [xyz], [features]
        for sa in self.sa:
            x, f = sa(xyzs[-1], feats[-1])
            xyzs.append(x)
            feats.append(f)
        for i in range(len(self.fp) - 1, -1, -1):
            feats[i] = self.fp[i](xyzs[i], xyzs[i + 1], feats[i], feats[i + 1])
        return feats[0]


__all__ = [
    "FP_MLPS",
    "NPOINTS",
    "NSAMPLES",
    "RADII",
    "SA_MLPS",
    "Pointnet2MSG",
    "PointnetFPModule",
    "PointnetSAModuleMSG",
    "SharedMLP",
    "ball_query",
    "furthest_point_sample",
    "gather_features",
    "index_points",
    "interpolation_weights",
    "query_and_group",
    "three_interpolate",
    "three_nn",
]
