"""Pose augmentation: the rotation / translation perturbation, and the canonical rotation of
y-symmetric objects.

- ``pose`` (FS-Net, CVPR 2021; GPV-Pose, HS-Pose, Query6DoF "rt", p = 0.3): ``dt ~ U(-50 mm,
  50 mm)^3``, ``R_m = R_z R_y R_x`` with each angle ``U(-15 deg, 15 deg)``; ``x' = R_m (x + dt)``,
  ``R' = R_m R``, ``t' = R_m (t + dt)``. NOCS, model points and size are unchanged, and
  ``x' = ||size|| R' nocs + t'`` holds exactly.
- ``canonicalize_symmetric`` (SPD, Tian et al., ECCV 2020; DPDN, Lin et al., ECCV 2022;
  Query6DoF): for instances symmetric about NOCS +y (bottle, bowl, can; a mug whose handle is
  hidden) the rotation about y is unobservable, so it is fixed: ``a = R00 + R22``,
  ``b = R02 - R20``, ``S = [[a, 0, -b], [0, 1, 0], [b, 0, a]] / sqrt(a^2 + b^2)``, ``R <- R S``,
  ``nocs <- nocs S`` (rows). Afterwards ``R02 = R20`` and ``R00 + R22 >= 0``; it is idempotent.
  Model points and size stay: the model of a symmetric object is invariant under the rotation,
  and a hidden-handle mug keeps its true model and box (as in SPD's loader).
"""
from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
import torch
from pydantic import Field

from augment.draws import rand, uniform_numpy
from augment.layout import update_rows
from augment.step import Step, symmetric_mask_numpy, symmetric_mask_torch, xp_of


def euler_zyx(angles):
    """``R_z(c) R_y(b) R_x(a)`` for angles ``(a, b, c)`` radians: (3,) -> (3, 3) or (B, 3) -> (B, 3, 3)."""
    xp = xp_of(angles)
    c, s = xp.cos(angles), xp.sin(angles)
    ca, cb, cc = c.unbind(-1) if xp is torch else (c[..., 0], c[..., 1], c[..., 2])
    sa, sb, sc = s.unbind(-1) if xp is torch else (s[..., 0], s[..., 1], s[..., 2])
    sbsa, sbca = sb * sa, sb * ca
    rows = [
        cc * cb, cc * sbsa - sc * ca, cc * sbca + sc * sa,
        sc * cb, sc * sbsa + cc * ca, sc * sbca - cc * sa,
        -sb, cb * sa, cb * ca,
    ]
    return xp.stack(rows, -1).reshape(*angles.shape[:-1], 3, 3)


def perturb_pose(cf, angles, shift):
    """Shift by ``shift`` (metres), then rotate by ``euler_zyx(angles)`` about the camera origin:
    points, R and t of a channel-first sample (points (3, N), params (3,)) or batch (points
    (B, 3, N), params (B, 3))."""
    Rm = euler_zyx(angles)
    out = dict(cf)
    out["R"] = Rm @ cf["R"]
    out["t"] = (Rm @ (cf["t"] + shift)[..., None])[..., 0]
    if "points" in cf:
        out["points"] = Rm @ (cf["points"] + shift[..., None])
    return out


class Pose(Step):
    """The "rt" perturbation: rotation within ``max_angle_deg`` per Euler angle and shift within
    ``max_shift_m`` per axis, both uniform."""

    name: Literal["pose"] = "pose"
    p: float = Field(0.3, ge=0.0, le=1.0)
    max_angle_deg: float = Field(15.0, ge=0.0, le=180.0)
    max_shift_m: float = Field(0.05, ge=0.0)
    kind: ClassVar[str] = "pose"
    needs: ClassVar[tuple[str, ...]] = ("R", "t")

    def _draw_numpy(self, rng, sample):
        a = np.deg2rad(self.max_angle_deg)
        return {"angles": uniform_numpy(rng, -a, a, 3), "shift": uniform_numpy(rng, -self.max_shift_m, self.max_shift_m, 3)}

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        u = rand(generator, (B, 6), device, dtype) * 2.0 - 1.0
        return {"angles": u[:, :3] * np.deg2rad(self.max_angle_deg), "shift": u[:, 3:] * self.max_shift_m}

    def _apply_numpy(self, sample, params):
        cf = dict(sample)
        if "points" in sample:
            cf["points"] = np.asarray(sample["points"], dtype=np.float64).T
        out = perturb_pose(cf, np.asarray(params["angles"]), np.asarray(params["shift"]))
        if "points" in sample:
            out["points"] = np.ascontiguousarray(out["points"].T)
        return out

    def _apply_torch(self, cf, params):
        def fn(sub, take):
            dtype = sub["R"].dtype
            angles, shift = take(params["angles"]), take(params["shift"])
            Rm = euler_zyx(angles if angles.dtype == dtype else angles.to(dtype))
            shift = (shift if shift.dtype == dtype else shift.to(dtype)).unsqueeze(-1)
            new = {"R": torch.bmm(Rm, sub["R"]), "t": torch.baddbmm(torch.bmm(Rm, shift), Rm, sub["t"].unsqueeze(-1)).squeeze(-1)}
            if "points" in sub:  # R_m (x + dt), with the shift inside the product
                new["points"] = torch.bmm(Rm, sub["points"].add_(shift) if sub["points"] is not cf["points"] else sub["points"] + shift)
            return new

        return update_rows(cf, params["active"], fn, ("R", "t", "points"))


def symmetry_rotation(R):
    """The rotation ``S`` about y that canonicalises ``R`` (SPD): (3, 3) -> (3, 3) or batched.
    Where ``R00 + R22`` and ``R02 - R20`` both vanish (y axis flipped) ``S`` is the identity."""
    xp = xp_of(R)
    a = R[..., 0, 0] + R[..., 2, 2]
    b = R[..., 0, 2] - R[..., 2, 0]
    r = (a * a + b * b) ** 0.5
    ok = r > 1e-9
    inv = xp.where(ok, 1.0 / xp.where(ok, r, 1.0), 0.0)
    ca = xp.where(ok, a * inv, 1.0)
    sb = b * inv  # 0 where not ok
    zero = sb * 0.0
    rows = [ca, zero, -sb, zero, zero + 1.0, zero, sb, zero, ca]
    return xp.stack(rows, -1).reshape(*R.shape[:-2], 3, 3)


class CanonicalizeSymmetric(Step):
    """Canonical rotation about y for y-symmetric instances (SPD / DPDN / Query6DoF)."""

    name: Literal["canonicalize_symmetric"] = "canonicalize_symmetric"
    p: float = Field(1.0, ge=0.0, le=1.0)
    kind: ClassVar[str] = "pose"
    needs: ClassVar[tuple[str, ...]] = ("R", "cls_id")

    def applies_numpy(self, sample) -> bool:
        return symmetric_mask_numpy(sample)

    def applies_torch(self, batch) -> torch.Tensor:
        return symmetric_mask_torch(batch)

    def _apply_numpy(self, sample, params):
        S = symmetry_rotation(np.asarray(sample["R"], dtype=np.float64))
        out = dict(sample)
        out["R"] = sample["R"] @ S
        if "nocs" in sample:
            out["nocs"] = sample["nocs"] @ S
        return out

    def _apply_torch(self, cf, params):
        def fn(sub, take):
            S = symmetry_rotation(sub["R"])
            new = {"R": sub["R"] @ S}
            if "nocs" in sub:
                new["nocs"] = S.transpose(1, 2) @ sub["nocs"]  # rows: nocs S
            return new

        return update_rows(cf, params["active"], fn, ("R", "nocs"))
