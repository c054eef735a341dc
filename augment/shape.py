"""Shape augmentation: deformations of canonical object points with an exact label rule.

Each deformation is a map ``q -> q'`` of canonical points (object frame, any uniform unit) that
depends on the box extents only through ratios, so one formula serves the metric observation,
its NOCS coordinates and the model points. The label rule (:func:`deform_labels`) is shared:

1. observed points go to the object frame, ``p = R^T (x - t) / ||size||`` (NOCS units);
2. points, NOCS and model points are deformed by the same map;
3. the new metric size is the tight extent of the deformed **model** points (never of the partial
   observation) times the old diagonal; the box is re-centred (``t`` moves by ``R c``) where the
   deformation moves its centre (a taper of an asymmetric mug does);
4. NOCS and model points are renormalised by the new diagonal, so the unit diagonal and
   ``points = ||size|| R nocs + t`` hold exactly.

Recipes and published parameter ranges (the defaults here):

- ``box_scale``: FS-Net (Chen et al., CVPR 2021) box scaling ``e ~ U(0.8, 1.2)^3``, reused by
  GPV-Pose (Di et al., CVPR 2022), HS-Pose (Zheng et al., CVPR 2023) and Query6DoF (Wang et al.,
  ICCV 2023) with p = 0.3 and one factor for x and z of y-symmetric objects. FS-Net's flare
  ``f(y) = 1 + sigma (y - y_min) / l_y``, ``sigma ~ U(-0.2, 0.2)`` for bowls and mugs, is an option
  (``flare: true``); unlike FS-Net, the flare is reflected in the size label.
- ``box_cage``: GPV-Pose's linear taper of x and z from ``e_down`` at the bottom to ``e_up`` at the
  top, ``e ~ U(0.8, 1.2)``, bowl and mug. ``p_y`` and ``s_y`` are taken in the same units (GPV-Pose
  and HS-Pose divide unit-diagonal model points by the metric ``s_y``, spanning 0.19-1.81).
- ``nonlinear``: RBP-Pose (Zhang et al., ECCV 2022) cubic warp ``p_a <- p_a (r_min + 4 (r_max -
  r_min) p_a^2 / s_a^2)``, ``r_max ~ U(1.1, 1.3)``, ``r_min ~ U(0.7, 0.9)``, along y for bottle,
  bowl, can, mug and x for camera, laptop excluded (Query6DoF's use, p = 0.3, skipped where the
  box cage fired).

Mesh path: :func:`augment.pipeline.deform_mesh_vertices` makes a new instance from NOCS-normalised
mesh vertices before rendering, so its NOCS maps and labels come from the deformed mesh.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field, PrivateAttr, model_validator

from nocsforge_core.categories import CATEGORY_NAMES
from augment.draws import rand, uniform_numpy
from augment.layout import cf_block, CF_KEYS
from augment.step import (
    amax,
    amin,
    class_names_to_ids,
    class_table,
    lookup_torch,
    norm_last,
    Step,
    symmetric_mask_numpy,
    symmetric_mask_torch,
    xp_of,
)

SHAPE_NEEDS = ("model_points", "size", "R", "t", "cls_id")
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


# ---------------------------------------------------------------------------------------------
# The deformations, channel-first: q is (3, K) numpy (a transposed view of a sample's (K, 3)) or
# (B, 3, K) torch canonical points; size (3,) / (B, 3) box extents in the unit of q; per-sample
# parameters are 0-d / (B,) scalars or (3,) / (B, 3) vectors. Written once with broadcasting so the
# numpy and torch paths run the same formula. Each is q * (c0 + c1 * u) with per-sample, per-axis
# coefficients, which keeps the torch kernels to a few contiguous passes.
# ---------------------------------------------------------------------------------------------
def scale_deform(q, size, e):
    """Box scaling: ``q * e`` (e: per-axis factors)."""
    return q * e[..., :, None]


def taper_coefficients(size, e_up, e_down):
    """``(c0, c1)``, each (…, 3, 1), of the taper factor ``c0 + c1 q_y`` (see :func:`taper_deform`)."""
    xp = xp_of(size)
    slope = (e_up - e_down) / size[..., 1]
    mid = 0.5 * (e_up - e_down) + e_down  # the factor at q_y = 0
    zero = slope * 0.0
    return xp.stack([mid, zero + 1.0, mid], -1)[..., None], xp.stack([slope, zero, slope], -1)[..., None]


def taper_deform(q, size, e_up, e_down):
    """Linear taper of x and z along y: factor ``e_down`` at the box bottom (``q_y = -s_y / 2``),
    ``e_up`` at the top, linear in between (GPV-Pose's box cage; FS-Net's flare with e_down = 1):
    ``f = (q_y / s_y + 0.5) (e_up - e_down) + e_down``, with q_y and s_y in one unit."""
    c0, c1 = taper_coefficients(size, e_up, e_down)
    return q * (c0 + c1 * q[..., 1:2, :])


def cubic_coefficients(size, r_max, r_min, axis_onehot):
    """``(c0, c1)``, each (…, 3, 1), of the warp factor ``c0 + c1 q^2`` (see :func:`cubic_deform`)."""
    c0 = 1.0 + axis_onehot * (r_min - 1.0)[..., None]
    c1 = axis_onehot * (4.0 * (r_max - r_min))[..., None] / (size * size)
    return c0[..., None], c1[..., None]


def cubic_deform(q, size, r_max, r_min, axis_onehot):
    """RBP-Pose's monotone cubic warp ``q_a (r_min + 4 (r_max - r_min) q_a^2 / s_a^2)`` along the
    axis marked by ``axis_onehot`` (3,) / (B, 3); an all-zero row leaves the points unchanged."""
    c0, c1 = cubic_coefficients(size, r_max, r_min, axis_onehot)
    return q * (c0 + c1 * (q * q))


# In-place torch forms of the taper and the warp for the torch path (:func:`deform_rows_`): the
# same floating-point operations in the same order on the channels they change, so the same bits
# (tested), without a fresh (n, 3, K) temporary per operation (each costs page faults on a large
# array). A channel whose factor is exactly 1 (c0 = 1, c1 = 0: the taper's y, the warp's axes
# that no class uses) is left as it is, which is what multiplying it by 1 gives for finite values.
def taper_deform_(q: torch.Tensor, size, e_up, e_down) -> torch.Tensor:
    c0, c1 = taper_coefficients(size, e_up, e_down)
    f = torch.mul(c1[..., :1, :], q[..., 1:2, :]).add_(c0[..., :1, :])  # x and z share it (…, 1, K)
    q[..., 0::2, :].mul_(f)
    return q


def cubic_deform_(q: torch.Tensor, size, r_max, r_min, axis_onehot, channels: slice = slice(0, 3)) -> torch.Tensor:
    """``channels``: the rows that ``axis_onehot`` may mark (the others are left unchanged)."""
    c0, c1 = cubic_coefficients(size, r_max, r_min, axis_onehot)
    qa = q[..., channels, :]
    qa.mul_(torch.mul(qa, qa).mul_(c1[..., channels, :]).add_(c0[..., channels, :]))
    return q


def deform_labels(cf: Mapping[str, Any], deform) -> dict[str, Any]:
    """Apply ``deform(q, size_nocs)`` to a channel-first sample / batch and update every label.

    cf: ``model_points`` (…, 3, M) NOCS units, ``size`` (…, 3) metres, ``R`` (…, 3, 3), ``t`` (…, 3);
    ``points`` (…, 3, N) camera frame and ``nocs`` (…, 3, N) are deformed when present. Returns
    a new dict; the input is not modified.
    """
    xp = xp_of(cf["model_points"])
    out = dict(cf)
    size, R, t = cf["size"], cf["R"], cf["t"]
    d = norm_last(size)  # old diagonal, metres (…, 1)
    size_n = size / d  # extents in NOCS units
    # One map for all three point sets, in NOCS units: observed points R^T (x - t) / d, NOCS, model.
    parts = []
    if "points" in cf:
        parts.append((R.swapaxes(-1, -2) / d[..., None]) @ (cf["points"] - t[..., None]))
    if "nocs" in cf:
        parts.append(cf["nocs"])
    parts.append(cf["model_points"])
    q = deform(xp.concatenate(parts, -1) if len(parts) > 1 else parts[0], size_n)
    n_pts = cf["points"].shape[-1] if "points" in cf else 0
    n_nocs = cf["nocs"].shape[-1] if "nocs" in cf else 0
    model = q[..., n_pts + n_nocs :]
    lo, hi = amin(model, -1), amax(model, -1)
    centre = (lo + hi) / 2.0
    extent = hi - lo
    k = norm_last(extent)  # new diagonal in old NOCS units
    labels = (q[..., n_pts:] - centre[..., None]) / k[..., None]  # NOCS and model, renormalised
    out["model_points"] = labels[..., n_nocs:]
    if "nocs" in cf:
        out["nocs"] = labels[..., :n_nocs]
    out["size"] = extent * d
    # Re-centre the box: the object origin moves to the new box centre, x = R p + t still holds.
    out["t"] = t + (R @ (centre * d)[..., None])[..., 0]
    if "points" in cf:
        out["points"] = (R * d[..., None]) @ q[..., :n_pts] + t[..., None]
    return out


def deform_sample(sample: Mapping[str, Any], deform) -> dict[str, Any]:
    """:func:`deform_labels` for one numpy sample in its (K, 3) layout."""
    cf = dict(sample)
    for key in ("points", "nocs", "model_points"):
        if key in sample:
            cf[key] = np.asarray(sample[key], dtype=np.float64).T
    out = deform_labels(cf, deform)
    for key in ("points", "nocs", "model_points"):
        if key in sample:
            out[key] = np.ascontiguousarray(out[key].T)
    return out


class _ShapeStep(Step):
    kind: ClassVar[str] = "shape"
    needs: ClassVar[tuple[str, ...]] = SHAPE_NEEDS
    _table: np.ndarray = PrivateAttr(default=None)

    def model_post_init(self, __context) -> None:
        if tuple(self.classes) == tuple(CATEGORY_NAMES):
            # the default, "every category": of whatever category set the data holds (ids 1..255)
            self._table = class_table(range(1, 256))
        else:
            self._table = class_table(class_names_to_ids(self.classes, f"{self.name}.classes"))

    def applies_numpy(self, sample) -> bool:
        return bool(self._table[int(sample["cls_id"])])

    def applies_torch(self, batch) -> torch.Tensor:
        return lookup_torch(self._table, batch["cls_id"])

    def deform(self, q, size, params):  # pragma: no cover - abstract
        raise NotImplementedError

    def deform_(self, q: torch.Tensor, size, params) -> torch.Tensor:
        """:meth:`deform` on a torch ``q`` in place."""
        return q.copy_(self.deform(q, size, params))

    def _apply_numpy(self, sample, params):
        return deform_sample(sample, lambda q, size: self.deform(q, size, params))

    def _apply_torch(self, cf, params):
        # Only the active samples are deformed (a step with p = 0.3 costs about 0.3 of the batch).
        active = params["active"]
        idx = torch.nonzero(active, as_tuple=False)[:, 0]
        if idx.numel() == 0:
            return dict(cf)
        full = idx.numel() == active.numel()
        dtype = cf["model_points"].dtype
        p = {k: v if full else v.index_select(0, idx) for k, v in params.items() if k != "active"}
        p = {k: v if v.dtype == dtype else v.to(dtype) for k, v in p.items()}  # (a no-op .to still costs a call)
        return deform_rows_(cf, None if full else idx, lambda q, size: self.deform_(q, size, p))


def deform_rows_(cf: Mapping[str, Any], idx: torch.Tensor | None, deform_) -> dict[str, Any]:
    """:func:`deform_labels` for the rows ``idx`` (None: all) of a channel-first torch batch, with
    an in-place deformation ``deform_(q, size_nocs)``: the same label rule and the same
    operations, with fewer temporaries and kernel launches. The point arrays of ``cf`` are owned
    by the run (:func:`augment.layout.to_cf`) and updated in place; ``t`` and ``size`` out of
    place. With the run's block (:func:`augment.layout.cf_block`) the rows are gathered and
    written back once, as one (n, 3, N + N + M) array."""
    def take(x):
        return x if idx is None else x.index_select(0, idx)

    R, t, size = take(cf["R"]), take(cf["t"]), take(cf["size"])
    d = torch.linalg.vector_norm(size, dim=-1, keepdim=True)  # old diagonal, metres (n, 1)
    to_object = R.transpose(1, 2).div(d.unsqueeze(-1))
    n_pts = cf["points"].shape[-1] if "points" in cf else 0
    n_nocs = cf["nocs"].shape[-1] if "nocs" in cf else 0
    block = cf_block(cf)
    if block is not None:
        q = take(block)  # the block itself (updated in place) when every row is deformed
        pts = q[..., :n_pts]
        pts.copy_(torch.bmm(to_object, pts - t.unsqueeze(-1)))
    else:
        parts = []
        if "points" in cf:
            x = cf["points"] - t.unsqueeze(-1) if idx is None else take(cf["points"]).sub_(t.unsqueeze(-1))
            parts.append(torch.bmm(to_object, x))
        if "nocs" in cf:
            parts.append(take(cf["nocs"]))
        parts.append(take(cf["model_points"]))
        q = torch.cat(parts, -1)  # (n, 3, N + N + M), a fresh array
    deform_(q, size / d)
    labels = q[..., n_pts:]  # NOCS and model points
    model = labels[..., n_nocs:]
    lo, hi = model.amin(-1), model.amax(-1)
    centre, extent = (lo + hi) / 2.0, hi - lo
    labels.sub_(centre.unsqueeze(-1)).div_(torch.linalg.vector_norm(extent, dim=-1, keepdim=True).unsqueeze(-1))
    new = {"size": extent * d,
           # Re-centre the box: the object origin moves to the new box centre, x = R p + t holds.
           "t": torch.baddbmm(t.unsqueeze(-1), R, (centre * d).unsqueeze(-1)).squeeze(-1)}
    out = dict(cf)
    if block is not None:
        q[..., :n_pts].copy_(torch.baddbmm(t.unsqueeze(-1), R * d.unsqueeze(-1), q[..., :n_pts]))
        if idx is not None:
            block.index_copy_(0, idx, q)
    else:
        new["model_points"] = model
        if "nocs" in cf:
            new["nocs"] = labels[..., :n_nocs]
        if "points" in cf:
            new["points"] = torch.baddbmm(t.unsqueeze(-1), R * d.unsqueeze(-1), q[..., :n_pts])
    for k, v in new.items():
        v = v if v.dtype == cf[k].dtype else v.to(cf[k].dtype)
        if idx is None:
            out[k] = v
        else:
            out[k] = cf[k].index_copy_(0, idx, v) if k in CF_KEYS else cf[k].index_copy(0, idx, v)
    return out


def _check_range(name: str, r: tuple[float, float], lo_bound: float | None = None) -> None:
    if r[0] > r[1]:
        raise ValueError(f"{name}: range must be [low, high] with low <= high, got {list(r)}")
    if lo_bound is not None and r[0] <= lo_bound:
        raise ValueError(f"{name}: values must be > {lo_bound}, got {list(r)}")


class BoxScale(_ShapeStep):
    """Linear box scaling ``p <- p * e`` (FS-Net), one factor for x and z of y-symmetric
    instances (``couple_symmetric``), optional FS-Net flare for ``flare_classes``."""

    name: Literal["box_scale"] = "box_scale"
    p: float = Field(0.3, ge=0.0, le=1.0)
    range: tuple[float, float] = (0.8, 1.2)
    couple_symmetric: bool = True
    flare: bool = False
    flare_range: tuple[float, float] = (-0.2, 0.2)
    flare_classes: tuple[str, ...] = ("bowl", "mug")
    classes: tuple[str, ...] = CATEGORY_NAMES
    _flare_table: np.ndarray = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _ranges(self):
        _check_range("box_scale.range", self.range, 0.0)
        _check_range("box_scale.flare_range", self.flare_range, -1.0)
        return self

    def model_post_init(self, __context) -> None:
        super().model_post_init(__context)
        self._flare_table = class_table(class_names_to_ids(self.flare_classes, "box_scale.flare_classes") if self.flare else ())

    def _draw_numpy(self, rng, sample):
        e = uniform_numpy(rng, *self.range, 3)
        if self.couple_symmetric and symmetric_mask_numpy(sample):
            e[0] = e[2] = (e[0] + e[2]) / 2.0
        sigma = uniform_numpy(rng, *self.flare_range)
        if not self._flare_table[int(sample["cls_id"])]:
            sigma = 0.0
        return {"e": e, "flare": np.float64(sigma)}

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        lo, hi = self.range
        e = lo + (hi - lo) * rand(generator, (B, 3), device, dtype)
        if self.couple_symmetric:
            sym = symmetric_mask_torch(batch)
            exz = (e[:, 0] + e[:, 2]) / 2.0
            e = torch.where(sym[:, None], torch.stack([exz, e[:, 1], exz], 1), e)
        if not self.flare:  # (the numpy path draws it anyway, so its stream stays as it was)
            return {"e": e, "flare": torch.zeros((B,), device=device, dtype=dtype)}
        flo, fhi = self.flare_range
        sigma = flo + (fhi - flo) * rand(generator, (B,), device, dtype)
        sigma = torch.where(lookup_torch(self._flare_table, batch["cls_id"]), sigma, torch.zeros_like(sigma))
        return {"e": e, "flare": sigma}

    def deform(self, q, size, params):
        e, sigma = params["e"], params["flare"]
        q = scale_deform(q, size, e)
        if not self.flare:
            return q
        one = sigma * 0.0 + 1.0
        return taper_deform(q, size * e, one + sigma, one)

    def deform_(self, q, size, params):
        e, sigma = params["e"], params["flare"]
        q.mul_(e[..., :, None])
        if not self.flare:
            return q
        one = sigma * 0.0 + 1.0
        return taper_deform_(q, size * e, one + sigma, one)


class BoxCage(_ShapeStep):
    """GPV-Pose's box-cage taper of x and z along y (bowl, mug), with consistent units."""

    name: Literal["box_cage"] = "box_cage"
    p: float = Field(0.3, ge=0.0, le=1.0)
    range: tuple[float, float] = (0.8, 1.2)
    classes: tuple[str, ...] = ("bowl", "mug")

    @model_validator(mode="after")
    def _ranges(self):
        _check_range("box_cage.range", self.range, 0.0)
        return self

    def _draw_numpy(self, rng, sample):
        up, down = uniform_numpy(rng, *self.range, 2)
        return {"e_up": np.float64(up), "e_down": np.float64(down)}

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        lo, hi = self.range
        e = lo + (hi - lo) * rand(generator, (B, 2), device, dtype)
        return {"e_up": e[:, 0], "e_down": e[:, 1]}

    def deform(self, q, size, params):
        return taper_deform(q, size, params["e_up"], params["e_down"])

    def deform_(self, q, size, params):
        return taper_deform_(q, size, params["e_up"], params["e_down"])


class NonLinear(_ShapeStep):
    """RBP-Pose's cubic warp along a per-category axis (``axes``; classes without one are left
    alone — laptops by default, their hinge geometry is rigid)."""

    name: Literal["nonlinear"] = "nonlinear"
    p: float = Field(0.3, ge=0.0, le=1.0)
    r_max_range: tuple[float, float] = (1.1, 1.3)
    r_min_range: tuple[float, float] = (0.7, 0.9)
    axes: dict[str, Literal["x", "y", "z"]] = Field(
        default_factory=lambda: {"bottle": "y", "bowl": "y", "can": "y", "mug": "y", "camera": "x"}
    )
    _axis_table: np.ndarray = PrivateAttr(default=None)
    _channels: slice = PrivateAttr(default=slice(0, 3))

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.axes)

    @model_validator(mode="after")
    def _ranges(self):
        _check_range("nonlinear.r_max_range", self.r_max_range, 0.0)
        _check_range("nonlinear.r_min_range", self.r_min_range, 0.0)
        # g'(q) = r_min + 12 (r_max - r_min) q^2 / s^2 must stay > 0 on |q| <= s/2 (no folding).
        if 3.0 * self.r_max_range[0] <= 2.0 * self.r_min_range[1]:
            raise ValueError(
                f"nonlinear: r_max_range {list(self.r_max_range)} and r_min_range {list(self.r_min_range)} "
                "allow a non-monotone warp (needs 3 r_max > 2 r_min)"
            )
        return self

    def model_post_init(self, __context) -> None:
        super().model_post_init(__context)
        table = np.zeros((256, 3))
        for n, cid in zip(self.axes, class_names_to_ids(self.axes, "nonlinear.axes")):
            table[cid, AXIS_INDEX[self.axes[n]]] = 1.0
        self._axis_table = table
        used = sorted(AXIS_INDEX[a] for a in self.axes.values()) or [0]
        self._channels = slice(used[0], used[-1] + 1)  # the rows the warp can change

    def _draw_numpy(self, rng, sample):
        r_max = uniform_numpy(rng, *self.r_max_range)
        r_min = uniform_numpy(rng, *self.r_min_range)
        return {"r_max": np.float64(r_max), "r_min": np.float64(r_min), "axis": self._axis_table[int(sample["cls_id"])].copy()}

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        u = rand(generator, (B, 2), device, dtype)
        r_max = self.r_max_range[0] + (self.r_max_range[1] - self.r_max_range[0]) * u[:, 0]
        r_min = self.r_min_range[0] + (self.r_min_range[1] - self.r_min_range[0]) * u[:, 1]
        axis = lookup_torch(self._axis_table, batch["cls_id"]).to(dtype)
        return {"r_max": r_max, "r_min": r_min, "axis": axis}

    def deform(self, q, size, params):
        return cubic_deform(q, size, params["r_max"], params["r_min"], params["axis"])

    def deform_(self, q, size, params):
        return cubic_deform_(q, size, params["r_max"], params["r_min"], params["axis"], self._channels)
