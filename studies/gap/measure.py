"""The measurements of one set: the datasets of the command line (``PATH[:LAYOUT[:SPLIT]]``),
the seeded choice of frames, and everything measured on them (:class:`SetMeasures`)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nocsforge_core.categories import NOCS, CategorySet
from nocsforge_core.seeds import stable_seed
from studies.gap.depth import measure_depth
from studies.gap.images import IMAGE_KEYS, image_statistics
from studies.gap.instances import INSTANCE_KEYS, box_visible_fraction, elevation_deg, inplane_deg
from nocsforge_readers.instances import extract_instances, make_sample
from nocsforge_readers import LAYOUTS, DatasetIndex, FrameRecord, detect_layout, open_dataset

# every layout the readers register (a new reader needs no change here, nor in gap or fit)
LAYOUT_NAMES = ("auto", *sorted(LAYOUTS))
SPEC_SYNTAX = f"PATH, PATH:LAYOUT or PATH:LAYOUT:SPLIT (LAYOUT one of {', '.join(LAYOUT_NAMES)})"


@dataclass
class GapConfig:
    """Measurement parameters (all recorded in ``gap.json``)."""

    max_frames: int = 200
    seed: int = 0
    window: int = 7  # px, plane-fit window side
    plane_min_valid: float = 1.0  # fraction of a window's pixels that must have depth
    distance_bins: tuple[float, float, float] = (0.3, 2.0, 0.1)  # metres: first edge, last edge, step
    min_windows_per_bin: int = 10  # fewer windows: the bin's median is not reported
    hole_window: int = 16  # px, windows of the hole-rate-vs-distance curve
    edge_band_px: int = 3
    depth_edge_rel: float = 0.03
    fd_max_dims: int = 32
    fd_eps: float = 1e-6
    fd_min_instances: int = 10  # per set, for a per-category Frechet distance
    n_points: int | None = None  # encoder input points; None = the checkpoint's training n_points

    def __post_init__(self):
        lo, hi, step = self.distance_bins
        if not (0 <= lo < hi and step > 0) or self.window < 3 or self.hole_window < 1 or self.max_frames < 1:
            raise ValueError(f"bad gap config: need 0 <= lo < hi, step > 0, window >= 3, hole_window >= 1, "
                             f"max_frames >= 1; got distance_bins {self.distance_bins}, window {self.window}, "
                             f"hole_window {self.hole_window}, max_frames {self.max_frames}")
        if not 0 < self.plane_min_valid <= 1:
            raise ValueError(f"plane_min_valid must be in (0, 1], got {self.plane_min_valid}")

    def bin_edges(self) -> np.ndarray:
        lo, hi, step = self.distance_bins
        n = max(int(round((hi - lo) / step)), 1)
        return np.round(lo + step * np.arange(n + 1), 9)  # rounded: 1.5 m is an edge, not 1.5000000000000002


@dataclass(frozen=True)
class DatasetSpec:
    """A dataset on the command line: path, layout (or auto), split (None = the default)."""

    path: Path
    layout: str = "auto"
    split: str | None = None
    text: str = ""


def parse_dataset_spec(text: str) -> DatasetSpec:
    """Parse ``PATH[:LAYOUT[:SPLIT]]``; an existing path containing ':' is taken whole."""
    if not text:
        raise ValueError(f"empty dataset; expected {SPEC_SYNTAX}")
    parts = text.split(":")
    if len(parts) == 1 or Path(text).exists():
        return DatasetSpec(Path(text), text=text)
    if len(parts) >= 3 and parts[-2] in LAYOUT_NAMES + ("",):
        return DatasetSpec(Path(":".join(parts[:-2])), parts[-2] or "auto", parts[-1] or None, text)
    if parts[-1] in LAYOUT_NAMES + ("",):
        return DatasetSpec(Path(":".join(parts[:-1])), parts[-1] or "auto", None, text)
    bad = parts[-2] if len(parts) >= 3 else parts[-1]
    raise ValueError(f"dataset {text!r}: {bad!r} is not a layout; expected {SPEC_SYNTAX}")


def dataset_names(paths) -> tuple[str, ...]:
    """Each dataset's own name for a report: its folder's name (``out/demo`` -> ``demo``);
    where two are the same, the folder with its parent (``a/demo``, ``b/demo``), and where
    those are too, numbered (``demo (1)``, ``demo (2)``)."""
    full = [Path(os.path.abspath(p)) for p in paths]  # "." named by its folder; a link by its own name
    names = [p.name or str(p) for p in full]
    if len(set(names)) < len(names):
        names = [f"{p.parent.name}/{p.name}" if p.parent.name else p.name or str(p) for p in full]
    if len(set(names)) < len(names):
        names = [f"{n} ({k + 1})" for k, n in enumerate(names)]
    return tuple(names)


def open_spec(spec: DatasetSpec, *, depth: str = "auto", cache_dir=None) -> DatasetIndex:
    """Open a dataset spec; default split ``val`` (``test`` for REAL275 and BOP)."""
    if not spec.path.is_dir():
        raise FileNotFoundError(f"{spec.path}: dataset folder does not exist (dataset {spec.text or spec.path!s}; "
                                f"expected {SPEC_SYNTAX})")
    layout, split = spec.layout, spec.split
    if split is None:
        if layout == "auto":
            try:
                layout = detect_layout(spec.path, "val")
            except ValueError as err_val:
                try:
                    layout = detect_layout(spec.path, "test")
                except ValueError:
                    raise err_val from None
        split = "test" if layout in ("real275", "bop") else "val"
    index = open_dataset(spec.path, layout, split, depth=depth, cache_dir=cache_dir)
    if len(index) == 0:
        raise ValueError(f"{spec.path}: split {split!r} ({index.layout} layout) has no complete frames "
                         f"({len(index.missing)} listed with files missing)")
    return index


def sample_frames(n: int, max_frames: int, rng: np.random.Generator) -> np.ndarray:
    """Sorted frame positions: all ``n`` when ``n <= max_frames``, else a draw without replacement."""
    if n <= max_frames:
        return np.arange(n)
    return np.sort(rng.choice(n, max_frames, replace=False))


def class_name(cls_id: int, *sets: "SetMeasures") -> str:
    """The name of a class id in the sets' category sets ("teapot"); two sets that call the id
    differently give both names ("bottle/teapot"), an unknown id "id 7"."""
    names = [m.categories.by_id[cls_id].name if cls_id in m.categories.by_id else f"id {cls_id}" for m in sets]
    return "/".join(dict.fromkeys(names))


@dataclass
class SetMeasures:
    """Everything measured on one set: per plane window, per hole window, per instance (with
    cls_id), per frame (image statistics), pixel counts, and encoder inputs when asked."""

    name: str
    spec: str
    layout: str
    split: str
    frames_listed: int
    frame_ids: list[str] = field(default_factory=list)
    plane: dict = field(default_factory=lambda: {"distance_m": [], "residual_m": []})
    holes: dict = field(default_factory=lambda: {"distance_m": [], "rate": [], "empty_windows": 0,
                                                  "pixels": 0, "holes": 0, "band_pixels": 0, "band_holes": 0})
    instances: dict = field(default_factory=lambda: {k: [] for k in ("cls_id", *INSTANCE_KEYS, "extents_m")})
    images: dict = field(default_factory=lambda: {k: [] for k in IMAGE_KEYS})
    samples: list = field(default_factory=list)  # encoder input dicts (nocsforge_readers.instances contract)
    features: np.ndarray | None = None  # (I, F)
    feature_cls: np.ndarray | None = None  # (I,)
    categories: CategorySet = NOCS  # what the set's class ids mean (its reader's)

    def finish(self) -> None:
        """Lists of per-frame arrays -> arrays."""
        for d in (self.plane, self.images):
            for k in d:
                d[k] = np.concatenate([np.atleast_1d(np.asarray(v, np.float64)) for v in d[k]]) if d[k] else np.zeros(0)
        for k in ("distance_m", "rate"):
            self.holes[k] = np.concatenate(self.holes[k]) if self.holes[k] else np.zeros(0)
        for k, v in self.instances.items():
            shape = (0, 3) if k == "extents_m" else (0,)
            self.instances[k] = np.array(v, np.int64 if k == "cls_id" else np.float64) if v else np.zeros(shape)


def measure_frame(frame: FrameRecord, cfg: GapConfig, out: SetMeasures) -> None:
    """Add one frame's depth and hole measurements (:func:`studies.gap.depth.measure_depth`, mask
    borders counting as edges), instance and image measurements to ``out``."""
    mask, K = frame.mask, frame.K
    dm = measure_depth(frame.depth_m, K, cfg, mask=mask)
    out.plane["distance_m"].append(dm.plane_distance_m)
    out.plane["residual_m"].append(dm.plane_residual_m)
    h = out.holes
    h["pixels"] += dm.pixels
    h["holes"] += dm.holes
    h["band_pixels"] += dm.band_pixels
    h["band_holes"] += dm.band_holes
    h["distance_m"].append(dm.hole_distance_m)
    h["rate"].append(dm.hole_rate)
    h["empty_windows"] += dm.empty_windows
    pixels = np.bincount(mask.ravel(), minlength=256)
    inst = out.instances
    for lab in frame.instances:
        n_px = int(pixels[lab.inst_id]) if 0 <= lab.inst_id < 256 else 0
        if n_px == 0:  # not in the mask: the field's loaders drop it too
            continue
        R, t = np.asarray(lab.R, np.float64), np.asarray(lab.t, np.float64)
        inst["cls_id"].append(int(lab.cls_id))
        inst["distance_m"].append(float(np.linalg.norm(t)))
        inst["elevation_deg"].append(float(elevation_deg(R[None], t[None])[0]))
        inst["inplane_deg"].append(float(inplane_deg(R[None], t[None], K)[0]))
        inst["diagonal_m"].append(float(lab.s))
        inst["extents_m"].append(lab.s * np.asarray(lab.nocs_extents, np.float64))
        inst["visible_fraction"].append(box_visible_fraction(n_px, R, t, lab.s, lab.nocs_extents, K))
    if frame.rgb is not None:
        for k, v in image_statistics(frame.rgb).items():
            out.images[k].append(v)


def measure_set(index: DatasetIndex, cfg: GapConfig, rng: np.random.Generator, name: str, spec: str = "",
                n_points: int | None = None, progress: bool = False) -> SetMeasures:
    """Measure the frames of ``index`` drawn by :func:`sample_frames` with ``rng``. With
    ``n_points``, also keep one encoder sample per kept instance (SPD's filters; points drawn
    with a generator seeded by (seed, frame id, instance id), so a frame gives the same
    samples in any report)."""
    out = SetMeasures(name, spec or str(index.root), index.layout, index.split, len(index))
    out.categories = index.categories
    picks = sample_frames(len(index), cfg.max_frames, rng)
    if progress:
        from tqdm import tqdm

        picks = tqdm(picks, desc=f"gap: measuring {name}", unit="frame")
    for i in picks:
        frame = index.read(int(i))
        out.frame_ids.append(frame.frame_id)
        measure_frame(frame, cfg, out)
        if n_points:
            for inst in extract_instances(frame).instances:
                r = np.random.default_rng(stable_seed("gap", cfg.seed, frame.frame_id, inst.label.inst_id))
                out.samples.append(make_sample(inst, frame.frame_id, n_points, r))
    out.finish()
    return out
