"""Per-instance measures of the gap report: viewing elevation, in-plane rotation of the
projected up axis, and the visible fraction of the projected 3D box."""
from __future__ import annotations

import cv2
import numpy as np

from nocsforge_core.geometry import box_corners

INSTANCE_KEYS = ("distance_m", "elevation_deg", "inplane_deg", "diagonal_m", "visible_fraction")


def elevation_deg(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(I,) viewing elevation, degrees: ``90 - angle(-t/|t|, R[:, 1])`` for R (I, 3, 3), t (I, 3)."""
    ray = t / np.linalg.norm(t, axis=1, keepdims=True)
    return np.degrees(np.arcsin(np.clip(-(ray * R[:, :, 1]).sum(1), -1.0, 1.0)))


def inplane_deg(R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(I,) angle of the projected up axis at the object centre, degrees in (-180, 180]: 0 =
    pointing up the image, 90 = pointing right (clockwise as displayed). Uses the Jacobian
    of the pinhole projection at t, so it is the direction of an infinitesimal up step."""
    up = R[:, :, 1]
    tz = t[:, 2]
    du = K[0, 0] * (up[:, 0] * tz - t[:, 0] * up[:, 2]) / tz**2
    dv = K[1, 1] * (up[:, 1] * tz - t[:, 1] * up[:, 2]) / tz**2
    return np.degrees(np.arctan2(du, -dv))


def box_visible_fraction(mask_pixels: int, R: np.ndarray, t: np.ndarray, s: float, nocs_extents: np.ndarray,
                         K: np.ndarray) -> float:
    """Visible mask pixels / area (px) of the convex hull of the projected 3D box (NaN when
    the box reaches behind the camera)."""
    corners = box_corners(s * np.asarray(nocs_extents)) @ np.asarray(R).T + t
    if np.any(corners[:, 2] <= 1e-6):
        return float("nan")
    uv = (corners @ K.T)[:, :2] / corners[:, 2:3]
    area = cv2.contourArea(cv2.convexHull(uv.astype(np.float32)))
    return float(mask_pixels / area) if area > 0 else float("nan")

