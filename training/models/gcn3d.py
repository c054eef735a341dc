"""3D graph convolution (3D-GCN, Lin et al., CVPR 2020) as HS-Pose extends it (Zheng et al.,
CVPR 2023: the scale/translation-encoding 1x1 branch "STE" and the outlier-robust global
feature "ORL"), shared by LA-Net and GSNet.

Tensors are point-major: vertices (B, N, 3) in any metric frame, features (B, N, C).
A graph convolution with ``S`` supports and ``C_out`` kernels at vertex n:

    f_out(n) = W_c f(n) + mean_s max_{m in kNN(n)} relu(<d_nm, k_s>) (W_s f(m))

with ``d_nm`` the unit direction from n to its neighbour m and ``k_s`` learnable unit support
directions; the surface layer (first layer) uses only the direction term. Neighbours are found
by feature distance in the graph convolutions ("RF-F") and by point distance in the surface
layer and the ORL global feature ("RF-P"), as HS-Pose does.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def knn_index(x: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) indices of the k nearest other rows of x (B, N, C) (self excluded)."""
    k = min(k, x.shape[1] - 1)
    d = torch.cdist(x, x)
    return d.topk(k + 1, dim=-1, largest=False).indices[..., 1:]


def gather_rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C) at idx (B, M, K) -> (B, M, K, C)."""
    B, M, K = idx.shape
    flat = idx.reshape(B, M * K, 1).expand(-1, -1, x.shape[-1])
    return torch.gather(x, 1, flat).view(B, M, K, x.shape[-1])


def local_max(feat: torch.Tensor, vertices: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, C): the max of feat over each vertex and its k - 1 nearest other vertices."""
    if k <= 1:
        return feat
    idx = knn_index(vertices, k - 1)
    self_idx = torch.arange(feat.shape[1], device=feat.device).view(1, -1, 1).expand(feat.shape[0], -1, 1)
    return gather_rows(feat, torch.cat([self_idx, idx], dim=-1)).amax(dim=2)


def nearest_index(target: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
    """(B, N_t) index of the nearest source vertex (B, N_s, 3) of each target vertex (B, N_t, 3)."""
    return torch.cdist(target, source).argmin(dim=-1)


def upsample_nearest(feat: torch.Tensor, target: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
    """Features of the source vertices (B, N_s, C) copied to the nearest target vertices."""
    idx = nearest_index(target, source)
    return torch.gather(feat, 1, idx[..., None].expand(-1, -1, feat.shape[-1]))


def orl_global(feat: torch.Tensor, vertices: torch.Tensor, k: int) -> torch.Tensor:
    """HS-Pose's outlier-robust global feature: the mean over points of the max over each
    point's k spatial neighbours, broadcast back to (B, N, C)."""
    local = gather_rows(feat, knn_index(vertices, k)).amax(dim=2)
    return local.mean(dim=1, keepdim=True).expand_as(feat)


class SurfaceConv(nn.Module):
    """HS-Pose's first layer (``HSlayer_surface``): direction-only graph convolution on the
    vertices + ORL fusion + the STE branch (1x1 conv of the coordinates)."""

    def __init__(self, kernels: int, supports: int) -> None:
        super().__init__()
        self.kernels, self.supports = kernels, supports
        self.directions = nn.Parameter(torch.empty(3, supports * kernels))
        self.ste = nn.Conv1d(3, kernels, 1, bias=False)
        self.orl = nn.Conv1d(2 * kernels, kernels, 1, bias=False)
        bound = 1.0 / math.sqrt(supports * kernels)
        nn.init.uniform_(self.directions, -bound, bound)

    def forward(self, vertices: torch.Tensor, k: int) -> torch.Tensor:
        B, N, _ = vertices.shape
        idx = knn_index(vertices, k)
        d = F.normalize(gather_rows(vertices, idx) - vertices[:, :, None], dim=-1)
        theta = torch.relu(d @ F.normalize(self.directions, dim=0))  # (B, N, k, S*K)
        feat = theta.view(B, N, idx.shape[-1], self.supports, self.kernels).amax(dim=2).mean(dim=2)
        feat = feat + conv_points(self.orl, torch.cat([feat, orl_global(feat, vertices, k)], -1))
        return feat + conv_points(self.ste, vertices)


class GraphConv(nn.Module):
    """HS-Pose's graph convolution (``HS_layer``): feature-distance receptive field, centre +
    support kernels, ORL fusion, plus the STE branch (a 1x1 conv of the input features)."""

    def __init__(self, c_in: int, c_out: int, supports: int) -> None:
        super().__init__()
        self.c_out, self.supports = c_out, supports
        self.weights = nn.Parameter(torch.empty(c_in, (supports + 1) * c_out))
        self.bias = nn.Parameter(torch.empty((supports + 1) * c_out))
        self.directions = nn.Parameter(torch.empty(3, supports * c_out))
        self.ste = nn.Conv1d(c_in, c_out, 1, bias=False)
        self.orl = nn.Conv1d(2 * c_out, c_out, 1, bias=False)
        bound = 1.0 / math.sqrt(c_out * (supports + 1))
        for p in (self.weights, self.bias, self.directions):
            nn.init.uniform_(p, -bound, bound)

    def forward(self, vertices: torch.Tensor, feat: torch.Tensor, k: int) -> torch.Tensor:
        B, N, _ = vertices.shape
        idx = knn_index(feat, k)
        kk = idx.shape[-1]
        d = F.normalize(gather_rows(vertices, idx) - vertices[:, :, None], dim=-1)
        theta = torch.relu(d @ F.normalize(self.directions, dim=0))  # (B, N, k, S*C)
        lin = feat @ self.weights + self.bias
        centre, support = lin[..., :self.c_out], lin[..., self.c_out:]
        act = (theta * gather_rows(support, idx)).view(B, N, kk, self.supports, self.c_out)
        out = centre + act.amax(dim=2).mean(dim=2)
        out = out + conv_points(self.orl, torch.cat([out, orl_global(out, vertices, k)], -1))
        return out + conv_points(self.ste, feat)


class GraphPool(nn.Module):
    """3D-GCN pooling: max over each vertex's ``neighbours`` nearest vertices, then keep
    N // rate vertices. Training keeps a random subset (as HS-Pose's ``torch.randperm``, drawn
    from the seeded torch generator); evaluation keeps every rate-th vertex, so that a
    prediction does not depend on the random state."""

    def __init__(self, rate: int = 4, neighbours: int = 4) -> None:
        super().__init__()
        self.rate, self.neighbours = rate, neighbours

    def forward(self, vertices: torch.Tensor, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        N = vertices.shape[1]
        pooled = gather_rows(feat, knn_index(vertices, self.neighbours)).amax(dim=2)
        n_keep = max(N // self.rate, 1)
        if self.training:
            keep = torch.randperm(N, device=vertices.device)[:n_keep]
        else:
            keep = torch.arange(0, n_keep * self.rate, self.rate, device=vertices.device)
        return vertices[:, keep], pooled[:, keep]


def conv_points(conv: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """A channel-first module (Conv1d, BatchNorm1d, ...) applied to point-major x (B, N, C)."""
    return conv(x.transpose(1, 2)).transpose(1, 2)
