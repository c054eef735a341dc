"""Augmentation pipelines from a validated YAML block — the same block in a scene file and in a
training config.

```yaml
augment:
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: box_cage, p: 0.3}
  - {name: nonlinear, p: 0.3, skip_if: box_cage}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
  - {name: outliers, p: 0.1}
  - {name: canonicalize_symmetric}
  - {name: color_jitter, brightness: 0.2, contrast: 0.2, saturation: 0.2, hue: 0.05}
  - {name: depth, model: structured_light, p: 0.5, params: {}}
  - {name: mask_noise, p: 0.5}
  - {name: box_jitter}
```

Each entry is one step, run in the listed order where it applies: shape / pose / point steps on
samples (:meth:`Pipeline.apply_numpy`, one sample) and batches (:meth:`Pipeline.apply_torch`,
``(B, N, 3)`` on CPU or CUDA with per-sample flags), shape steps also on meshes before rendering
(:meth:`Pipeline.deform_mesh`), ``color_jitter`` on a sample's or batch's RGB crop (``rgb``, with
the sample steps), ``depth`` steps on depth images (:meth:`Pipeline.apply_depth`, before
back-projection), ``mask_noise`` / ``box_jitter`` on instance masks and 2D boxes
(:meth:`Pipeline.apply_mask` / :meth:`Pipeline.apply_box`, for a loader that crops itself;
training's ``augment`` block refuses them, as it reads its crops from the instance cache). An
unknown name or parameter fails at load time with the entry, the key and the allowed values.

In a config model the block is an :class:`AugmentBlock` field: validated and built into its
:class:`Pipeline` once, when the config loads, and written back as the entries it was given.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal, Union

import numpy as np
import torch
from pydantic import Field, GetCoreSchemaHandler, TypeAdapter, ValidationError
from pydantic_core import core_schema

from nocsforge_core.errors import ConfigError, format_validation_error
from nocsforge_core.files import to_jsonable
from augment.depth import DEPTH_MODELS, apply_depth_model, model_params
from augment.image import ColorJitter
from augment.masks import BoxJitter, MaskNoise
from augment.points import Dropout, Jitter, Outliers
from augment.pose import CanonicalizeSymmetric, Pose
from augment.shape import BoxCage, BoxScale, NonLinear
from augment.layout import from_cf, release_cf, to_cf, torch_threads
from augment.step import batch_device_dtype, check_batch, check_batch_keys, check_generator, check_rng, Step, symmetric_mask_torch


class DepthNoise(Step):
    """A depth-sensor model of :mod:`augment.depth` by name, with its keyword parameters."""

    name: Literal["depth"] = "depth"
    p: float = Field(0.5, ge=0.0, le=1.0)
    model: str
    params: dict[str, Any] = Field(default_factory=dict)
    kind: ClassVar[str] = "depth"

    def apply_depth(self, depth: np.ndarray, K: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        check_rng(rng, self.name)
        if rng.random() >= self.p:
            return depth
        return apply_depth_model(self.model, depth, K, rng, **self.params)


STEP_TYPES: tuple[type[Step], ...] = (BoxScale, BoxCage, NonLinear, Pose, Jitter, Outliers, Dropout, CanonicalizeSymmetric, ColorJitter,
                                      DepthNoise, MaskNoise, BoxJitter)
STEP_NAMES: tuple[str, ...] = tuple(t.model_fields["name"].default for t in STEP_TYPES)
AnyStep = Annotated[Union[tuple(STEP_TYPES)], Field(discriminator="name")]
_BLOCK = TypeAdapter(list[AnyStep])

# The kinds that run on samples and batches (apply_numpy / apply_torch), i.e. in training.
SAMPLE_KINDS = ("shape", "pose", "points", "image")

# The published default mix (GPV-Pose / HS-Pose / Query6DoF with RBP-Pose's warp, SPD's jitter and
# canonicalisation). Depth, mask and box steps are opt-in.
DEFAULT_PIPELINE: tuple[dict[str, Any], ...] = (
    {"name": "box_scale", "p": 0.3, "range": [0.8, 1.2]},
    {"name": "box_cage", "p": 0.3},
    {"name": "nonlinear", "p": 0.3, "skip_if": "box_cage"},
    {"name": "pose", "p": 0.3, "max_angle_deg": 15, "max_shift_m": 0.05},
    {"name": "jitter", "p": 1.0, "sigma_m": 0.001, "clip_m": 0.005},
    {"name": "outliers", "p": 0.1},
    {"name": "canonicalize_symmetric"},
)


class AugmentConfigError(ConfigError):
    """An augment block that does not validate; the message names the entry and the key."""


def _check_depth_models(steps: Sequence[Step], where: str) -> None:
    for i, s in enumerate(steps):
        if not isinstance(s, DepthNoise):
            continue
        if s.model not in DEPTH_MODELS:
            raise AugmentConfigError(f"{where}[{i}] (depth): unknown model {s.model!r}; allowed: {', '.join(sorted(DEPTH_MODELS))}")
        allowed = list(model_params(s.model))
        unknown = sorted(set(s.params) - set(allowed))
        if unknown:
            raise AugmentConfigError(f"{where}[{i}] (depth {s.model}): unknown params {unknown}; allowed: {', '.join(allowed)}")
        _dry_run_depth_model(s, f"{where}[{i}] (depth {s.model})")


def _dry_run_depth_model(step: DepthNoise, where: str) -> None:
    """Run the model once on a small probe depth map, so a value it would reject (a negative
    noise, an even window) is a config error at load time, not a skip of every frame; the
    models' own argument checks are the one definition of what is valid."""
    h, w = 24, 32
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (0.6 + 0.02 * xx + 0.01 * yy).astype(np.float32)
    depth[8:16, 10:20] -= 0.2  # an object in front: edges, shadows and flying pixels are exercised
    K = np.array([[30.0, 0.0, w / 2], [0.0, 30.0, h / 2], [0.0, 0.0, 1.0]])
    try:
        apply_depth_model(step.model, depth, K, np.random.default_rng(0), **step.params)
    except (ValueError, TypeError) as err:
        raise AugmentConfigError(f"{where}: {err}") from None


def build_pipeline(block: Sequence[Any] | Mapping[str, Any] | None, where: str = "augment") -> "Pipeline":
    """Validate an augment block and build its :class:`Pipeline`.

    block: a list of entries (dicts as loaded from YAML, or step objects), or a mapping holding
    it under ``augment``; None or [] gives the identity pipeline.
    """
    if block is None:
        block = []
    if isinstance(block, Mapping):
        if set(block) != {"augment"}:
            raise AugmentConfigError(f"{where}: expected a list of steps or {{augment: [...]}}, got a mapping with keys {sorted(block)}")
        block = block["augment"] or []
    if isinstance(block, (str, bytes)) or not isinstance(block, Sequence):
        raise AugmentConfigError(f"{where}: expected a list of steps, got {type(block).__name__}")
    entries = [e.model_dump() if isinstance(e, Step) else e for e in block]
    try:
        steps = _BLOCK.validate_python(entries)
    except ValidationError as err:
        raise AugmentConfigError(format_validation_error(err, list[AnyStep], where, "augment block", style="steps",
                                                         entries=entries)) from None
    seen: list[str] = []
    for i, s in enumerate(steps):
        for name in s.skip_if:
            if name not in seen:
                raise AugmentConfigError(
                    f"{where}[{i}] ({s.name}): skip_if {name!r} must name an earlier step; earlier steps: {seen or 'none'}"
                )
        seen.append(s.name)
    _check_depth_models(steps, where)
    return Pipeline(tuple(steps))


class Pipeline:
    """An ordered tuple of validated steps; see the module docstring for where each kind runs."""

    def __init__(self, steps: Sequence[Step]):
        self.steps: tuple[Step, ...] = tuple(steps)

    def __repr__(self) -> str:
        return f"Pipeline({[s.name for s in self.steps]})"

    def to_block(self) -> list[dict[str, Any]]:
        """The block back as plain dicts (every parameter spelled out), for logs and configs."""
        return [s.model_dump(mode="json") for s in self.steps]

    def of_kind(self, *kinds: str) -> tuple[Step, ...]:
        return tuple(s for s in self.steps if s.kind in kinds)

    # --- samples
    def trace_numpy(self, sample: Mapping[str, Any], rng: np.random.Generator) -> list[tuple[str, bool, dict[str, Any]]]:
        """Run the sample steps on one numpy sample, returning ``(name, fired, sample_after)``
        per step (for audits)."""
        check_rng(rng, "Pipeline.apply_numpy")
        fired: dict[str, bool] = {}
        trace = []
        cur = dict(sample)
        for step in self.of_kind(*SAMPLE_KINDS):
            params = step.draw_numpy(rng, cur)
            if any(fired.get(n, False) for n in step.skip_if):
                params["active"] = False
            cur = step.apply_numpy(cur, params)
            fired[step.name] = fired.get(step.name, False) or bool(params["active"])
            trace.append((step.name, bool(params["active"]), cur))
        return trace

    def apply_numpy(self, sample: Mapping[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """One numpy sample (see :mod:`augment.step` for its keys) -> a new augmented sample."""
        trace = self.trace_numpy(sample, rng)
        return trace[-1][2] if trace else dict(sample)

    def apply_torch(self, batch: Mapping[str, Any], generator: torch.Generator,
                    threads: int | Literal["auto"] | None = "auto") -> dict[str, Any]:
        """A torch batch ``points (B, N, 3)`` etc. on any device -> a new augmented batch. Each
        step fires per sample with its probability; no Python loop over samples.

        threads: torch CPU threads for the call (:func:`augment.layout.torch_threads`: set for
        the call and restored after; process-wide, so other threads' torch calls meanwhile get it
        too); ``"auto"``: one for a CPU batch, torch's setting otherwise; None: torch's setting.
        The kernels here work on per-sample subsets of ~10^5 values, where OpenMP's fork / join
        costs more than a second core gives back (``benchmarks/augment_throughput.py
        --compare-hspose`` times both). The output does not depend on it."""
        check_generator(generator, "Pipeline.apply_torch")
        if threads not in ("auto", None) and (not isinstance(threads, int) or threads < 1):
            raise ValueError(f"Pipeline.apply_torch: threads must be >= 1, 'auto' or None, got {threads!r}")
        steps = self.of_kind(*SAMPLE_KINDS)
        if not steps:
            return dict(batch)
        for step in steps:  # each step names what it misses
            check_batch_keys(batch, step.needs, step.name)
        B = check_batch(batch, (), steps[0].name)  # the shapes, once
        N = int(batch["points"].shape[1]) if "points" in batch else 0
        device, dtype = batch_device_dtype(batch)
        if threads == "auto":
            threads = 1 if device.type == "cpu" else None
        fired: dict[str, torch.Tensor] = {}
        with torch.no_grad(), torch_threads(threads):
            first = cur = to_cf(batch, pooled=True)  # channel-first for the whole run (see augment.layout.to_cf)
            own_mask = "symmetric" not in cur and "cls_id" in cur
            if own_mask:  # the class rule once per batch (steps read it through the override key)
                cur["symmetric"] = symmetric_mask_torch(cur)
            for step in steps:
                params = step.draw_torch_sized(generator, cur, B, N, device, dtype)
                for n in step.skip_if:
                    if n in fired:
                        params["active"] = params["active"] & ~fired[n]
                cur = step._apply_torch(cur, params)
                fired[step.name] = fired[step.name] | params["active"] if step.name in fired else params["active"]
            if own_mask:
                cur.pop("symmetric", None)
            out = from_cf(cur)
            release_cf(first, out)
            return out

    # --- meshes before rendering
    def deform_mesh(
        self, vertices_nocs: np.ndarray, cls_id: int, rng: np.random.Generator, handle_visible: bool = True
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Shape steps on NOCS-normalised mesh vertices (V, 3); see :func:`deform_mesh_vertices`."""
        check_rng(rng, "deform_mesh")
        v = np.asarray(vertices_nocs, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 2 or not np.isfinite(v).all():
            raise ValueError(f"deform_mesh: vertices_nocs must be a finite (V>=2, 3) array, got shape {v.shape}")
        lo, hi = v.min(0), v.max(0)
        if np.abs((lo + hi) / 2).max() > 1e-4 or abs(np.linalg.norm(hi - lo) - 1.0) > 1e-4:
            raise ValueError(
                "deform_mesh: vertices_nocs must be NOCS-normalised (tight box centred at 0, unit diagonal); "
                f"got centre {((lo + hi) / 2).round(5).tolist()} and diagonal {np.linalg.norm(hi - lo):.5f}"
            )
        size0 = hi - lo
        cur = {"model_points": v, "size": size0, "R": np.eye(3), "t": np.zeros(3), "cls_id": int(cls_id), "handle_visible": bool(handle_visible)}
        fired: dict[str, bool] = {}
        record = []
        for step in self.of_kind("shape"):
            params = step.draw_numpy(rng, cur)
            if any(fired.get(n, False) for n in step.skip_if):
                params["active"] = False
            cur = step.apply_numpy(cur, params)
            fired[step.name] = fired.get(step.name, False) or bool(params["active"])
            record.append({"name": step.name, "fired": bool(params["active"]), "params": to_jsonable({k: x for k, x in params.items() if k != "active"})})
        info = {
            "steps": record,
            "scale_factor": float(np.linalg.norm(cur["size"]) / np.linalg.norm(size0)),
            "extents": (cur["size"] / np.linalg.norm(cur["size"])).tolist(),
            "centre_shift": np.asarray(cur["t"]).tolist(),
        }
        return cur["model_points"], info

    # --- images
    def apply_depth(self, depth: np.ndarray, K: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Depth steps, in order, on a (H, W) depth image in metres (0 = no measurement)."""
        check_rng(rng, "Pipeline.apply_depth")
        for step in self.of_kind("depth"):
            depth = step.apply_depth(depth, K, rng)
        return depth

    def apply_mask(self, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Mask steps, in order, on an (H, W) instance mask; returns bool."""
        check_rng(rng, "Pipeline.apply_mask")
        out = np.asarray(mask) != 0
        for step in self.of_kind("mask"):
            out = step.apply_mask(out, rng)
        return out

    def apply_box(self, bbox: np.ndarray, rng: np.random.Generator, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """Box steps on a ``y1 x1 y2 x2`` box; without one, the box itself as float."""
        check_rng(rng, "Pipeline.apply_box")
        out = np.asarray(bbox, dtype=np.float64)
        for step in self.of_kind("box"):
            out = step.apply_box(out, rng, image_size)
        return out


class AugmentBlock(Sequence):
    """A validated augment block: the entries as written and the :class:`Pipeline` built from
    them, once.

    As a sequence it is its entries (the dicts as loaded from YAML, read-only by convention:
    build a new block to change one), so reports and logs read ``block[i]["name"]``;
    ``block.pipeline`` is what applies them. As a pydantic field type
    (``augment: AugmentBlock = Field(default_factory=AugmentBlock)``) it validates a list of
    entries into a block (a block passes as it is, so a validated block handed to another
    config is not built again) and serialises back to the entries as given, not
    :meth:`Pipeline.to_block`'s spelled-out defaults: the configs, identities and cache keys
    written from it stay those of the block as written. Errors name ``where`` (``augment``;
    :class:`BlockKey` names another key).
    """

    __slots__ = ("entries", "pipeline")

    def __init__(self, entries: Sequence[Mapping[str, Any]] | Mapping[str, Any] | None = None, where: str = "augment"):
        self.pipeline: Pipeline = build_pipeline(entries, where=where)
        if isinstance(entries, Mapping):  # {augment: [...]}, which build_pipeline accepts too
            entries = entries["augment"]
        self.entries: list[dict[str, Any]] = [dict(e) for e in entries or []]

    def __getitem__(self, i):
        return self.entries[i]

    def __len__(self) -> int:
        return len(self.entries)

    def __eq__(self, other: object) -> bool:
        return self.entries == other.entries if isinstance(other, AugmentBlock) else NotImplemented

    __hash__ = None  # mutable entries, like the list it replaces

    def __repr__(self) -> str:
        return f"AugmentBlock({self.entries!r})"

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        return _block_schema("augment")


@dataclass(frozen=True)
class BlockKey:
    """Pydantic metadata naming the key an :class:`AugmentBlock` field's errors start with:
    ``depth_augment: Annotated[AugmentBlock, BlockKey("depth_augment")]``."""

    where: str

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        return _block_schema(self.where)


def _block_schema(where: str) -> core_schema.CoreSchema:
    # The entries validate as the list[dict[str, Any]] field did (same errors for a non-list);
    # then the block is built, its errors raised as ValueError for pydantic to place.
    entries = core_schema.list_schema(core_schema.dict_schema(core_schema.str_schema(), core_schema.any_schema()))

    def validate(value: Any, handler: core_schema.ValidatorFunctionWrapHandler) -> AugmentBlock:
        return value if isinstance(value, AugmentBlock) else AugmentBlock(handler(value), where)

    return core_schema.no_info_wrap_validator_function(
        validate, entries,
        serialization=core_schema.plain_serializer_function_ser_schema(lambda b: b.entries, return_schema=entries))


def default_pipeline() -> Pipeline:
    """:data:`DEFAULT_PIPELINE` built."""
    return build_pipeline(list(DEFAULT_PIPELINE))


def deform_mesh_vertices(
    vertices_nocs: np.ndarray,
    cls_id: int,
    rng: np.random.Generator,
    spec,
    handle_visible: bool = True,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Deform a NOCS-normalised mesh into a new instance (before rendering).

    vertices_nocs: (V, 3), tight box centred at the origin with unit diagonal (NOCS frame).
    spec: the shape steps to run — a shape step, an augment block (list of entries / dicts,
    the same YAML block as in training; non-shape entries are ignored here) or a Pipeline.
    handle_visible: for mugs; a mesh has its handle, so the default treats a mug as asymmetric.

    Returns ``(new_vertices (V, 3), info)``: the deformed vertices renormalised to a centred
    unit-diagonal box, and ``info`` with ``steps`` (name, fired, drawn parameters),
    ``scale_factor`` (new metric diagonal / old, for the same placement scale), ``extents``
    (unit-diagonal NOCS extents of the new mesh) and ``centre_shift`` (old NOCS units).
    """
    if isinstance(spec, Pipeline):
        pipeline = spec
    elif isinstance(spec, Step):
        pipeline = Pipeline((spec,))
    else:
        pipeline = build_pipeline(spec)
    return pipeline.deform_mesh(vertices_nocs, cls_id, rng, handle_visible=handle_visible)
