"""A reference implementation of the batched ``data_augment`` recipe of HS-Pose, for timing.

HS-Pose (Zheng et al., "HS-Pose: Hybrid Scope Feature Extraction for Category-level Object Pose
Estimation", CVPR 2023) trains with the augmentation of GPV-Pose (Di et al., CVPR 2022), which
extends FS-Net's (Chen et al., CVPR 2021): per sample, with probability 0.3 each,

- ``bb``: box scaling of the object by ``e ~ U(0.8, 1.2)^3`` in its own frame (one factor for
  x and z of the y-symmetric bottle, bowl and can), points, size and model points alike;
- ``rt``: pose perturbation, ``R_m`` from three angles in ``U(-15, 15)`` degrees and
  ``dt ~ U(-5 cm, 5 cm)^3``: ``x' = R_m (x + dt)``, ``R' = R_m R``, ``t' = R_m (t + dt)``;
- ``bc``: box-cage taper of x and z by ``f(y) = (y / s_y + 0.5)(e_up - e_down) + e_down``,
  ``e ~ U(0.8, 1.2)``, for bowls and mugs, with the size re-measured on the model points;
- ``pc``: point noise (here ``N(0, 1 mm)`` per coordinate on the observed points).

Written from that published description (not from their code), as the same kind of work on
the same batch layout as :mod:`augment`'s torch path, so ``benchmarks/augment_throughput.py
--compare-hspose`` times the two side by side. It reproduces none of the label errors listed
in the augmentation notes (the model points are scaled too; the taper uses NOCS-unit ``y``),
and it is a benchmark reference only: no per-step exact-label guarantees beyond these, no NOCS
update, no symmetric canonicalisation, no outliers.
"""
from __future__ import annotations

import math

import torch

from nocsforge.categories import BY_NAME

_Y_SYMMETRIC = (BY_NAME["bottle"].cls_id, BY_NAME["bowl"].cls_id, BY_NAME["can"].cls_id)
_CAGE = (BY_NAME["bowl"].cls_id, BY_NAME["mug"].cls_id)


def _rotation_zyx(angles: torch.Tensor) -> torch.Tensor:
    """(B, 3) angles (x, y, z) in radians -> (B, 3, 3) ``R_z R_y R_x``."""
    cx, cy, cz = torch.cos(angles).unbind(1)
    sx, sy, sz = torch.sin(angles).unbind(1)
    one, zero = torch.ones_like(cx), torch.zeros_like(cx)
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).view(-1, 3, 3)
    return Rz @ Ry @ Rx


def data_augment(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor, size: torch.Tensor,
                 model_points: torch.Tensor, cls_id: torch.Tensor, generator: torch.Generator,
                 p: float = 0.3) -> tuple[torch.Tensor, ...]:
    """The recipe on a batch: points (B, N, 3) camera frame, metres; R (B, 3, 3), t (B, 3) the
    NOCS -> camera pose; size (B, 3) metric extents; model_points (B, M, 3) NOCS; cls_id (B,).
    Returns the new (points, R, t, size, model_points)."""
    B, dev, dt_ = points.shape[0], points.device, points.dtype

    def rand(*shape):
        return torch.rand(*shape, generator=generator, device=dev, dtype=dt_)

    flags = rand(B, 4) < p  # bb, rt, bc, pc: one coin per sample and step
    # Work in the object frame (metric, axis-aligned): c = R^T (x - t).
    c = torch.bmm(points - t[:, None], R)

    # bb: box scaling.
    e = 0.8 + 0.4 * rand(B, 3)
    sym = torch.isin(cls_id, torch.tensor(_Y_SYMMETRIC, device=dev))
    exz = 0.5 * (e[:, 0] + e[:, 2])
    e = torch.where(sym[:, None], torch.stack([exz, e[:, 1], exz], 1), e)
    e = torch.where(flags[:, 0:1], e, torch.ones_like(e))
    c = c * e[:, None]
    size = size * e
    model_points = model_points * e[:, None]
    model_points = model_points / torch.linalg.norm(model_points.amax(1) - model_points.amin(1), dim=1)[:, None, None]

    # bc: box-cage taper of x and z along y (bowls and mugs).
    cage = flags[:, 2] & torch.isin(cls_id, torch.tensor(_CAGE, device=dev))
    up, down = (0.8 + 0.4 * rand(B, 2)).unbind(1)
    ext = model_points.amax(1) - model_points.amin(1)  # NOCS extents
    scale = torch.linalg.norm(size, dim=1)  # metric units of one NOCS unit

    def taper(y_nocs):
        f = (y_nocs / ext[:, 1:2] + 0.5) * (up - down)[:, None] + down[:, None]
        return torch.where(cage[:, None], f, torch.ones_like(f))

    fc = taper(c[..., 1] / scale[:, None])
    c = torch.stack([c[..., 0] * fc, c[..., 1], c[..., 2] * fc], -1)
    fm = taper(model_points[..., 1])
    model_points = torch.stack([model_points[..., 0] * fm, model_points[..., 1], model_points[..., 2] * fm], -1)
    new_ext = model_points.amax(1) - model_points.amin(1)
    size = torch.where(cage[:, None], new_ext * scale[:, None], size)
    model_points = model_points / torch.linalg.norm(new_ext, dim=1)[:, None, None]

    points = torch.bmm(c, R.transpose(1, 2)) + t[:, None]

    # rt: pose perturbation.
    ang = (rand(B, 3) * 2 - 1) * math.radians(15.0)
    Rm = _rotation_zyx(ang)
    eye = torch.eye(3, device=dev, dtype=dt_).expand(B, 3, 3)
    Rm = torch.where(flags[:, 1, None, None], Rm, eye)
    dtr = torch.where(flags[:, 1:2], (rand(B, 3) * 2 - 1) * 0.05, torch.zeros(B, 3, device=dev, dtype=dt_))
    points = torch.bmm(points + dtr[:, None], Rm.transpose(1, 2))
    R = Rm @ R
    t = torch.bmm(Rm, (t + dtr)[..., None])[..., 0]

    # pc: point noise.
    noise = torch.randn(points.shape, generator=generator, device=dev, dtype=dt_) * 0.001
    points = points + noise * flags[:, 3, None, None]
    return points, R, t, size, model_points
