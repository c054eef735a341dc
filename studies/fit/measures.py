"""The statistics a sensor fit matches, measured on unlabelled RGB-D frames, and their distances.

Depth measures are those of the gap report (:mod:`studies.gap.depth`): local plane-fit
residuals (noise) against distance and against the incidence angle, hole rate overall, within
``edge_band_px`` of a depth edge and against distance, plus two the report does not have:

- quantisation step: in each plane window, the smallest positive difference between the
  distinct depths it holds (mm; depth stored in whole millimetres reads >= 1 mm), its median
  per distance bin. A disparity-quantised sensor steps by ``z^2 step / (f b)``.
- flying pixels: among pixels on a depth discontinuity (the 3x3 valid depths spread by more
  than ``depth_edge_rel`` x the depth), the fraction whose depth lies inside the jump, more
  than a quarter of the spread from both ends (a mixed return between two surfaces, ToF).

Image measures: :func:`studies.gap.images.image_statistics` per frame (brightness, colour,
saturation, sharpness, noise), compared by Wasserstein-1 distance. No label is used: depth
edges are depth jumps only (no instance mask), so the target needs no annotation.

Incidence angle: between the window's mean camera ray and the surface normal, from
:func:`augment.depth.normals_from_depth` of the 5x5 median-filtered depth (filtered so that
the sensor noise does not tilt the normals), averaged over the window (degrees).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import stats

from augment.depth import normals_from_depth
from augment.depth.pixels import valid_min_max
from augment.depth.normals import ray_angle
from studies.gap.depth import binned, depth_edges, hole_windows, plane_fit_residuals
from studies.gap.images import IMAGE_KEYS, image_statistics
from studies.gap.measure import GapConfig

ANGLE_EDGES_DEG = np.arange(0.0, 81.0, 10.0)
FLYING_MARGIN = 0.25  # fraction of the jump a flying pixel keeps from both surfaces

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

    def finish(self) -> "FitStats":
        for k in ("plane_d", "plane_r", "plane_a", "quant_d", "quant_s", "hole_d", "hole_r"):
            v = getattr(self, k)
            setattr(self, k, np.concatenate(v) if isinstance(v, list) and v else np.asarray(v, np.float64))
        self.images = {k: np.asarray(v, np.float64) for k, v in self.images.items()}
        return self


def _window_steps(depth_m: np.ndarray, n: int, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per full, edge-free ``n x n`` window with 2+ distinct depths: (mean depth, smallest step), m."""
    h, w = depth_m.shape[0] // n * n, depth_m.shape[1] // n * n
    Z = depth_m[:h, :w].reshape(h // n, n, w // n, n).swapaxes(1, 2).reshape(-1, n * n).astype(np.float64)
    E = exclude[:h, :w].reshape(h // n, n, w // n, n).swapaxes(1, 2).reshape(-1, n * n)
    Z = Z[(Z > 0).all(1) & ~E.any(1)]
    srt = np.sort(Z, axis=1)
    diff = np.diff(srt, axis=1)
    diff = np.where(diff > 1e-7, diff, np.inf)
    step = diff.min(1)
    ok = np.isfinite(step)
    return Z.mean(1)[ok], step[ok]


def measure_frame(depth_m: np.ndarray, rgb: np.ndarray | None, K: np.ndarray, cfg: GapConfig, out: FitStats) -> None:
    """Add one frame (depth (H, W) metres, 0 = none; rgb (H, W, 3) uint8; K (3, 3)) to ``out``."""
    depth_m = depth_m.astype(np.float32)
    edges = depth_edges(depth_m, None, cfg.depth_edge_rel)
    smooth = cv2.medianBlur(depth_m, 5)
    smooth = np.where(depth_m > 0, smooth, 0).astype(np.float32)
    angle = np.degrees(ray_angle(smooth, K, normals_from_depth(smooth, K)))
    d, r, a = plane_fit_residuals(depth_m, cfg.window, cfg.plane_min_valid, exclude=edges, extra=angle)
    out.plane_d.append(d)
    out.plane_r.append(r)
    out.plane_a.append(a)
    qd, qs = _window_steps(depth_m, cfg.window, edges)
    out.quant_d.append(qd)
    out.quant_s.append(qs)
    hole = depth_m <= 0
    band = cv2.dilate(edges.astype(np.uint8), np.ones((2 * cfg.edge_band_px + 1,) * 2, np.uint8)).astype(bool)
    c = out.counts
    c["pixels"] += hole.size
    c["holes"] += int(hole.sum())
    c["band_pixels"] += int(band.sum())
    c["band_holes"] += int((hole & band).sum())
    hd, hr, _ = hole_windows(depth_m, cfg.hole_window)
    out.hole_d.append(hd)
    out.hole_r.append(hr)
    valid = depth_m > 0
    lo, hi = valid_min_max(depth_m, valid, 3)
    spread = hi - lo
    jump = valid & (spread > cfg.depth_edge_rel * np.maximum(lo, 1e-6))
    inside = (depth_m - lo > FLYING_MARGIN * spread) & (hi - depth_m > FLYING_MARGIN * spread)
    c["edge_pixels"] += int(jump.sum())
    c["flying"] += int((jump & inside).sum())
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


def distances(a: FitStats, b: FitStats, cfg: GapConfig) -> dict[str, float | None]:
    """Per statistic of :data:`STATISTICS`: curves by the mean absolute difference over the bins
    both sets fill, rates by their absolute difference, image statistics by Wasserstein-1.
    None where either set has no data for it."""
    ca, cb = curves(a, cfg), curves(b, cfg)
    sa, sb = scalars(a), scalars(b)
    out: dict[str, float | None] = {}
    for k in STATISTICS:
        if k in ca:
            out[k] = _curve_distance(ca[k], cb[k])
        elif k in sa:
            out[k] = None if sa[k] is None or sb[k] is None else abs(sa[k] - sb[k])
        else:
            x, y = a.images[k[6:]], b.images[k[6:]]
            out[k] = float(stats.wasserstein_distance(x, y)) if len(x) and len(y) else None
    return out
