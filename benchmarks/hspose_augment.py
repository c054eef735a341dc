"""A reference implementation of the batched ``data_augment`` recipe of HS-Pose, for timing.

HS-Pose (Zheng et al., "HS-Pose: Hybrid Scope Feature Extraction for Category-level Object Pose
Estimation", CVPR 2023) trains with the augmentation of GPV-Pose (Di et al., CVPR 2022), which
extends FS-Net's (Chen et al., CVPR 2021), run on the whole batch inside the network's forward
pass. Its published recipe, as reproduced here step by step:

- the data loader draws, per sample, the box-scaling factors ``aug_bb ~ U(0.8, 1.2)^3``, a shift
  ``aug_rt_t ~ U(-5 cm, 5 cm)^3`` and a rotation ``aug_rt_r = R_z R_y R_x`` from three angles in
  ``U(-15, 15)`` degrees (:func:`draw_loader_params`; HS-Pose does this per sample in its
  dataset, outside ``data_augment``, so the benchmark draws them outside the timed call);
- ``data_augment`` then draws one coin per sample and step and runs four steps in order, each
  computed for the **whole batch** in the (B, N, 3) layout with ``torch.matmul`` on transposed
  views and merged with ``torch.where`` on the flags:

  1. ``bb`` (p = 0.3): points to the object frame ``R^T (x - t)``, times ``aug_bb`` (x and z
     factors averaged for y-symmetric instances), back to the camera; size and model points
     times the same factors;
  2. ``rt`` (p = 0.3): ``x' = R_m (x + dt)``, ``R' = R_m R``, ``t' = R_m (t + dt)``;
  3. ``bc`` (p = 0.3, bowls and mugs): a second trip to the object frame, x and z tapered by
     ``f(y) = (y / s_y + 0.5)(e_up - e_down) + e_down`` with ``e ~ U(0.8, 1.2)`` drawn in the
     call, back to the camera; the model points tapered the same way and the size re-measured
     as their extent times the NOCS scale;
  4. ``pc`` (p = 0.2): relative point noise ``x + u (x - t)``, ``u ~ U(0, r)`` per coordinate.

Written from that published description (not from their code), with the same operations on the
same batch layout, so ``benchmarks/augment_throughput.py --compare-hspose`` times the two side by
side. One difference: the taper of the model points uses ``s_y`` in NOCS units (``s_y /
nocs_scale``), where HS-Pose divides NOCS-unit model points by the metric ``s_y`` (a unit mix
described in :mod:`augment.shape`); the cost is the same. It is a benchmark reference only:
it returns HS-Pose's outputs (points, R, t, size), with no NOCS update, no renormalised model
points, no non-linear warp, no outliers and no symmetric canonicalisation.
"""
from __future__ import annotations

import math

import torch

from nocsforge_core.categories import BY_NAME

CAGE_IDS = (BY_NAME["bowl"].cls_id, BY_NAME["mug"].cls_id)


def rotation_zyx(angles: torch.Tensor) -> torch.Tensor:
    """(B, 3) angles (x, y, z) in radians -> (B, 3, 3) ``R_z R_y R_x``."""
    cx, cy, cz = torch.cos(angles).unbind(1)
    sx, sy, sz = torch.sin(angles).unbind(1)
    one, zero = torch.ones_like(cx), torch.zeros_like(cx)
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).view(-1, 3, 3)
    return Rz @ Ry @ Rx


def draw_loader_params(batch_size: int, generator: torch.Generator, dtype: torch.dtype = torch.float32,
                       device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """What HS-Pose's data loader draws per sample: ``aug_bb`` (B, 3), ``aug_rt_t`` (B, 3) metres,
    ``aug_rt_r`` (B, 3, 3)."""
    def rand(*shape):
        return torch.rand(*shape, generator=generator, dtype=dtype).to(device)

    aug_bb = 0.8 + 0.4 * rand(batch_size, 3)
    aug_rt_t = (rand(batch_size, 3) * 2 - 1) * 0.05
    aug_rt_r = rotation_zyx((rand(batch_size, 3) * 2 - 1) * math.radians(15.0))
    return aug_bb, aug_rt_t, aug_rt_r


def data_augment(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor, size: torch.Tensor,
                 model_points: torch.Tensor, nocs_scale: torch.Tensor, sym: torch.Tensor, cls_id: torch.Tensor,
                 aug_bb: torch.Tensor, aug_rt_t: torch.Tensor, aug_rt_r: torch.Tensor, generator: torch.Generator,
                 p: float = 0.3, p_pc: float = 0.2, r_pc: float = 0.002) -> tuple[torch.Tensor, ...]:
    """The recipe on a batch: points (B, N, 3) camera frame, metres; R (B, 3, 3), t (B, 3) the
    NOCS -> camera pose; size (B, 3) metric extents; model_points (B, M, 3) NOCS units;
    nocs_scale (B,) metres (the metric diagonal); sym (B,) bool, y-symmetric; cls_id (B,) 1-based;
    the loader's parameters of :func:`draw_loader_params`. Returns the new (points, R, t, size)."""
    B, dev, dt_ = points.shape[0], points.device, points.dtype

    def coin(prob):
        return torch.rand((B, 1), generator=generator, dtype=dt_).to(dev) < prob

    def to_object(x, R, t):  # (B, N, 3) camera -> object frame, metres
        return torch.matmul(R.transpose(-1, -2), (x - t.unsqueeze(-2)).transpose(-1, -2)).transpose(-1, -2)

    def to_camera(c, R, t):
        return (torch.matmul(R, c.transpose(-2, -1)) + t.unsqueeze(-1)).transpose(-2, -1)

    # 1. bb: box scaling.
    flag = coin(p)
    e = torch.where(sym.unsqueeze(-1), (aug_bb + aug_bb[:, [2, 1, 0]]) / 2.0, aug_bb)
    new = to_camera(to_object(points, R, t) * e.unsqueeze(-2), R, t)
    points = torch.where(flag.unsqueeze(-1), new, points)
    size = torch.where(flag, size * e, size)
    model_points = torch.where(flag.unsqueeze(-1), model_points * e.unsqueeze(-2), model_points)

    # 2. rt: pose perturbation.
    flag = coin(p)
    new = torch.matmul(aug_rt_r, (points + aug_rt_t.unsqueeze(-2)).transpose(-2, -1)).transpose(-2, -1)
    points = torch.where(flag.unsqueeze(-1), new, points)
    R = torch.where(flag.unsqueeze(-1), torch.matmul(aug_rt_r, R), R)
    t = torch.where(flag, torch.matmul(aug_rt_r, (t + aug_rt_t).unsqueeze(-1)).squeeze(-1), t)

    # 3. bc: box-cage taper of x and z along y (bowls and mugs).
    flag = coin(p) & torch.isin(cls_id, torch.tensor(CAGE_IDS, device=dev)).unsqueeze(-1)
    e_up = 0.8 + 0.4 * torch.rand((B, 1), generator=generator, dtype=dt_).to(dev)
    e_down = 0.8 + 0.4 * torch.rand((B, 1), generator=generator, dtype=dt_).to(dev)
    c = to_object(points, R, t)
    s_y = size[..., 1].unsqueeze(-1)
    f = (c[..., 1] + s_y / 2.0) / s_y * (e_up - e_down) + e_down
    c[..., 0] = c[..., 0] * f
    c[..., 2] = c[..., 2] * f
    new = to_camera(c, R, t)
    m = model_points * 1.0
    s_y_nocs = s_y / nocs_scale.unsqueeze(-1)
    fm = (m[..., 1] + s_y_nocs / 2.0) / s_y_nocs * (e_up - e_down) + e_down
    m[..., 0] = m[..., 0] * fm
    m[..., 2] = m[..., 2] * fm
    new_size = (torch.max(m, dim=1)[0] - torch.min(m, dim=1)[0]) * nocs_scale.unsqueeze(-1)
    points = torch.where(flag.unsqueeze(-1), new, points)
    size = torch.where(flag, new_size, size)

    # 4. pc: relative point noise.
    flag = coin(p_pc)
    u = torch.rand(points.shape, generator=generator, dtype=dt_).to(dev) * r_pc
    points = torch.where(flag.unsqueeze(-1), points + u * (points - t.unsqueeze(1)), points)
    return points, R, t, size
