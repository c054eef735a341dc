"""What the dataset browser reads: every split of a dataset through
:func:`nocsforge_readers.open_dataset` (any registered layout), one :class:`FrameView` per
frame (its instances' measures, the reader's skips, the field's filters) and the dataset's own
record (the nocsforge manifest when there is one).

Per instance (those with at least one mask pixel, as the field's loaders keep them; the same
rule as :mod:`studies.gap`): distance ``||t||`` (m, OpenCV camera frame), viewing elevation
and in-plane rotation (deg, :mod:`studies.gap.instances`), visible fraction, metric size (box
diagonal ``s``, m), mask pixels and, for mugs, handle visibility. The visible fraction is the
mask's pixels over the area of the convex hull of the model's surface points
(``index.model_points``) projected at the label's pose, capped at 1: about 0.9-1 for an
unoccluded convex object, lower when occluded or cut by the image border (a mug's handle or an
open laptop lowers the unoccluded value a little); without a readable model it falls back to
the gap report's projected-box hull (lower for round shapes), counted in ``visible_from``. A
frame counts as *occluded* when one of its instances shows less than :data:`OCCLUDED_BELOW`.
A frame has
*skips* when its files are missing (a frame the run skipped, or an incomplete copy), it cannot
be read, the reader could not label an instance, or the field's filters (SPD's, see
:mod:`nocsforge_readers.instances`) drop an instance or the frame.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core.categories import BY_ID
from nocsforge_readers import DatasetIndex, FrameRecord, open_dataset
from nocsforge_readers.instances import extract_instances
from studies.gap.instances import box_visible_fraction, elevation_deg, inplane_deg
from studies.gap.measure import DatasetSpec, sample_frames

SPLITS = ("train", "val", "test")
OCCLUDED_BELOW = 0.7  # visible fraction under which a frame counts as occluded
MODEL_POINTS = 2048  # surface points per model for its projected silhouette hull
MEASURES = ("distance_m", "elevation_deg", "inplane_deg", "visible_fraction", "diagonal_m", "pixels")


@dataclass
class FrameView:
    """One listed or missing frame. status: ok | missing (files missing) | unreadable."""

    dataset: str
    split: str
    frame_id: str
    status: str
    position: int = -1  # in its split's index (-1: missing)
    detail: str = ""
    instances: list[dict] = field(default_factory=list)  # one dict per instance with mask pixels
    reader_skips: list[tuple[int, str]] = field(default_factory=list)
    dropped: dict = field(default_factory=dict)  # the field's filters: reason -> instances
    frame_dropped: str | None = None

    @property
    def categories(self) -> list[str]:
        return sorted({BY_ID[i["cls_id"]].name for i in self.instances})

    @property
    def occluded(self) -> bool:
        return any(np.isfinite(i["visible_fraction"]) and i["visible_fraction"] < OCCLUDED_BELOW
                   for i in self.instances)

    @property
    def has_skips(self) -> bool:
        return self.status != "ok" or bool(self.reader_skips) or bool(self.dropped) or self.frame_dropped is not None

    def skip_lines(self) -> list[str]:
        out = [] if self.status == "ok" else [f"{self.status}: {self.detail}"]
        out += [f"instance {i}: {r} (reader)" for i, r in self.reader_skips]
        out += [f"{n} instance(s) dropped: {r} (the field's filters)" for r, n in sorted(self.dropped.items())]
        if self.frame_dropped:
            out.append(f"frame dropped by the field's filters: {self.frame_dropped}")
        return out


@dataclass
class DatasetView:
    """A dataset as the browser shows it. ``measured``: frames read (ok or unreadable);
    ``frames``: those and the missing ones, in split order."""

    name: str
    root: Path
    layout: str
    splits: dict[str, int]  # split -> frames listed (complete)
    manifest: dict | None
    frames: list[FrameView]
    indexes: dict[str, DatasetIndex] = field(repr=False, default_factory=dict)

    @property
    def measured(self) -> list[FrameView]:
        return [f for f in self.frames if f.status != "missing"]

    def instance_table(self) -> dict[str, np.ndarray]:
        """Per-instance arrays over the frames read: cls_id, each of :data:`MEASURES`, handle (mugs: 0/1, else -1)."""
        rows = [i for f in self.frames for i in f.instances]
        out = {"cls_id": np.array([i["cls_id"] for i in rows], np.int64)}
        for k in MEASURES:
            out[k] = np.array([i[k] for i in rows], np.float64)
        out["handle"] = np.array([i["handle"] for i in rows], np.int64)
        return out

    def objects_per_frame(self, cls_id: int | None = None) -> np.ndarray:
        """(F,) instances (of ``cls_id``, or of any category) in each frame read without error."""
        return np.array([sum(1 for i in f.instances if cls_id is None or i["cls_id"] == cls_id)
                         for f in self.frames if f.status == "ok"], np.int64)

    def skip_counts(self) -> Counter:
        c: Counter = Counter()
        for f in self.frames:
            if f.status != "ok":
                c[f"frame {f.status}"] += 1
            c.update(f"instance: {r} (reader)" for _, r in f.reader_skips)
            c.update({f"instance: {r} (filters)": n for r, n in f.dropped.items()})
            if f.frame_dropped:
                c[f"frame: {f.frame_dropped} (filters)"] += 1
        return c


def visible_fraction(n_px: int, lab, K: np.ndarray, index: DatasetIndex | None) -> tuple[float, str]:
    """(fraction, "model" | "box"): mask pixels over the projected model hull (capped at 1),
    else over the projected box hull."""
    if index is not None:
        try:
            pts = np.asarray(index.model_points(lab.model_id, MODEL_POINTS), np.float64)
        except (OSError, ValueError, NotImplementedError, KeyError):  # no readable model: the box below
            pts = None
        if pts is not None:
            X = lab.s * pts @ np.asarray(lab.R, np.float64).T + np.asarray(lab.t, np.float64)
            if np.all(X[:, 2] > 1e-6):
                uv = (X @ K.T)[:, :2] / X[:, 2:3]
                area = cv2.contourArea(cv2.convexHull(uv.astype(np.float32)))
                if area > 0:
                    return min(float(n_px / area), 1.0), "model"
    return box_visible_fraction(n_px, lab.R, lab.t, lab.s, lab.nocs_extents, K), "box"


def measure_instances(frame: FrameRecord, index: DatasetIndex | None = None) -> list[dict]:
    """The measures of each labelled instance of ``frame`` that has mask pixels (``index``:
    where its models are, for the visible fraction)."""
    pixels = np.bincount(frame.mask.ravel(), minlength=256)
    out = []
    for lab in frame.instances:
        n_px = int(pixels[lab.inst_id]) if 0 <= lab.inst_id < 256 else 0
        if n_px == 0:
            continue
        R, t = np.asarray(lab.R, np.float64), np.asarray(lab.t, np.float64)
        out.append({"inst_id": int(lab.inst_id), "cls_id": int(lab.cls_id), "model_id": str(lab.model_id),
                    "source": lab.source, "distance_m": float(np.linalg.norm(t)),
                    "elevation_deg": float(elevation_deg(R[None], t[None])[0]),
                    "inplane_deg": float(inplane_deg(R[None], t[None], frame.K)[0]),
                    **dict(zip(("visible_fraction", "visible_from"), visible_fraction(n_px, lab, frame.K, index))),
                    "diagonal_m": float(lab.s), "pixels": float(n_px),
                    "handle": int(bool(lab.handle_visible)) if BY_ID[int(lab.cls_id)].name == "mug" else -1})
    return out


def open_splits(spec: DatasetSpec, cache_dir=None) -> dict[str, DatasetIndex]:
    """The split of ``spec``, or every split of :data:`SPLITS` the dataset has (a ValueError
    naming the folder when it has none)."""
    if not spec.path.is_dir():
        raise FileNotFoundError(f"{spec.path}: dataset folder does not exist")
    out, errors = {}, []
    for split in ([spec.split] if spec.split else SPLITS):
        try:
            index = open_dataset(spec.path, spec.layout, split, cache_dir=cache_dir)
        except (ValueError, FileNotFoundError) as err:
            errors.append(str(err))
            continue
        if len(index) or index.missing:
            out[split] = index
    if not out:
        raise ValueError(f"{spec.path}: no split with frames" + (f" ({errors[0]})" if errors else ""))
    return out


def collect(spec: DatasetSpec, name: str, *, max_frames: int = 500, seed: int = 0, cache_dir=None,
            progress: bool = False) -> DatasetView:
    """Read up to ``max_frames`` frames of every split (a seeded draw without replacement over
    all of them when there are more; ``np.random.default_rng(seed)``) and list the missing ones."""
    indexes = open_splits(spec, cache_dir)
    listed = [(s, i) for s, ix in indexes.items() for i in range(len(ix))]
    picks = sample_frames(len(listed), max_frames, np.random.default_rng(seed))
    frames: list[FrameView] = []
    it = [listed[int(p)] for p in picks]
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"view: reading {name}", unit="frame")
    for split, i in it:
        ix = indexes[split]
        fid = ix.frame_ids[i]
        try:
            fr = ix.read(i)
            ins = extract_instances(fr)
        except (OSError, ValueError, KeyError, IndexError) as err:  # a broken file: counted, shown, not fatal
            frames.append(FrameView(name, split, fid, "unreadable", i, f"{type(err).__name__}: {err}"))
            continue
        frames.append(FrameView(name, split, fid, "ok", i, instances=measure_instances(fr, ix),
                                reader_skips=list(fr.skipped),
                                dropped=dict(ins.dropped - Counter(r for _, r in fr.skipped)),
                                frame_dropped=ins.frame_dropped if ins.frame_dropped != "no_instances" or
                                fr.instances else None))
    first = next(iter(indexes.values()))
    manifest = getattr(first, "manifest", None)
    why = "files missing (not copied completely?)"
    if isinstance(manifest, dict) and isinstance(manifest.get("skipped"), dict) and manifest["skipped"]:
        why = "files missing; the run's skips: " + ", ".join(f"{n} x {r}" for r, n in sorted(manifest["skipped"].items()))
    named = {}  # frame id -> why, where the run's manifest names its skipped frames (nocsforge generate)
    listed_skips = manifest.get("skipped_frames") if isinstance(manifest, dict) else None
    for reason, entries in (listed_skips.items() if isinstance(listed_skips, dict) else ()):
        for e in entries if isinstance(entries, list) else ():
            if isinstance(e, dict) and isinstance(e.get("frame"), str):
                named[e["frame"]] = f"skipped by the run: {reason} ({e.get('detail', '')})"
    for split, ix in indexes.items():
        frames += [FrameView(name, split, fid, "missing", detail=named.get(fid, why)) for fid in ix.missing]
    return DatasetView(name, spec.path, first.layout, {s: len(ix) for s, ix in indexes.items()}, manifest, frames,
                       indexes)
