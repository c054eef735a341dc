"""Depth measures of the gap report: depth edges, local plane fits (depth noise against
distance, after Nguyen, Izadi & Lovell, 3DIMPVT 2012) and hole windows."""
from __future__ import annotations

import numpy as np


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

