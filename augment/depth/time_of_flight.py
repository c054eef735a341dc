"""Kinect-Azure-class time-of-flight depth, after BlenderProc's ``add_kinect_azure_noise``
(Denninger et al., 2019/2023) and the noise figures of Tölgyessy et al., "Evaluation of the Azure
Kinect and Its Comparison to Kinect V1 and Kinect V2" (Sensors 2021)."""
from __future__ import annotations

import cv2
import numpy as np

from augment.checks import check_rng
from augment.depth.pixels import check_depth, check_K, check_range, rays, shift_pixels, valid_min_max


def tof(
    depth_m: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    shift_sigma_px: float = 0.25,
    noise_base_m: float = 0.0005,
    noise_per_m: float = 0.001,
    noise_start_m: float = 0.5,
    flying_threshold_m: float = 0.02,
    flying_p: float = 0.5,
    invalid_spread_m: float | None = 0.8,
    rgb: np.ndarray | None = None,
    dark_threshold: int = 15,
) -> np.ndarray:
    """Kinect-Azure-class time-of-flight depth, after BlenderProc's ``add_kinect_azure_noise``.

    depth_m: (H, W) clean depth, metres; K: (3, 3); rgb: optional (H, W, 3) uint8 colour
    registered to the depth.

    1. lateral noise: N(0, shift_sigma_px) pixel offsets (nearest neighbour);
    2. flying pixels: where the 3x3 valid depths spread by more than ``flying_threshold_m``
       (a discontinuity), with probability ``flying_p`` a pixel's footprint straddles both
       surfaces and it reads ``(1 - a) z_own + a z_other``, a ~ U(0, 1), z_other the 3x3
       depth farthest from its own (mixed return, along the pixel's own ray);
    3. invalid where the 3x3 spread exceeds ``invalid_spread_m`` (BlenderProc's 0.8 m
       ambiguity cut; None = off) or where the grey level of ``rgb`` is below
       ``dark_threshold`` (too little signal);
    4. radial noise: ToF measures range r along the ray, with std
       ``noise_base_m + noise_per_m * max(r - noise_start_m, 0)`` (0.5 mm + 1 mm per metre
       beyond 0.5 m); its z component is ``r_noise * z / r``.

    Fixed from BlenderProc: its bilinear shift mixes depth with invalid zeros, and its noise
    is added to invalid pixels too, turning "no measurement" into millimetre depths.
    """
    who = "tof"
    check_depth(depth_m, who)
    K = check_K(K, who)
    check_rng(rng, who)
    shift_sigma_px = check_range(shift_sigma_px, "shift_sigma_px", who)
    noise_base_m = check_range(noise_base_m, "noise_base_m", who)
    noise_per_m = check_range(noise_per_m, "noise_per_m", who)
    noise_start_m = check_range(noise_start_m, "noise_start_m", who)
    flying_threshold_m = check_range(flying_threshold_m, "flying_threshold_m", who)
    flying_p = check_range(flying_p, "flying_p", who, 0.0, 1.0)
    if invalid_spread_m is not None:
        invalid_spread_m = check_range(invalid_spread_m, "invalid_spread_m", who)
    h, w = depth_m.shape

    z = depth_m.astype(np.float32)
    if shift_sigma_px > 0:
        z = shift_pixels(shift_sigma_px, rng, z)[0].reshape(h, w)
    valid = (z > 0) & (depth_m > 0)
    z = np.where(valid, z, 0).astype(np.float32)
    lo, hi = valid_min_max(z, valid, 3)
    spread = np.where(valid, hi - lo, 0)
    out = z.copy()
    if flying_p > 0:
        edge = valid & (spread > flying_threshold_m)
        mix = edge & (rng.random((h, w), dtype=np.float32) < flying_p)
        other = np.where(hi - z > z - lo, hi, lo)
        a = rng.random((h, w), dtype=np.float32)
        out = np.where(mix, (1 - a) * z + a * other, z).astype(np.float32)
    if invalid_spread_m is not None:
        valid &= spread <= invalid_spread_m
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"{who}: rgb must be ({h}, {w}, 3) uint8 like depth_m, got {rgb.shape} {rgb.dtype}")
        valid &= cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) >= dark_threshold
    if noise_base_m > 0 or noise_per_m > 0:
        rx, ry = rays(K, (h, w))
        ray_norm = np.sqrt(rx * rx + ry * ry + 1.0)
        r = out * ray_norm
        sigma_r = noise_base_m + noise_per_m * np.maximum(r - noise_start_m, 0)
        out = out + rng.standard_normal((h, w), dtype=np.float32) * (sigma_r / ray_norm)
    valid &= out > 0
    return np.where(valid, out, 0).astype(depth_m.dtype)
