"""Depth-sensor models: turn clean (rendered) depth into sensor-like depth.

Every model is a pure function ``(depth_m, [K,] [rng,] **params) -> depth_m`` on one
``(H, W)`` depth image in metres along the optical axis (z of the OpenCV camera frame),
0 = no measurement. Outputs keep the input's shape and floating dtype. No model turns an
invalid (0) pixel valid: flying pixels are mixes of two *measured* surfaces, so they appear
only on pixels that had depth. Randomness comes only from the ``rng`` argument.

Models (see /work/shared/reference/sensor-noise.md):
- generic: :func:`gaussian_noise`, :func:`multiplicative_noise`, :func:`quantize`,
  :func:`random_dropout`, :func:`edge_dropout`;
- :func:`structured_light` (Kinect v1 class): the simkinect pipeline of Handa et al.,
  "Understanding Real World Indoor Scenes With Synthetic Data" (CVPR 2016), with the axial
  noise model of Nguyen, Izadi and Lovell, "Modeling Kinect Sensor Noise for Improved 3D
  Reconstruction and Tracking" (3DIMPVT 2012), and :func:`projector_shadow`;
- :func:`tof` (Kinect Azure class), after BlenderProc's ``add_kinect_azure_noise``
  (Denninger et al., 2019/2023) and the noise figures of Tölgyessy et al. (Sensors 2021).

:data:`DEPTH_MODELS` names them; :func:`apply_depth_model` calls one by name with validated
parameters.
"""
from __future__ import annotations

import functools
import inspect
import math
from typing import Callable

import cv2
import numpy as np

# --------------------------------------------------------------------------- checks


def _check_depth(depth_m: np.ndarray, who: str) -> np.ndarray:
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


def _check_K(K: np.ndarray, who: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{who}: K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    return K


def _check_rng(rng: np.random.Generator, who: str) -> None:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"{who}: rng must be a numpy.random.Generator (np.random.default_rng(seed)), got {type(rng).__name__}")


def _check_range(value: float, name: str, who: str, lo: float = 0.0, hi: float = math.inf) -> float:
    value = float(value)
    if not (lo <= value <= hi) or math.isnan(value):
        raise ValueError(f"{who}: {name} must lie in [{lo}, {hi}], got {value}")
    return value


def _rays(K: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Per-column x/z ``(1, W)`` and per-row y/z ``(H, 1)`` of the pixel rays (z = 1)."""
    h, w = shape
    rx = ((np.arange(w, dtype=np.float32) - K[0, 2]) / K[0, 0])[None, :]
    ry = ((np.arange(h, dtype=np.float32) - K[1, 2]) / K[1, 1])[:, None]
    return rx.astype(np.float32), ry.astype(np.float32)


def _valid_min_max(depth: np.ndarray, valid: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of the valid depths in each ``size x size`` window (invalid ignored)."""
    kernel = np.ones((size, size), np.uint8)
    big = np.where(valid, depth, np.float32(1e9)).astype(np.float32)
    lo = cv2.erode(big, kernel, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    return lo, hi


def _pixel_offsets(rng: np.random.Generator, sigma_px: float, shape: tuple[int, int]) -> np.ndarray:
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


def _shift_pixels(sigma_px: float, rng: np.random.Generator, *images: np.ndarray) -> list[np.ndarray]:
    """Lateral noise: each pixel takes the value of the pixel nearest to its position moved by
    N(0, sigma_px) in x and y (clamped to the image); all ``images`` (H, W) move alike.

    Nearest, not bilinear as in simkinect / BlenderProc: bilinear sampling averages a measured
    depth with an invalid 0 and invents depths that no surface has.
    """
    h, w = images[0].shape
    cols = np.clip(_pixel_offsets(rng, sigma_px, (h, w)) + np.arange(w, dtype=np.int32)[None, :], 0, w - 1)
    rows = np.clip(_pixel_offsets(rng, sigma_px, (h, w)) + np.arange(h, dtype=np.int32)[:, None], 0, h - 1)
    flat = rows * w + cols
    return [img.ravel()[flat] for img in images]


# --------------------------------------------------------------------------- generic models


def gaussian_noise(depth_m: np.ndarray, rng: np.random.Generator, sigma_m: float = 0.002) -> np.ndarray:
    """Add N(0, sigma_m) metres to every valid pixel. depth_m: (H, W). A pixel pushed to
    <= 0 becomes invalid (a sensor reports nothing there, never a negative depth)."""
    _check_depth(depth_m, "gaussian_noise")
    _check_rng(rng, "gaussian_noise")
    sigma_m = _check_range(sigma_m, "sigma_m", "gaussian_noise")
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
    _check_depth(depth_m, "multiplicative_noise")
    _check_rng(rng, "multiplicative_noise")
    sigma = _check_range(sigma, "sigma", "multiplicative_noise")
    if sigma == 0:
        return depth_m.copy()
    shape = depth_m.shape if per_pixel else ()
    factor = np.maximum(1.0 + sigma * rng.standard_normal(shape), 0.05)
    return (depth_m * factor).astype(depth_m.dtype, copy=False)


def quantize(depth_m: np.ndarray, unit_m: float = 0.001) -> np.ndarray:
    """Round depth to multiples of the sensor's depth unit (1 mm = a uint16 mm PNG).
    Valid pixels that round to 0 become invalid. ``unit_m = 0``: identity."""
    _check_depth(depth_m, "quantize")
    unit_m = _check_range(unit_m, "unit_m", "quantize")
    if unit_m == 0:
        return depth_m.copy()
    out = np.round(depth_m.astype(np.float64) / unit_m) * unit_m
    return out.astype(depth_m.dtype)


def random_dropout(depth_m: np.ndarray, rng: np.random.Generator, p: float = 0.01) -> np.ndarray:
    """Invalidate each pixel independently with probability ``p``."""
    _check_depth(depth_m, "random_dropout")
    _check_rng(rng, "random_dropout")
    p = _check_range(p, "p", "random_dropout", 0.0, 1.0)
    out = depth_m.copy()
    if p > 0:
        out[rng.random(depth_m.shape, dtype=np.float32) < p] = 0
    return out


def edge_dropout(
    depth_m: np.ndarray, rng: np.random.Generator, grad_threshold_m: float = 0.03, p: float = 0.8, width_px: int = 1
) -> np.ndarray:
    """Invalidate, with probability ``p`` each, the pixels within ``width_px`` of a depth
    discontinuity: where the valid depths in the ``(2 width_px + 1)^2`` window around the
    pixel spread by more than ``grad_threshold_m``. Borders of holes are not edges."""
    _check_depth(depth_m, "edge_dropout")
    _check_rng(rng, "edge_dropout")
    grad_threshold_m = _check_range(grad_threshold_m, "grad_threshold_m", "edge_dropout")
    p = _check_range(p, "p", "edge_dropout", 0.0, 1.0)
    if int(width_px) != width_px or width_px < 1:
        raise ValueError(f"edge_dropout: width_px must be an integer >= 1, got {width_px}")
    out = depth_m.copy()
    if p == 0:
        return out
    valid = depth_m > 0
    lo, hi = _valid_min_max(depth_m, valid, 2 * int(width_px) + 1)
    edge = valid & (hi - lo > grad_threshold_m)
    out[edge & (rng.random(depth_m.shape, dtype=np.float32) < p)] = 0
    return out


# --------------------------------------------------------------------------- structured light


def nguyen_axial_sigma_m(z_m: np.ndarray, theta_rad: np.ndarray | float = 0.0) -> np.ndarray:
    """Kinect v1 axial noise std (m) at depth ``z_m`` (m) and angle ``theta_rad`` between the
    surface normal and the camera ray (Nguyen, Izadi, Lovell 2012, eq. for 10-60 deg):
    ``0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2``.
    theta is clipped to 80 degrees, where the angle term (which diverges at 90) is ~6 mm."""
    z = np.asarray(z_m)
    dt = z.dtype if np.issubdtype(z.dtype, np.floating) else np.float64
    z = z.astype(dt, copy=False)
    theta = np.minimum(np.abs(np.asarray(theta_rad, dtype=dt)), dt.type(math.radians(80.0)))
    ratio = theta / (dt.type(math.pi / 2) - theta)
    angle_term = dt.type(0.0001) * ratio * ratio / np.sqrt(np.maximum(z, dt.type(1e-6)))
    dz = z - dt.type(0.4)
    return dt.type(0.0012) + dt.type(0.0019) * dz * dz + angle_term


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
    rx, ry = _rays(K, z.shape)
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    nx, ny = fx * zu, fy * zv
    nz = -(nx * rx + ny * ry + z)
    return nx, ny, nz, rx, ry


def normals_from_depth(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame unit normals ``(H, W, 3)`` facing the camera, from depth ``(H, W)`` metres.
    Invalid pixels get (0, 0, -1)."""
    _check_depth(depth_m, "normals_from_depth")
    K = _check_K(K, "normals_from_depth")
    z = depth_m.astype(np.float32)
    nx, ny, nz, _, _ = _unnormalised_normals(z, K)
    n = np.stack([nx, ny, nz], axis=-1)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(norm, np.float32(1e-12))
    n[z <= 0] = (0.0, 0.0, -1.0)
    return n


def _ray_angle(z: np.ndarray, K: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """Angle (rad, (H, W) float32) between the surface normal and the pixel ray."""
    if normals is None:
        nx, ny, nz, rx, ry = _unnormalised_normals(z, K)
        ray_norm = np.sqrt(rx * rx + ry * ry + 1)
        cos_t = z / (np.sqrt(nx * nx + ny * ny + nz * nz) * ray_norm + np.float32(1e-12))
    else:
        rx, ry = _rays(K, z.shape)
        ray_norm = np.sqrt(rx * rx + ry * ry + 1)
        cos_t = np.abs(normals[..., 0] * rx + normals[..., 1] * ry + normals[..., 2]) / ray_norm
    return np.arccos(np.clip(cos_t, 0, 1)).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _dot_pattern(h: int, w: int, window: int):
    """A fixed pseudo-random IR dot pattern and its per-dot window neighbourhoods.

    The real pattern (simkinect ships a 640x480 PNG of it) is fixed hardware, so ours is
    fixed too: one dot per 3x3 cell at a jittered position, from a constant seed (not the
    caller's rng). Returns the dots' flat pixel indices (N,), neighbour dot indices (N, M)
    within the ``window`` square (-1 = none, the dot itself included), their simkinect
    weights ``1 / (1.2 r)^2`` (1 at r = 0), the per-dot count threshold (N,), and per-pixel
    candidate dots within the fill radius sorted by distance (C, H, W) (-1 = none).
    """
    gen = np.random.Generator(np.random.PCG64(np.random.SeedSequence(0x5EED_D075)))
    rows0, cols0 = np.meshgrid(np.arange(0, h, 3), np.arange(0, w, 3), indexing="ij")
    jitter = gen.integers(0, 3, size=(2,) + rows0.shape)
    rows = np.minimum(rows0 + jitter[0], h - 1).ravel()
    cols = np.minimum(cols0 + jitter[1], w - 1).ravel()
    order = np.lexsort((cols, rows))  # raster order, as simkinect visits dots
    rows, cols = rows[order], cols[order]
    index = np.full((h, w), -1, np.int64)
    index[rows, cols] = np.arange(len(rows))

    half = window // 2
    offsets = [(dy, dx) for dy in range(-half, half + 1) for dx in range(-half, half + 1)]
    nb = np.full((len(rows), len(offsets)), -1, np.int64)
    wt = np.zeros((len(rows), len(offsets)), np.float32)
    for k, (dy, dx) in enumerate(offsets):
        r, c = rows + dy, cols + dx
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        nb[inside, k] = index[r[inside], c[inside]]
        r2 = dy * dy + dx * dx
        wt[:, k] = 1.0 if r2 == 0 else 1.0 / (r2 * 1.2**2)
    present = nb >= 0
    n_thresh = present.sum(1) / 1.2  # simkinect: more than 1/1.2 of the window's dots
    keep = np.argsort(~present, axis=1, kind="stable")[:, : present.sum(1).max()]
    nb = np.take_along_axis(nb, keep, 1)
    wt = np.take_along_axis(wt, keep, 1)

    # Fill candidates: simkinect copies a dot's value to pixels within radius 3 (r^2 <= 9),
    # the nearest dot winning (the first in raster order on ties).
    radius = max(1, window // 3)
    cand_offsets = sorted(
        ((dy * dy + dx * dx, dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)
         if dy * dy + dx * dx <= radius * radius),
        key=lambda o: (o[0], o[1], o[2]),  # nearer first; then the dot earlier in raster order
    )
    yy, xx = np.mgrid[0:h, 0:w]
    slots = []
    for _, dy, dx in cand_offsets:
        r, c = yy + dy, xx + dx
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        layer = np.full((h, w), -1, np.int32)
        layer[inside] = index[r[inside], c[inside]]
        slots.append(layer)
    # Compact to the few layers a pixel actually uses: per pixel, its dots in distance order.
    stack = np.stack(slots)  # (O, H, W)
    present = stack >= 0
    n_cand = int(present.sum(0).max())
    keep = np.argsort(~present, axis=0, kind="stable")[:n_cand]
    cand_layers = np.take_along_axis(stack, keep, 0)
    return rows * w + cols, nb.astype(np.int32), wt, n_thresh, cand_layers


def structured_light(
    depth_m: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    baseline_m: float = 0.075,
    focal_px: float | None = None,
    disparity_step_px: float = 1 / 8,
    window: int = 9,
    shift_sigma_px: float = 0.5,
    normals: np.ndarray | None = None,
    shadow: bool = True,
) -> np.ndarray:
    """Kinect-v1-class structured-light depth (simkinect pipeline + Nguyen axial noise).

    depth_m: (H, W) clean depth, metres. K: (3, 3). normals: optional (H, W, 3) camera-frame
    unit normals (from the renderer; their sign does not matter); estimated from depth when
    None. shift_sigma_px: lateral noise. shadow: apply :func:`projector_shadow` first.

    Steps (Handa et al. 2016, simkinect):
    1. projector shadow (``shadow=True``): pixels the projector, ``baseline_m`` to the
       camera's +x, cannot see get no depth (:func:`projector_shadow`);
    2. lateral noise: each pixel samples the depth at a N(0, shift_sigma_px) offset;
    3. disparity ``d = f b / z`` (f = ``focal_px`` or K[0, 0]);
    4. axial noise in disparity space, then quantisation to ``disparity_step_px``. The noise
       std is chosen so that noise plus quantisation together have Nguyen et al.'s axial
       std ``sigma_z(z, theta)`` (:func:`nguyen_axial_sigma_m`):
       ``sigma_d^2 = (f b sigma_z / z^2)^2 - step^2 / 12``;
    5. simkinect's 9x9 dot-window test: a dot keeps its disparity only when more than
       1/1.2 of the dots in its window are valid and agree with the window's mean disparity
       (``|d - mean| / (1.2 r)^2 < 0.1`` px); every pixel then takes the value of the nearest
       kept dot within radius ``window // 3`` (3 px for 9; blocky lateral resolution, holes
       at edges and grazing angles). The dot pattern is fixed (one dot per 3x3 cell);
    6. back to depth ``z = f b / d``: outputs lie exactly on the set ``f b / (k step)``.

    Deliberate differences from simkinect's published code: its bilinear shift mixes depth
    with invalid zeros (phantom depths); it uses f = 480 px for disparity but then re-applies
    a second quantisation ``35130 / round(35130 / round(100 z) + N(0,1)/6 + 0.5) / 100``
    whose constant is 8 f b for the Kinect's own f ~ 585 px (two focal lengths in one model),
    after rounding depth to whole centimetres, and the ``+ 0.5`` inside the round biases
    depth toward the camera by half a step. Here there is one quantisation, at the caller's
    focal length, and the noise follows Nguyen et al.
    """
    who = "structured_light"
    _check_depth(depth_m, who)
    K = _check_K(K, who)
    _check_rng(rng, who)
    baseline_m = _check_range(baseline_m, "baseline_m", who, 1e-6)
    f = float(K[0, 0]) if focal_px is None else _check_range(focal_px, "focal_px", who, 1e-6)
    step = _check_range(disparity_step_px, "disparity_step_px", who, 1e-6)
    shift_sigma_px = _check_range(shift_sigma_px, "shift_sigma_px", who)
    if int(window) != window or window < 3 or window % 2 == 0:
        raise ValueError(f"{who}: window must be an odd integer >= 3, got {window}")
    window = int(window)
    h, w = depth_m.shape
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float32)
        if normals.shape != (h, w, 3):
            raise ValueError(f"{who}: normals must have shape {(h, w, 3)} like depth_m, got {normals.shape}")
    fb = np.float32(f * baseline_m)

    clean = depth_m.astype(np.float32)
    theta = _ray_angle(clean, K, normals)
    if shadow:
        clean = projector_shadow(clean, K, baseline_m=baseline_m, direction=+1)
    if shift_sigma_px > 0:
        z, theta = _shift_pixels(shift_sigma_px, rng, clean, theta)
        z, theta = z.reshape(h, w), theta.reshape(h, w)
    else:
        z = clean
    valid = z > 0
    z_safe = np.where(valid, z, np.float32(1))
    disp = fb / z_safe
    sigma_d = fb * nguyen_axial_sigma_m(z_safe, theta) / (z_safe * z_safe)
    noise_sd = np.sqrt(np.maximum(sigma_d * sigma_d - np.float32(step * step / 12.0), 0))
    disp += rng.standard_normal((h, w), dtype=np.float32) * noise_sd
    k = np.round(disp * np.float32(1 / step))
    valid &= k >= 1
    dq = k * np.float32(step)

    # 5. dot-window test (simkinect filterDisp, vectorised over dots)
    flat_dots, nb, wt, n_thresh, cand = _dot_pattern(h, w, window)
    win = (window, window)
    dq_valid = np.where(valid, dq, np.float32(0))
    dsum = cv2.boxFilter(dq_valid, -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
    vcnt = cv2.boxFilter(valid.view(np.uint8).astype(np.float32), -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
    mean = dsum.ravel()[flat_dots] / np.maximum(vcnt.ravel()[flat_dots], np.float32(1))
    dot_valid = np.append(valid.ravel()[flat_dots], False)  # index -1 (no dot) -> False
    dot_disp = np.append(dq_valid.ravel()[flat_dots], np.float32(0))
    nb_valid = dot_valid[nb]
    agree = nb_valid & (np.abs(dot_disp[nb] - mean[:, None]) * wt < np.float32(0.1))
    keep = (
        dot_valid[:-1]
        & (np.count_nonzero(nb_valid, axis=1) > n_thresh)
        & (np.count_nonzero(agree, axis=1) > n_thresh)
    )

    # nearest kept dot within the fill radius: the nearest dot first, the next ones only
    # for the few pixels whose nearer dots were all dropped
    keep_ext = np.append(keep, False)
    first = cand[0].ravel()
    out_disp = np.where(keep_ext[first], dot_disp[first], 0).astype(np.float32)
    todo = np.flatnonzero(~keep_ext[first])
    for layer in cand[1:]:
        if todo.size == 0:
            break
        dots = layer.ravel()[todo]
        hit = keep_ext[dots]
        out_disp[todo[hit]] = dot_disp[dots[hit]]
        todo = todo[~hit]
    out_disp = out_disp.reshape(h, w)
    out = np.zeros((h, w), np.float32)
    good = (out_disp > 0) & (depth_m > 0)
    out[good] = np.float32(fb) / out_disp[good]
    return out.astype(depth_m.dtype, copy=False)


def projector_shadow(depth_m: np.ndarray, K: np.ndarray, baseline_m: float = 0.075, direction: int = +1) -> np.ndarray:
    """Remove the pixels that a projector displaced by ``direction * baseline_m`` along the
    camera x axis cannot see (structured-light shadows).

    A camera pixel u (depth z) lies on projector column ``u_p = u - direction f b / z``. Along
    a row the projector sees a point only when no point to its far side (larger u for
    direction +1) maps to a smaller-or-equal ``u_p`` (a suffix minimum, numpy
    ``minimum.accumulate``). A front surface at z_f over a back surface at z_b shadows
    ``f b (1/z_f - 1/z_b)`` px of the back surface, on the side away from the projector
    (left of objects for direction +1). Invalid pixels cast no shadow.
    """
    who = "projector_shadow"
    _check_depth(depth_m, who)
    K = _check_K(K, who)
    baseline_m = _check_range(baseline_m, "baseline_m", who)
    if direction not in (1, -1):
        raise ValueError(f"{who}: direction must be +1 (projector at +x) or -1 (at -x), got {direction}")
    out = depth_m.copy()
    if baseline_m == 0 or depth_m.size == 0:
        return out
    z = depth_m if direction == 1 else depth_m[:, ::-1]
    valid = z > 0
    fb = float(K[0, 0]) * baseline_m
    u = np.arange(z.shape[1], dtype=np.float32)[None, :]
    # float32 keys are exact to ~1e-4 px here; the 1e-3 px margin keeps a surface that the
    # projector sees from the front from shadowing itself
    key = np.where(valid, u - np.float32(fb) / np.where(valid, z, np.float32(1)).astype(np.float32), np.float32(np.inf))
    suffix_min = np.minimum.accumulate(key[:, ::-1], axis=1)[:, ::-1]
    farther = np.full_like(key, np.inf)
    farther[:, :-1] = suffix_min[:, 1:]  # min over strictly larger u
    shadowed = valid & (farther <= key - np.float32(1e-3))
    if direction == -1:
        shadowed = shadowed[:, ::-1]
    out[shadowed] = 0
    return out


# --------------------------------------------------------------------------- time of flight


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
    _check_depth(depth_m, who)
    K = _check_K(K, who)
    _check_rng(rng, who)
    shift_sigma_px = _check_range(shift_sigma_px, "shift_sigma_px", who)
    noise_base_m = _check_range(noise_base_m, "noise_base_m", who)
    noise_per_m = _check_range(noise_per_m, "noise_per_m", who)
    noise_start_m = _check_range(noise_start_m, "noise_start_m", who)
    flying_threshold_m = _check_range(flying_threshold_m, "flying_threshold_m", who)
    flying_p = _check_range(flying_p, "flying_p", who, 0.0, 1.0)
    if invalid_spread_m is not None:
        invalid_spread_m = _check_range(invalid_spread_m, "invalid_spread_m", who)
    h, w = depth_m.shape

    z = depth_m.astype(np.float32)
    if shift_sigma_px > 0:
        z = _shift_pixels(shift_sigma_px, rng, z)[0].reshape(h, w)
    valid = (z > 0) & (depth_m > 0)
    z = np.where(valid, z, 0).astype(np.float32)
    lo, hi = _valid_min_max(z, valid, 3)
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
        rx, ry = _rays(K, (h, w))
        ray_norm = np.sqrt(rx * rx + ry * ry + 1.0)
        r = out * ray_norm
        sigma_r = noise_base_m + noise_per_m * np.maximum(r - noise_start_m, 0)
        out = out + rng.standard_normal((h, w), dtype=np.float32) * (sigma_r / ray_norm)
    valid &= out > 0
    return np.where(valid, out, 0).astype(depth_m.dtype)


# --------------------------------------------------------------------------- registry

DEPTH_MODELS: dict[str, Callable[..., np.ndarray]] = {
    "gaussian": gaussian_noise,
    "multiplicative": multiplicative_noise,
    "quantize": quantize,
    "dropout": random_dropout,
    "structured_light": structured_light,
    "tof": tof,
    "edge_dropout": edge_dropout,
    "projector_shadow": projector_shadow,
}

_POSITIONAL = ("depth_m", "K", "rng")


def model_params(name: str) -> dict[str, object]:
    """The tunable parameters of a model and their defaults."""
    fn = _lookup(name)
    return {
        p.name: p.default for p in inspect.signature(fn).parameters.values() if p.name not in _POSITIONAL
    }


def _lookup(name: str) -> Callable[..., np.ndarray]:
    try:
        return DEPTH_MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown depth model {name!r}; expected one of {sorted(DEPTH_MODELS)}") from None


def apply_depth_model(
    name: str, depth_m: np.ndarray, K: np.ndarray, rng: np.random.Generator, **params
) -> np.ndarray:
    """Apply the model ``name`` of :data:`DEPTH_MODELS` with ``params``; K and rng are passed
    to the models that take them. Unknown names or parameters raise ValueError listing the
    allowed ones."""
    fn = _lookup(name)
    allowed = model_params(name)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"depth model {name!r}: unknown parameter(s) {unknown}; allowed: {sorted(allowed)}")
    takes = inspect.signature(fn).parameters
    args = {"K": K} if "K" in takes else {}
    if "rng" in takes:
        args["rng"] = rng
    return fn(depth_m, **args, **params)
