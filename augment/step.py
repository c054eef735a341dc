"""The sample / batch contract of :mod:`augment` and the bridge between its numpy and torch paths:
the contract, its checks, the numpy <-> torch helpers and the :class:`Step` base that uses them.
A batched run's layout and threads are in :mod:`augment.layout`, the torch draws in
:mod:`augment.draws`.

Every augmentation has two paths that share one parameter format: a numpy path for one sample
(data loaders, datagen) and a torch path for a batch on CPU or CUDA (training). Both are written
as ``draw(rng | generator, ...) -> params`` + ``apply(sample | batch, params)``, so a test can
draw with numpy, stack the parameters with :func:`stack_params` and check that the torch path
gives the same numbers.

A **sample** (numpy) is a plain dict:

- ``points`` (N, 3): observed points, OpenCV camera frame (x right, y down, z forward), metres.
- ``nocs`` (N, 3): their NOCS coordinates (+y up, front -z, unit-diagonal box centred at 0).
- ``model_points`` (M, 3): points of the model surface in the same NOCS frame (tight box centred at
  the origin, space diagonal 1).
- ``R`` (3, 3), ``t`` (3,): object-to-camera pose, so ``points = ||size|| R nocs + t``.
- ``size`` (3,): metric box extents, metres (= NOCS scale ``s`` times NOCS extents; ``||size||``
  is the NOCS scale ``s`` of the ground-truth files).
- ``cls_id``: 1-based class id (:mod:`nocsforge_core.categories`), 0 for distractors.
- ``handle_visible`` (optional, default True): for mugs, whether the handle is seen (a mug is
  y-symmetric only when it is not).
- ``choose`` (optional, (N,) int): per-point pixel indices (training's RGB crops); steps that
  reorder points (dropout, resampling) reorder it with them.

This is training's instance contract (``nocsforge_readers/instances.py``).

A **batch** (torch) holds the same keys with a leading batch dimension: ``points (B, N, 3)``,
``cls_id (B,)`` int64, ``handle_visible (B,)`` bool, and so on. Keys an augmentation does not
need may be absent; other keys pass through untouched.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from pydantic import ConfigDict, Field, field_validator

from nocsforge_core.categories import BY_NAME, CATEGORY_NAMES, SYMMETRY_TABLE, is_symmetric
from nocsforge_core.config import StrictModel
from augment.checks import check_rng
from augment.draws import rand
from augment.layout import from_cf, to_cf

ArrayLike = np.ndarray | torch.Tensor

# Expected trailing shapes of the per-sample arrays; None = any length.
SAMPLE_SHAPES: dict[str, tuple[int | None, ...]] = {
    "points": (None, 3),
    "nocs": (None, 3),
    "model_points": (None, 3),
    "R": (3, 3),
    "t": (3,),
    "size": (3,),
}
# Per-point arrays: whatever reorders points reorders these rows too.
PER_POINT_KEYS = ("points", "nocs", "choose")
_MEANING = {
    "points": "observed points, camera frame, metres",
    "nocs": "NOCS coordinates of the points",
    "model_points": "model surface points, unit-diagonal NOCS units",
    "R": "object-to-camera rotation",
    "t": "object-to-camera translation, metres",
    "size": "metric box extents, metres",
    "cls_id": "1-based class id",
    "rgb": "the RGB crop, float in [0, 1]: training data with data.with_rgb: true",
}


def xp_of(a: ArrayLike):
    """The array namespace (``numpy`` or ``torch``) of ``a``, so a formula can serve both paths."""
    return torch if isinstance(a, torch.Tensor) else np


def amin(a: ArrayLike, axis: int) -> ArrayLike:
    return a.amin(axis) if isinstance(a, torch.Tensor) else a.min(axis)


def amax(a: ArrayLike, axis: int) -> ArrayLike:
    return a.amax(axis) if isinstance(a, torch.Tensor) else a.max(axis)


def norm_last(a: ArrayLike) -> ArrayLike:
    """Euclidean norm over the last axis, keeping it: (..., 3) -> (..., 1)."""
    return ((a * a).sum(-1) ** 0.5)[..., None]


def _shape_text(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("N" if d is None else str(d) for d in shape) + ")"


def check_sample(sample: Mapping[str, Any], required: Iterable[str], op: str) -> None:
    """Raise a clear error when ``sample`` lacks a key ``op`` needs or holds a wrong shape."""
    if not isinstance(sample, Mapping):
        raise TypeError(f"{op}: a sample must be a dict of numpy arrays, got {type(sample).__name__}")
    for key in required:
        if key not in sample:
            raise KeyError(
                f"{op} needs sample[{key!r}] ({_MEANING.get(key, key)}); the sample has keys {sorted(sample)}"
            )
    for key, shape in SAMPLE_SHAPES.items():
        if key in sample:
            a = sample[key]
            if isinstance(a, torch.Tensor) or not hasattr(a, "shape") or a.ndim != len(shape) or any(
                d is not None and d != s for d, s in zip(shape, a.shape)
            ):
                got = getattr(a, "shape", type(a).__name__)
                raise ValueError(f"{op}: sample[{key!r}] must be a numpy array of shape {_shape_text(shape)}, got {got}")
    if "points" in sample and "nocs" in sample and len(sample["points"]) != len(sample["nocs"]):
        raise ValueError(
            f"{op}: sample['points'] and sample['nocs'] must have one row per point, "
            f"got {len(sample['points'])} and {len(sample['nocs'])}"
        )


def check_batch_keys(batch: Mapping[str, Any], required: Iterable[str], op: str) -> None:
    """The key part of :func:`check_batch` (a pipeline checks each step's keys and the shapes once)."""
    if not isinstance(batch, Mapping):
        raise TypeError(f"{op}: a batch must be a dict of torch tensors, got {type(batch).__name__}")
    for key in required:
        if key not in batch:
            raise KeyError(f"{op} needs batch[{key!r}] ({_MEANING.get(key, key)}); the batch has keys {sorted(batch)}")


def check_batch(batch: Mapping[str, Any], required: Iterable[str], op: str) -> int:
    """Like :func:`check_sample` for a torch batch; returns the batch size B."""
    check_batch_keys(batch, required, op)
    B = None
    for key, shape in {**SAMPLE_SHAPES, "cls_id": ()}.items():
        if key not in batch:
            continue
        a = batch[key]
        if not isinstance(a, torch.Tensor) or a.ndim != len(shape) + 1 or any(
            d is not None and d != s for d, s in zip(shape, a.shape[1:])
        ):
            got = tuple(a.shape) if isinstance(a, torch.Tensor) else type(a).__name__
            raise ValueError(f"{op}: batch[{key!r}] must be a torch tensor of shape (B, {_shape_text(shape)[1:]}, got {got}")
        if B is None:
            B = a.shape[0]
        elif a.shape[0] != B:
            raise ValueError(f"{op}: batch[{key!r}] has batch size {a.shape[0]}, other keys have {B}")
    if B is None:
        raise KeyError(f"{op}: the batch holds none of {sorted(SAMPLE_SHAPES)}")
    return B


def batch_device_dtype(batch: Mapping[str, Any]) -> tuple[torch.device, torch.dtype]:
    """Device and float dtype of a batch (taken from its first float array)."""
    for key in ("points", "model_points", "R", "size"):
        if key in batch:
            return batch[key].device, batch[key].dtype
    raise KeyError(f"the batch holds none of points, model_points, R, size; keys {sorted(batch)}")


def symmetric_mask_numpy(sample: Mapping[str, Any]) -> bool:
    """Whether the instance is rotationally symmetric about NOCS +y
    (:func:`nocsforge_core.categories.is_symmetric`; mug: handle hidden); a ``symmetric`` key
    (set by training from the model's own symmetric set) overrides the rule."""
    if "symmetric" in sample:
        return bool(sample["symmetric"])
    return is_symmetric(int(sample["cls_id"]), sample.get("handle_visible", True))


def symmetric_mask_torch(batch: Mapping[str, Any]) -> torch.Tensor:
    """(B,) bool: :func:`symmetric_mask_numpy` for each sample of a batch."""
    if "symmetric" in batch:
        s = batch["symmetric"]
        return s if s.dtype == torch.bool else s.to(dtype=torch.bool)
    return symmetric_tensor(batch["cls_id"], batch.get("handle_visible"))


def symmetric_tensor(cls_id: torch.Tensor, handle_visible: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`nocsforge_core.categories.is_symmetric` per instance, on ``cls_id``'s device:
    ``cls_id`` int ids, ``handle_visible`` bools of the same shape (None: all visible) -> bool
    of that shape (a lookup in :data:`nocsforge_core.categories.SYMMETRY_TABLE`)."""
    ids = cls_id.reshape(-1)
    if_visible = lookup_torch(_SYMMETRIC_IF_VISIBLE, ids).reshape(cls_id.shape)
    if handle_visible is None:
        return if_visible
    visible = handle_visible.to(device=cls_id.device, dtype=torch.bool)
    return torch.where(visible, if_visible, lookup_torch(_SYMMETRIC_IF_HIDDEN, ids).reshape(cls_id.shape))


def class_table(class_ids: Iterable[int]) -> np.ndarray:
    """Lookup table (256,) bool, True at the given class ids (index with ``cls_id``)."""
    table = np.zeros(256, dtype=bool)
    table[list(class_ids)] = True
    return table


_SYMMETRIC_IF_HIDDEN = np.ascontiguousarray(SYMMETRY_TABLE[0])
_SYMMETRIC_IF_VISIBLE = np.ascontiguousarray(SYMMETRY_TABLE[1])


_TABLES_ON: dict[tuple[int, str], tuple[np.ndarray, torch.Tensor]] = {}


def lookup_torch(table: np.ndarray, cls_id: torch.Tensor) -> torch.Tensor:
    """``table[cls_id]`` on ``cls_id``'s device. The device copy of a table is cached per table
    object (kept alive with it, so its id stays its own) and device; tables are not modified
    after they are made."""
    key = (id(table), str(cls_id.device))
    hit = _TABLES_ON.get(key)
    if hit is None or hit[0] is not table:
        if len(_TABLES_ON) > 256:
            _TABLES_ON.clear()
        hit = _TABLES_ON[key] = (table, torch.as_tensor(np.array(table), device=cls_id.device))
    idx = cls_id if cls_id.dtype == torch.int64 else cls_id.long()
    return hit[1].index_select(0, idx)


def check_generator(generator: Any, op: str) -> None:
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"{op}: generator must be a torch.Generator (torch.Generator().manual_seed(seed)), got {type(generator).__name__}")


def stack_params(params: Sequence[Mapping[str, Any]], device: torch.device | str = "cpu", dtype: torch.dtype = torch.float64) -> dict[str, torch.Tensor]:
    """Stack per-sample numpy parameters (from ``draw_numpy``) into the batched form ``apply_torch``
    takes: floats become ``dtype``, bools stay bool, integers become int64."""
    out: dict[str, torch.Tensor] = {}
    for key in params[0]:
        a = np.stack([np.asarray(p[key]) for p in params])
        if a.dtype == bool:
            out[key] = torch.as_tensor(a, device=device)
        elif np.issubdtype(a.dtype, np.integer):
            out[key] = torch.as_tensor(a, dtype=torch.int64, device=device)
        else:
            out[key] = torch.as_tensor(a, dtype=dtype, device=device)
    return out


def to_batch(samples: Sequence[Mapping[str, Any]], device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
    """Collate numpy samples (same N and M) into a torch batch on ``device``."""
    if not samples:
        raise ValueError("to_batch needs at least one sample")
    out: dict[str, torch.Tensor] = {}
    for key in samples[0]:
        if key in SAMPLE_SHAPES:
            shapes = {np.shape(s[key]) for s in samples}
            if len(shapes) != 1:
                raise ValueError(f"to_batch: samples disagree on the shape of {key!r}: {sorted(shapes)}; resample to a common N first")
            out[key] = torch.as_tensor(np.stack([s[key] for s in samples]), dtype=dtype, device=device)
        elif key == "cls_id":
            out[key] = torch.as_tensor([int(s[key]) for s in samples], dtype=torch.int64, device=device)
        elif key == "handle_visible":
            out[key] = torch.as_tensor([bool(s.get(key, True)) for s in samples], dtype=torch.bool, device=device)
    return out


def from_batch(batch: Mapping[str, torch.Tensor]) -> list[dict[str, Any]]:
    """Split a torch batch back into numpy samples (float64 arrays)."""
    B = check_batch(batch, (), "from_batch")
    samples: list[dict[str, Any]] = [{} for _ in range(B)]
    for key, value in batch.items():
        if not isinstance(value, torch.Tensor):
            continue
        a = value.detach().cpu().numpy()
        for i in range(B):
            if key == "cls_id":
                samples[i][key] = int(a[i])
            elif key == "handle_visible":
                samples[i][key] = bool(a[i])
            else:
                samples[i][key] = a[i].astype(np.float64) if a.dtype.kind == "f" else a[i]
    return samples


class Step(StrictModel):
    """One augmentation, validated from its YAML entry and carrying its numpy and torch paths.

    ``p`` is the per-sample probability; ``skip_if`` names earlier steps whose firing on a sample
    skips this one (Query6DoF skips the non-linear warp where the box cage fired). Subclasses set
    ``name`` (the YAML tag), ``kind`` and ``needs`` (the sample keys they read) and implement
    ``_draw_numpy`` / ``_apply_numpy`` / ``_draw_torch`` / ``_apply_torch``. Parameters are
    always drawn, fired or not, so every sample consumes the same randomness and a seed replays.
    """

    model_config = ConfigDict(frozen=True)  # StrictModel: extra="forbid"

    p: float = Field(1.0, ge=0.0, le=1.0, description="probability per sample")
    skip_if: tuple[str, ...] = Field((), description="names of earlier steps that, if fired, skip this one")

    kind: ClassVar[str] = "points"  # shape | pose | points | image | depth | mask | box
    needs: ClassVar[tuple[str, ...]] = ()

    @field_validator("skip_if", mode="before")
    @classmethod
    def _one_name_or_many(cls, v):
        return (v,) if isinstance(v, str) else v

    # --- which samples a step may touch (class filters); overridden by per-class steps
    def applies_numpy(self, sample: Mapping[str, Any]) -> bool:
        return True

    def applies_torch(self, batch: Mapping[str, Any]) -> torch.Tensor:
        return torch.ones(batch_size(batch), dtype=torch.bool, device=batch_device_dtype(batch)[0])

    # --- numpy, one sample
    def draw_numpy(self, rng: np.random.Generator, sample: Mapping[str, Any]) -> dict[str, Any]:
        check_rng(rng, self.name)
        check_sample(sample, self.needs, self.name)
        fire = bool(rng.random() < self.p)
        params = self._draw_numpy(rng, sample)
        params["active"] = fire and self.applies_numpy(sample)
        return params

    def apply_numpy(self, sample: Mapping[str, Any], params: Mapping[str, Any]) -> dict[str, Any]:
        if not params["active"]:
            return dict(sample)
        check_sample(sample, self.needs, self.name)
        out = self._apply_numpy(sample, params)
        # Keep each array's dtype (float32 from a loader stays float32, so batches still collate).
        for k, v in out.items():
            old = sample.get(k)
            if isinstance(old, np.ndarray) and isinstance(v, np.ndarray) and v.dtype != old.dtype:
                out[k] = v.astype(old.dtype)
        return out

    def __call__(self, sample: Mapping[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        return self.apply_numpy(sample, self.draw_numpy(rng, sample))

    # --- torch, one batch (public methods take the (B, N, 3) layout; the private ones work on
    # the channel-first layout of :func:`augment.layout.to_cf`, see there)
    def draw_torch(self, generator: torch.Generator, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        check_generator(generator, self.name)
        B = check_batch(batch, self.needs, self.name)
        N = int(batch["points"].shape[1]) if "points" in batch else 0
        device, dtype = batch_device_dtype(batch)
        return self.draw_torch_sized(generator, batch, B, N, device, dtype)

    def draw_torch_sized(self, generator, batch, B: int, N: int, device, dtype) -> dict[str, torch.Tensor]:
        """:meth:`draw_torch` for either layout, with the batch size and point count given."""
        # (U(0, 1) < 1 always holds: a step with p = 1 draws no coin; the numpy path still does)
        fire = rand(generator, (B,), device, dtype) < self.p if self.p < 1.0 else torch.ones((B,), dtype=torch.bool, device=device)
        params = self._draw_torch(generator, batch, B, N, device, dtype)
        # (a step without a class filter fires wherever its coin says; no all-True mask to AND)
        params["active"] = fire if type(self).applies_torch is Step.applies_torch else fire & self.applies_torch(batch)
        return params

    def apply_torch(self, batch: Mapping[str, Any], params: Mapping[str, torch.Tensor]) -> dict[str, Any]:
        check_batch(batch, self.needs, self.name)
        with torch.no_grad():
            return from_cf(self._apply_torch(to_cf(batch), params))

    def _draw_numpy(self, rng, sample) -> dict[str, Any]:
        return {}

    def _draw_torch(self, generator, batch, B, N, device, dtype) -> dict[str, torch.Tensor]:
        return {}

    def _apply_numpy(self, sample, params) -> dict[str, Any]:
        raise NotImplementedError(f"{type(self).__name__} has no numpy sample path (kind {self.kind!r})")

    def _apply_torch(self, batch, params) -> dict[str, Any]:
        raise NotImplementedError(f"{type(self).__name__} has no torch batch path (kind {self.kind!r})")


def batch_size(batch: Mapping[str, Any]) -> int:
    for key in ("points", "model_points", "R", "cls_id", "size", "t"):
        if key in batch:
            return int(batch[key].shape[0])
    raise KeyError(f"cannot tell the batch size: no points, model_points, R, cls_id, size or t in {sorted(batch)}")


def class_names_to_ids(names: Iterable[str], field: str) -> tuple[int, ...]:
    """Validate category names of a config field; a clear error lists the allowed names."""
    ids = []
    for n in names:
        if n not in BY_NAME:
            raise ValueError(f"{field}: unknown category {n!r}; allowed: {list(CATEGORY_NAMES)}")
        ids.append(BY_NAME[n].cls_id)
    return tuple(ids)
