"""SPD's point-cloud autoencoder (Tian et al., ECCV 2020, "Shape Prior Deformation for
Categorical 6D Object Pose and Size Estimation", Sec. 3.2), used to decode a category's mean
embedding into its shape prior.

Encoder: a PointNet (shared per-point MLP 3 -> 64 -> 128, the global max-pooled 128-d feature
concatenated back to every point, MLP 256 -> 256 -> 1024, max pool, a linear layer to the
``code_dim``-d code; SPD's widths). Decoder: MLP code -> 512 -> 1024 -> 3 * n_points. Loss: the
Chamfer distance between decoded and input points (NOCS frame, unit diagonal).
Departure: the decoder's output passes through ``0.5 * tanh`` so that decoded points stay in
the NOCS cube [-0.5, 0.5]^3 (SPD's last layer is linear).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B,) symmetric Chamfer distance of (B, N, 3) and (B, M, 3): the mean squared distance
    to the nearest point of the other set, summed over both directions (SPD's loss)."""
    d = torch.cdist(a, b).pow(2)
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


class PointAutoencoder(nn.Module):
    """(B, N, 3) NOCS points -> code (B, code_dim) -> (B, n_points, 3) points."""

    def __init__(self, code_dim: int = 512, n_points: int = 1024, width: int = 1):
        super().__init__()
        w = max(1, int(width))  # 1 = SPD's widths; tests use smaller ones through ``width``
        c1, c2, c3, c4, d1, d2 = (64 // w, 128 // w, 256 // w, 1024 // w, 512 // w, 1024 // w)
        self.n_points = int(n_points)
        self.local = nn.Sequential(nn.Conv1d(3, c1, 1), nn.ReLU(), nn.Conv1d(c1, c2, 1), nn.ReLU())
        self.glob = nn.Sequential(nn.Conv1d(2 * c2, c3, 1), nn.ReLU(), nn.Conv1d(c3, c4, 1), nn.ReLU())
        self.fc = nn.Linear(c4, code_dim)
        self.decoder = nn.Sequential(nn.Linear(code_dim, d1), nn.ReLU(), nn.Linear(d1, d2), nn.ReLU(),
                                     nn.Linear(d2, 3 * self.n_points))

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        x = self.local(points.transpose(1, 2))
        g = x.max(dim=2, keepdim=True).values.expand_as(x)
        x = self.glob(torch.cat([x, g], dim=1)).max(dim=2).values
        return self.fc(x)

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        return 0.5 * torch.tanh(self.decoder(code)).view(-1, self.n_points, 3)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(points))


def train_autoencoder(models: np.ndarray, *, code_dim: int, n_points: int, epochs: int, lr: float,
                      batch_size: int, seed: int, width: int = 1,
                      progress: bool = False) -> tuple[PointAutoencoder, list[float]]:
    """Train on ``models`` (K, P, 3) NOCS points (every category together, as SPD) with Adam;
    seeded (init and batch order) without touching the global RNG. Returns the model (eval
    mode) and the mean Chamfer loss of each epoch. ``progress``: a bar over the epochs."""
    data = torch.as_tensor(np.asarray(models, np.float32))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = PointAutoencoder(code_dim, n_points, width)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    history = []
    net.train()
    from tqdm import tqdm

    for _ in tqdm(range(epochs), desc="prior: autoencoder epochs", unit="epoch", disable=not progress,
                  dynamic_ncols=True):
        order = torch.randperm(len(data), generator=gen)
        total = 0.0
        for a in range(0, len(data), batch_size):
            batch = data[order[a:a + batch_size]]
            loss = chamfer(net(batch), batch).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(batch)
        history.append(total / len(data))
    return net.eval(), history


@torch.no_grad()
def reconstruction_error(net: PointAutoencoder, models: np.ndarray) -> float:
    """Mean Chamfer distance between ``models`` (K, P, 3) and their reconstructions."""
    data = torch.as_tensor(np.asarray(models, np.float32))
    return float(chamfer(net(data), data).mean())
