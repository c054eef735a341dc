"""Frame conventions and small geometry shared by datagen, augment and training.

Frames:
- camera: OpenCV (x right, y down, z forward), metres.
- NOCS / object: ShapeNet alignment (+y up, front -z), tight box centred at the origin,
  unit space diagonal, so coordinates lie in [-0.5, 0.5].
- A pose maps NOCS to camera: ``X_cam = s * R @ X_nocs + t`` with ``s`` the metric box
  diagonal (m); the 4x4 ``RT`` of the NOCS files folds ``s`` into the 3x3 block.
"""
from __future__ import annotations

import numpy as np

# OpenCV camera frame -> OpenGL camera frame (pyrender looks down -z, y up).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def make_RT(R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """4x4 similarity ``[[s R, t], [0, 1]]`` mapping NOCS to camera (NOCS ``gt_RTs``)."""
    RT = np.eye(4)
    RT[:3, :3] = s * np.asarray(R, dtype=np.float64)
    RT[:3, 3] = t
    return RT


def split_RT(RT: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Inverse of :func:`make_RT`: ``(R, t, s)`` with ``s = cbrt(det(sR))``."""
    sR = np.asarray(RT, dtype=np.float64)[:3, :3]
    s = float(np.cbrt(np.linalg.det(sR)))
    return sR / s, np.asarray(RT[:3, 3], dtype=np.float64), s


def back_project(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of pixels with depth.

    depth_m: (H, W) metres, 0 = no measurement. mask: optional (H, W) bool.
    Returns ``points (M, 3)`` in the OpenCV camera frame and ``(rows, cols)`` index arrays
    stacked as ``(M, 2)`` int, in row-major pixel order.
    """
    valid = depth_m > 0
    if mask is not None:
        valid &= mask
    rows, cols = np.nonzero(valid)
    z = depth_m[rows, cols].astype(np.float64)
    x = (cols - K[0, 2]) * z / K[0, 0]
    y = (rows - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1), np.stack([rows, cols], axis=1)


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``(N, 2)`` as (u=col, v=row) of camera-frame points ``(N, 3)``."""
    p = np.asarray(points_cam, dtype=np.float64)
    uv = (K @ p.T).T
    return uv[:, :2] / uv[:, 2:3]


def box_corners(extents: np.ndarray) -> np.ndarray:
    """The 8 corners ``(8, 3)`` of the axis-aligned box of ``extents`` centred at the origin."""
    e = np.asarray(extents, dtype=np.float64) / 2.0
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=np.float64)
    return signs * e


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to ``(N, 3)`` points."""
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``target ~ s R source + t`` (Umeyama, TPAMI 1991).

    source, target: (N, 3). Returns ``(s, R, t)``. The reflection case is fixed by flipping
    the last singular direction, as in the NOCS and SPD evaluation code.
    """
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3 or len(x) < 3:
        raise ValueError(f"umeyama needs two (N>=3, 3) arrays of one shape, got {x.shape} and {y.shape}")
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    sigma = yc.T @ xc / len(x)
    U, D, Vt = np.linalg.svd(sigma)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[-1] = -1.0
    R = U @ np.diag(S) @ Vt
    var_x = (xc**2).sum() / len(x)
    s = float((D * S).sum() / var_x) if var_x > 0 else 1.0
    t = my - s * R @ mx
    return s, R, t


def rotation_y(angle: float) -> np.ndarray:
    """Rotation about +y by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def look_at_rotation(forward: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """Rotation whose columns are the camera axes (OpenCV: x right, y down, z = forward)
    expressed in world coordinates, for a camera looking along ``forward``."""
    z = np.asarray(forward, dtype=np.float64)
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_hint, dtype=np.float64))  # x = y cross z with y ~ -up
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("forward is parallel to up_hint")
    x /= n
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)
