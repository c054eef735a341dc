"""The depth measures of unlabelled RGB-D frames, shared by the gap report (:mod:`studies.gap.measure`)
and the sensor fit (:mod:`studies.fit.measures`): depth edges, local plane fits (depth noise
against distance, after Nguyen, Izadi & Lovell, 3DIMPVT 2012), hole windows and, for the fit
(:func:`measure_depth` with ``sensor=True``), three more:

- incidence angle: between the window's mean camera ray and the surface normal, from
  :func:`augment.depth.normals_from_depth` of the 5x5 median-filtered depth (filtered so that
  the sensor noise does not tilt the normals), averaged over the window (degrees).
- quantisation step: in each plane window, the smallest positive difference between the
  distinct depths it holds (depth stored in whole millimetres reads >= 1 mm). A
  disparity-quantised sensor steps by ``z^2 step / (f b)``.
- flying pixels: among pixels on a depth discontinuity (the 3x3 valid depths spread by more
  than ``depth_edge_rel`` x the depth), those whose depth lies inside the jump, more than
  :data:`FLYING_MARGIN` of the spread from both ends (a mixed return between two surfaces, ToF).

Depth maps are (H, W) metres, 0 = no measurement; K (3, 3) OpenCV intrinsics; windows are
non-overlapping and row-major.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from augment.depth import normals_from_depth
from augment.depth.normals import ray_angle
from augment.depth.pixels import valid_min_max

FLYING_MARGIN = 0.25  # fraction of the jump a flying pixel keeps from both surfaces


def _blocks(a: np.ndarray, n: int) -> np.ndarray:
    """(H, W) -> (H // n * W // n, n * n): the non-overlapping n x n windows, row-major."""
    h, w = a.shape[0] // n * n, a.shape[1] // n * n
    return a[:h, :w].reshape(h // n, n, w // n, n).swapaxes(1, 2).reshape(-1, n * n)


def depth_edges(depth_m: np.ndarray, mask: np.ndarray | None, rel_jump: float) -> np.ndarray:
    """(H, W) bool: both pixels of every 4-neighbour pair with a depth jump (both valid, jump >
    ``rel_jump`` x the nearer depth) or with different mask values (instance borders)."""
    z = depth_m.astype(np.float64)
    edges = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a = z[:-1] if axis == 0 else z[:, :-1]
        b = z[1:] if axis == 0 else z[:, 1:]
        hit = (a > 0) & (b > 0) & (np.abs(a - b) > rel_jump * np.minimum(a, b))
        if mask is not None:
            hit |= (mask[:-1] != mask[1:]) if axis == 0 else (mask[:, :-1] != mask[:, 1:])
        if axis == 0:
            edges[:-1] |= hit
            edges[1:] |= hit
        else:
            edges[:, :-1] |= hit
            edges[:, 1:] |= hit
    return edges


def plane_fit_residuals(depth_m: np.ndarray, window: int = 7, min_valid: float = 1.0,
                        exclude: np.ndarray | None = None, extra: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Local plane fits in non-overlapping ``window`` x ``window`` windows.

    depth_m: (H, W) metres, 0 = none; exclude: optional (H, W) bool, windows touching it are
    skipped (edges). A plane ``n . X = 1`` through back-projected points
    ``X = z K^-1 (u, v, 1)`` is exactly an affine function of inverse depth in pixel
    coordinates, ``1 / z = n . K^-1 (u, v, 1)``; it is fitted by least squares on (u, v), which
    carry no noise (depth noise runs along the rays: a fit ``z = a x + b y + c`` on
    back-projected x, y absorbs part of it and reads ~5 % low). Residuals are taken in depth,
    ``z - 1 / fit``. Returns ``(distance (W,), residual_std (W,))`` in metres: the window's mean
    depth and the residual std with n - 3 degrees of freedom. Batched closed form of the 2 x 2
    normal equations on centred coordinates (a lstsq per window would be ~100x slower).
    extra: optional (H, W) per-pixel map (e.g. the incidence angle); when given, a third array
    holds its mean over each returned window's valid pixels.
    """
    n = int(window)
    h, w = depth_m.shape[0] // n * n, depth_m.shape[1] // n * n
    z = depth_m[:h, :w].astype(np.float64)
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    Z = _blocks(z, n)
    m = Z > 0
    cnt = m.sum(1)
    keep = cnt >= max(int(np.ceil(min_valid * n * n - 1e-9)), 4)
    if exclude is not None:
        keep &= ~_blocks(exclude, n).any(1)
    Z, m, cnt = Z[keep], m[keep], cnt[keep]
    U, V = _blocks(cols, n)[keep], _blocks(rows, n)[keep]
    Wv = np.where(m, 1.0 / np.where(m, Z, 1.0), 0.0)  # inverse depth
    mean = lambda a: (a * m).sum(1) / cnt  # noqa: E731 - means over the valid pixels
    mw = mean(Wv)
    du, dv, dw = (U - mean(U)[:, None]) * m, (V - mean(V)[:, None]) * m, (Wv - mw[:, None]) * m
    suu, svv, suv = (du * du).sum(1), (dv * dv).sum(1), (du * dv).sum(1)
    suw, svw = (du * dw).sum(1), (dv * dw).sum(1)
    det = suu * svv - suv**2
    ok = det > 1e-9 * np.maximum(suu * svv, 1e-300)  # collinear pixels (sparse windows): no plane
    det = np.where(ok, det, 1.0)
    a = (suw * svv - svw * suv) / det
    b = (svw * suu - suw * suv) / det
    fit = mw[:, None] + a[:, None] * du + b[:, None] * dv
    ok &= np.all((fit > 0) | ~m, axis=1)
    r = np.where(m, Z - 1.0 / np.where(fit > 0, fit, 1.0), 0.0)
    std = np.sqrt((r**2).sum(1) / (cnt - 3))
    if extra is None:
        return mean(Z)[ok], std[ok]
    E = _blocks(np.asarray(extra, np.float64)[:h, :w], n)[keep]
    return mean(Z)[ok], std[ok], mean(E)[ok]


def hole_windows(depth_m: np.ndarray, window: int = 16) -> tuple[np.ndarray, np.ndarray, int]:
    """Per ``window``-px window: ``(distance (V,) m = median valid depth, hole_rate (V,))`` of
    the windows with some depth, and the number of windows without any."""
    Z = _blocks(depth_m.astype(np.float64), int(window))
    valid = Z > 0
    some = valid.any(1)
    Z, valid = Z[some], valid[some]
    # Median of the valid values: holes sort last as +inf (5x faster than np.nanmedian).
    srt = np.sort(np.where(valid, Z, np.inf), axis=1)
    cnt = valid.sum(1)
    rows = np.arange(len(srt))
    med = 0.5 * (srt[rows, (cnt - 1) // 2] + srt[rows, cnt // 2])
    return med, 1.0 - cnt / Z.shape[1], int((~some).sum())


def binned(x: np.ndarray, y: np.ndarray, edges: np.ndarray, reduce,
           min_count: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(reduce(y in bin) (B,), count (B,))`` over bins ``[edges[i], edges[i+1])`` of x; NaN
    where a bin has fewer than ``min_count`` values."""
    idx = np.searchsorted(edges, x, side="right") - 1
    out, counts = np.full(len(edges) - 1, np.nan), np.zeros(len(edges) - 1, np.int64)
    for k in range(len(edges) - 1):
        sel = y[idx == k]
        counts[k] = len(sel)
        if len(sel) >= max(min_count, 1):
            out[k] = reduce(sel)
    return out, counts



def window_steps(depth_m: np.ndarray, n: int, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per full, edge-free ``n x n`` window with 2+ distinct depths: (mean depth, smallest step), m."""
    Z = _blocks(depth_m, n).astype(np.float64)
    E = _blocks(exclude, n)
    Z = Z[(Z > 0).all(1) & ~E.any(1)]
    srt = np.sort(Z, axis=1)
    diff = np.diff(srt, axis=1)
    diff = np.where(diff > 1e-7, diff, np.inf)
    step = diff.min(1)
    ok = np.isfinite(step)
    return Z.mean(1)[ok], step[ok]


def incidence_angle_deg(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) degrees between each pixel's camera ray and the surface normal of the 5x5
    median-filtered depth (float32 depth; holes stay holes)."""
    smooth = cv2.medianBlur(depth_m, 5)
    smooth = np.where(depth_m > 0, smooth, 0).astype(np.float32)
    return np.degrees(ray_angle(smooth, K, normals_from_depth(smooth, K)))


def flying_pixels(depth_m: np.ndarray, rel_jump: float) -> tuple[int, int]:
    """(pixels on a depth discontinuity, those of them flying), see the module docstring."""
    valid = depth_m > 0
    lo, hi = valid_min_max(depth_m, valid, 3)
    spread = hi - lo
    jump = valid & (spread > rel_jump * np.maximum(lo, 1e-6))
    inside = (depth_m - lo > FLYING_MARGIN * spread) & (hi - depth_m > FLYING_MARGIN * spread)
    return int(jump.sum()), int((jump & inside).sum())


@dataclass
class FrameDepth:
    """The depth measurements of one frame (:func:`measure_depth`); distances in metres."""

    plane_distance_m: np.ndarray  # (W,) plane windows' mean depth
    plane_residual_m: np.ndarray  # (W,) their residual std
    hole_distance_m: np.ndarray  # (V,) hole windows' median valid depth
    hole_rate: np.ndarray  # (V,)
    empty_windows: int  # hole windows without any depth
    pixels: int
    holes: int
    band_pixels: int  # within edge_band_px of a depth edge (or mask border)
    band_holes: int
    plane_angle_deg: np.ndarray | None = None  # (W,) sensor=True: mean incidence angle
    quant_distance_m: np.ndarray | None = None  # sensor=True: windows' mean depth
    quant_step_m: np.ndarray | None = None  # sensor=True: their smallest depth step
    edge_pixels: int = 0  # sensor=True: pixels on a depth discontinuity
    flying: int = 0  # sensor=True: those of them flying


def measure_depth(depth_m: np.ndarray, K: np.ndarray, cfg, mask: np.ndarray | None = None,
                  sensor: bool = False) -> FrameDepth:
    """The depth measures of one frame.

    depth_m: (H, W) metres, 0 = none (float32 for ``sensor``: the median filter needs it);
    K: (3, 3); cfg: a :class:`studies.gap.measure.GapConfig` (window, plane_min_valid,
    depth_edge_rel, edge_band_px, hole_window); mask: optional (H, W) instance mask whose
    borders count as edges (the gap report's); sensor: also the incidence angle, quantisation
    steps and flying pixels (the sensor fit's).
    """
    edges = depth_edges(depth_m, mask, cfg.depth_edge_rel)
    angle = incidence_angle_deg(depth_m, K) if sensor else None
    plane = plane_fit_residuals(depth_m, cfg.window, cfg.plane_min_valid, exclude=edges, extra=angle)
    hole = depth_m <= 0
    band = cv2.dilate(edges.astype(np.uint8), np.ones((2 * cfg.edge_band_px + 1,) * 2, np.uint8)).astype(bool)
    hd, hr, empty = hole_windows(depth_m, cfg.hole_window)
    out = FrameDepth(plane[0], plane[1], hd, hr, empty, hole.size, int(hole.sum()), int(band.sum()),
                     int((hole & band).sum()))
    if sensor:
        out.plane_angle_deg = plane[2]
        out.quant_distance_m, out.quant_step_m = window_steps(depth_m, cfg.window, edges)
        out.edge_pixels, out.flying = flying_pixels(depth_m, cfg.depth_edge_rel)
    return out
