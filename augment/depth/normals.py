"""Surface normals from a depth image, and their angle to the pixel rays."""
from __future__ import annotations

import numpy as np

from augment.depth.pixels import check_depth, check_K, rays


def _depth_gradients(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dz/du, dz/dv ``(H, W)`` float32 per pixel, each the one-sided difference with the
    smaller step (so a pixel on a discontinuity gets the slope of its own surface); 0 where no
    neighbour along that axis is valid."""
    # invalid pixels and the outside are NaN, so any difference touching them is NaN
    zn = np.full((z.shape[0] + 2, z.shape[1] + 2), np.nan, np.float32)
    zn[1:-1, 1:-1] = np.where(z > 0, z, np.float32(np.nan))
    grads = []
    for diff in (zn[1:-1, 1:] - zn[1:-1, :-1], (zn[1:, 1:-1] - zn[:-1, 1:-1]).T):
        # diff[:, i] = z[i] - z[i - 1]: pixel i's backward step is diff[:, i], forward diff[:, i + 1]
        step = np.abs(diff)
        bwd, fwd = diff[:, :-1], diff[:, 1:]
        take_fwd = (step[:, 1:] <= step[:, :-1]) | np.isnan(bwd)
        grads.append(np.nan_to_num(np.where(take_fwd, fwd, bwd), copy=False, nan=0.0))
    return grads[0], np.ascontiguousarray(grads[1].T)


def _unnormalised_normals(z: np.ndarray, K: np.ndarray):
    """Normal components ``(nx, ny, nz)`` (H, W) of the surface ``X = z K^-1 [u, v, 1]``.

    With r = K^-1 [u, v, 1]: dX/du x dX/dv is proportional to
    ``(fx z_u, fy z_v, -(fx r_x z_u + fy r_y z_v + z))``, which faces the camera
    (n . X = -z^2 < 0) and gives ``cos(angle to the ray) = z / (|n| |r|)``.
    """
    zu, zv = _depth_gradients(z)
    rx, ry = rays(K, z.shape)
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    nx, ny = fx * zu, fy * zv
    nz = -(nx * rx + ny * ry + z)
    return nx, ny, nz, rx, ry


def normals_from_depth(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame unit normals ``(H, W, 3)`` facing the camera, from depth ``(H, W)`` metres.
    Invalid pixels get (0, 0, -1)."""
    check_depth(depth_m, "normals_from_depth")
    K = check_K(K, "normals_from_depth")
    z = depth_m.astype(np.float32)
    nx, ny, nz, _, _ = _unnormalised_normals(z, K)
    n = np.stack([nx, ny, nz], axis=-1)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(norm, np.float32(1e-12))
    n[z <= 0] = (0.0, 0.0, -1.0)
    return n


def ray_angle(z: np.ndarray, K: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """Angle (rad, (H, W) float32) between the surface normal and the pixel ray."""
    if normals is None:
        nx, ny, nz, rx, ry = _unnormalised_normals(z, K)
        ray_norm = np.sqrt(rx * rx + ry * ry + 1)
        cos_t = z / (np.sqrt(nx * nx + ny * ny + nz * nz) * ray_norm + np.float32(1e-12))
    else:
        rx, ry = rays(K, z.shape)
        ray_norm = np.sqrt(rx * rx + ry * ry + 1)
        cos_t = np.abs(normals[..., 0] * rx + normals[..., 1] * ry + normals[..., 2]) / ray_norm
    return np.arccos(np.clip(cos_t, 0, 1)).astype(np.float32)
