"""Generic depth noise: additive and multiplicative Gaussian noise, quantisation to the sensor's depth unit."""
from __future__ import annotations

import numpy as np

from augment.checks import check_rng
from augment.depth.pixels import check_depth, check_range


def gaussian_noise(depth_m: np.ndarray, rng: np.random.Generator, sigma_m: float = 0.002) -> np.ndarray:
    """Add N(0, sigma_m) metres to every valid pixel. depth_m: (H, W). A pixel pushed to
    <= 0 becomes invalid (a sensor reports nothing there, never a negative depth)."""
    check_depth(depth_m, "gaussian_noise")
    check_rng(rng, "gaussian_noise")
    sigma_m = check_range(sigma_m, "sigma_m", "gaussian_noise")
    if sigma_m == 0:
        return depth_m.copy()
    valid = depth_m > 0
    out = depth_m + rng.standard_normal(depth_m.shape, dtype=np.float32).astype(depth_m.dtype) * sigma_m
    out[~valid | (out <= 0)] = 0
    return out.astype(depth_m.dtype, copy=False)


def multiplicative_noise(
    depth_m: np.ndarray, rng: np.random.Generator, sigma: float = 0.01, per_pixel: bool = False
) -> np.ndarray:
    """Scale depth by ``1 + sigma * N(0, 1)``: one factor per image by default (a depth-scale
    calibration error, as the multiplicative gamma noise of Dex-Net 2.0, Mahler et al. 2017),
    or an independent factor per pixel (``per_pixel=True``, noise std ``sigma * z``).
    The factor is clipped to >= 0.05 so depth never flips sign."""
    check_depth(depth_m, "multiplicative_noise")
    check_rng(rng, "multiplicative_noise")
    sigma = check_range(sigma, "sigma", "multiplicative_noise")
    if sigma == 0:
        return depth_m.copy()
    shape = depth_m.shape if per_pixel else ()
    factor = np.maximum(1.0 + sigma * rng.standard_normal(shape), 0.05)
    return (depth_m * factor).astype(depth_m.dtype, copy=False)


def quantize(depth_m: np.ndarray, unit_m: float = 0.001) -> np.ndarray:
    """Round depth to multiples of the sensor's depth unit (1 mm = a uint16 mm PNG).
    Valid pixels that round to 0 become invalid. ``unit_m = 0``: identity."""
    check_depth(depth_m, "quantize")
    unit_m = check_range(unit_m, "unit_m", "quantize")
    if unit_m == 0:
        return depth_m.copy()
    out = np.round(depth_m.astype(np.float64) / unit_m) * unit_m
    return out.astype(depth_m.dtype)
