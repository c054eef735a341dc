"""The statistics a sensor fit matches, measured on unlabelled RGB-D frames, and their distances.

Depth measures are those of :func:`studies.gap.depth.measure_depth` with ``sensor=True`` (the gap
report's, without mask borders as edges, plus three of the fit's own): local plane-fit
residuals (noise) against distance and against the incidence angle, hole rate overall, within
``edge_band_px`` of a depth edge and against distance, the quantisation step (mm, its median
per distance bin) and the flying-pixel rate; that module's docstring says how each is measured.

Image measures: :func:`studies.gap.images.image_statistics` per frame (brightness, colour,
saturation, sharpness, noise), compared by Wasserstein-1 distance. No label is used: depth
edges are depth jumps only (no instance mask), so the target needs no annotation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from studies.gap.depth import binned, measure_depth
from studies.gap.images import IMAGE_KEYS, image_statistics
from studies.gap.measure import GapConfig

ANGLE_EDGES_DEG = np.arange(0.0, 81.0, 10.0)

# statistic -> (unit, floor of its normalising scale in that unit)
STATISTICS: dict[str, tuple[str, float]] = {
    "noise_vs_distance": ("mm", 0.05),
    "noise_vs_angle": ("mm", 0.05),
    "hole_rate": ("fraction", 0.002),
    "hole_rate_near_edges": ("fraction", 0.005),
    "hole_rate_vs_distance": ("fraction", 0.002),
    "quantisation_step": ("mm", 0.05),
    "flying_pixel_rate": ("fraction", 0.002),
    **{f"image_{k}": ("grey levels" if k not in ("saturation", "sharpness") else "", 0.05) for k in IMAGE_KEYS},
}
# the two groups the objective weighs explicitly (studies.fit.uncertainty.objective)
GROUPS: dict[str, tuple[str, ...]] = {"depth": tuple(k for k in STATISTICS if not k.startswith("image_")),
                                      "image": tuple(k for k in STATISTICS if k.startswith("image_"))}


@dataclass
class FitStats:
    """Per-window and per-frame measurements of a set of frames (arrays after :meth:`finish`)."""

    plane_d: list = field(default_factory=list)  # m, plane windows' mean depth
    plane_r: list = field(default_factory=list)  # m, residual std
    plane_a: list = field(default_factory=list)  # deg, incidence angle
    quant_d: list = field(default_factory=list)  # m
    quant_s: list = field(default_factory=list)  # m, smallest depth step
    hole_d: list = field(default_factory=list)
    hole_r: list = field(default_factory=list)
    counts: dict = field(default_factory=lambda: {"pixels": 0, "holes": 0, "band_pixels": 0, "band_holes": 0,
                                                  "edge_pixels": 0, "flying": 0})
    images: dict = field(default_factory=lambda: {k: [] for k in IMAGE_KEYS})
    frames: int = 0
    listed: int = 0  # frames the target holds (``frames`` of them measured); 0 = not recorded
    # per frame, so that frames can be resampled (:func:`take_frames`): the counts (F, 6) in
    # COUNT_KEYS order and, after finish, each window array's per-frame lengths (F,)
    frame_counts: list = field(default_factory=list)
    sizes: dict = field(default_factory=dict)

    def finish(self) -> "FitStats":
        for k in WINDOW_KEYS:
            v = getattr(self, k)
            if isinstance(v, list):
                self.sizes[k] = np.array([len(a) for a in v], np.int64)
                setattr(self, k, np.concatenate(v).astype(np.float64) if v else np.zeros(0))
        self.images = {k: np.asarray(v, np.float64) for k, v in self.images.items()}
        self.frame_counts = np.asarray(self.frame_counts, np.int64).reshape(-1, len(COUNT_KEYS))
        return self


WINDOW_KEYS = ("plane_d", "plane_r", "plane_a", "quant_d", "quant_s", "hole_d", "hole_r")
COUNT_KEYS = ("pixels", "holes", "band_pixels", "band_holes", "edge_pixels", "flying")


def take_frames(s: FitStats, idx: np.ndarray) -> FitStats:
    """The statistics of frames ``idx`` of a finished ``s`` (positions, repeats allowed: a
    bootstrap resample over frames)."""
    idx = np.asarray(idx, np.int64)
    out = FitStats(frames=len(idx))
    for k in WINDOW_KEYS:
        sizes = s.sizes[k]
        ends = np.cumsum(sizes)
        starts = ends - sizes
        sel = np.concatenate([np.arange(starts[i], ends[i]) for i in idx]) if len(idx) else np.zeros(0, np.int64)
        setattr(out, k, getattr(s, k)[sel])
        out.sizes[k] = sizes[idx]
    fc = s.frame_counts[idx]
    out.frame_counts = fc
    out.counts = {k: int(v) for k, v in zip(COUNT_KEYS, fc.sum(0))}
    # image statistics exist per frame that had colour; a target without colour has none
    out.images = {k: (v[idx] if len(v) == s.frames else v) for k, v in s.images.items()}
    return out


def measure_frame(depth_m: np.ndarray, rgb: np.ndarray | None, K: np.ndarray, cfg: GapConfig, out: FitStats) -> None:
    """Add one frame (depth (H, W) metres, 0 = none; rgb (H, W, 3) uint8; K (3, 3)) to ``out``."""
    dm = measure_depth(depth_m.astype(np.float32), K, cfg, sensor=True)
    out.plane_d.append(dm.plane_distance_m)
    out.plane_r.append(dm.plane_residual_m)
    out.plane_a.append(dm.plane_angle_deg)
    out.quant_d.append(dm.quant_distance_m)
    out.quant_s.append(dm.quant_step_m)
    c = out.counts
    c["pixels"] += dm.pixels
    c["holes"] += dm.holes
    c["band_pixels"] += dm.band_pixels
    c["band_holes"] += dm.band_holes
    out.hole_d.append(dm.hole_distance_m)
    out.hole_r.append(dm.hole_rate)
    c["edge_pixels"] += dm.edge_pixels
    c["flying"] += dm.flying
    out.frame_counts.append([dm.pixels, dm.holes, dm.band_pixels, dm.band_holes, dm.edge_pixels, dm.flying])
    if rgb is not None:
        for k, v in image_statistics(rgb).items():
            out.images[k].append(v)
    out.frames += 1


def curves(s: FitStats, cfg: GapConfig) -> dict[str, np.ndarray]:
    """The binned curves: noise (mm) vs distance and angle, hole rate vs distance, step (mm) vs distance."""
    edges = cfg.bin_edges()
    mw = cfg.min_windows_per_bin
    return {
        "noise_vs_distance": 1e3 * binned(s.plane_d, s.plane_r, edges, np.median, mw)[0],
        "noise_vs_angle": 1e3 * binned(s.plane_a, s.plane_r, ANGLE_EDGES_DEG, np.median, mw)[0],
        "hole_rate_vs_distance": binned(s.hole_d, s.hole_r, edges, np.mean, mw)[0],
        "quantisation_step": 1e3 * binned(s.quant_d, s.quant_s, edges, np.median, mw)[0],
    }


def scalars(s: FitStats) -> dict[str, float | None]:
    c = s.counts
    return {"hole_rate": c["holes"] / max(c["pixels"], 1),
            "hole_rate_near_edges": c["band_holes"] / c["band_pixels"] if c["band_pixels"] else None,
            "flying_pixel_rate": c["flying"] / c["edge_pixels"] if c["edge_pixels"] else None}


def _curve_distance(a: np.ndarray, b: np.ndarray) -> float | None:
    both = np.isfinite(a) & np.isfinite(b)
    return float(np.abs(a[both] - b[both]).mean()) if both.any() else None


@dataclass
class Summary:
    """What the distances compare of a set of frames: its curves, rates and per-frame image statistics."""

    curves: dict
    scalars: dict
    images: dict


def summary(s: FitStats, cfg: GapConfig) -> Summary:
    return Summary(curves(s, cfg), scalars(s), s.images)


def summary_distances(a: Summary, b: Summary) -> dict[str, float | None]:
    """:func:`distances` of two :class:`Summary`."""
    out: dict[str, float | None] = {}
    for k in STATISTICS:
        if k in a.curves:
            out[k] = _curve_distance(a.curves[k], b.curves[k])
        elif k in a.scalars:
            out[k] = None if a.scalars[k] is None or b.scalars[k] is None else abs(a.scalars[k] - b.scalars[k])
        else:
            x, y = a.images[k[6:]], b.images[k[6:]]
            out[k] = float(stats.wasserstein_distance(x, y)) if len(x) and len(y) else None
    return out


def distances(a: FitStats, b: FitStats, cfg: GapConfig) -> dict[str, float | None]:
    """Per statistic of :data:`STATISTICS`: curves by the mean absolute difference over the bins
    both sets fill, rates by their absolute difference, image statistics by Wasserstein-1.
    None where either set has no data for it."""
    return summary_distances(summary(a, cfg), summary(b, cfg))
