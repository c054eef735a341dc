"""Argument checks and pixel helpers shared by the depth-sensor models of :mod:`augment.depth`."""
from __future__ import annotations

import math

import cv2
import numpy as np


def check_depth(depth_m: np.ndarray, who: str) -> np.ndarray:
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2:
        shape = getattr(depth_m, "shape", type(depth_m).__name__)
        raise ValueError(f"{who}: depth_m must be an (H, W) array in metres, got {shape}")
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise ValueError(
            f"{who}: depth_m must be floating-point metres (0 = invalid), got dtype {depth_m.dtype}; "
            "convert uint16 millimetres with depth_mm.astype(np.float32) / 1000"
        )
    if depth_m.size and not (np.isfinite(depth_m).all() and depth_m.min() >= 0):
        raise ValueError(f"{who}: depth_m must be finite and >= 0 (0 = invalid); found NaN, inf or negative values")
    return depth_m


def check_K(K: np.ndarray, who: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{who}: K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    return K


def check_range(value: float, name: str, who: str, lo: float = 0.0, hi: float = math.inf) -> float:
    value = float(value)
    if not (lo <= value <= hi) or math.isnan(value):
        raise ValueError(f"{who}: {name} must lie in [{lo}, {hi}], got {value}")
    return value


def rays(K: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Per-column x/z ``(1, W)`` and per-row y/z ``(H, 1)`` of the pixel rays (z = 1)."""
    h, w = shape
    rx = ((np.arange(w, dtype=np.float32) - K[0, 2]) / K[0, 0])[None, :]
    ry = ((np.arange(h, dtype=np.float32) - K[1, 2]) / K[1, 1])[:, None]
    return rx.astype(np.float32), ry.astype(np.float32)


def valid_min_max(depth: np.ndarray, valid: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of the valid depths in each ``size x size`` window (invalid ignored)."""
    kernel = np.ones((size, size), np.uint8)
    big = np.where(valid, depth, np.float32(1e9)).astype(np.float32)
    lo = cv2.erode(big, kernel, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    return lo, hi


def pixel_offsets(rng: np.random.Generator, sigma_px: float, shape: tuple[int, int]) -> np.ndarray:
    """Integer offsets ``round(N(0, sigma_px))`` (int32, ``shape``), drawn exactly from their
    discrete distribution by inverting its CDF on one uniform per pixel (a quarter of the
    cost of drawing normals; offsets beyond 5 sigma are dropped)."""
    kmax = int(math.ceil(5 * sigma_px - 0.5)) if sigma_px > 0.1 else 1
    cdf = [0.5 * (1 + math.erf((k + 0.5) / (sigma_px * math.sqrt(2)))) for k in range(-kmax, kmax)]
    u = rng.random(shape, dtype=np.float32)
    count = np.zeros(shape, np.int8)
    for c in cdf:  # offset = -kmax + number of CDF steps at or below u
        count += (u >= np.float32(c)).view(np.int8)
    return count.astype(np.int32) - kmax


def shift_pixels(sigma_px: float, rng: np.random.Generator, *images: np.ndarray) -> list[np.ndarray]:
    """Lateral noise: each pixel takes the value of the pixel nearest to its position moved by
    N(0, sigma_px) in x and y (clamped to the image); all ``images`` (H, W) move alike.

    Nearest, not bilinear as in simkinect / BlenderProc: bilinear sampling averages a measured
    depth with an invalid 0 and invents depths that no surface has.
    """
    h, w = images[0].shape
    cols = np.clip(pixel_offsets(rng, sigma_px, (h, w)) + np.arange(w, dtype=np.int32)[None, :], 0, w - 1)
    rows = np.clip(pixel_offsets(rng, sigma_px, (h, w)) + np.arange(h, dtype=np.int32)[:, None], 0, h - 1)
    flat = rows * w + cols
    return [img.ravel()[flat] for img in images]
