"""Kinect-v1-class structured-light depth: the simkinect pipeline of Handa et al.,
"Understanding Real World Indoor Scenes With Synthetic Data" (CVPR 2016), with the axial noise
model of Nguyen, Izadi and Lovell, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction
and Tracking" (3DIMPVT 2012), and the projector shadow of a structured-light sensor."""
from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from augment.checks import check_rng
from augment.depth.pixels import check_depth, check_K, check_range, shift_pixels
from augment.depth.normals import ray_angle
from nocsforge_core.seeds import make_rng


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
    gen = make_rng(0x5EED_D075)  # a fixed pattern: the same dots for every frame and run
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
    noise_scale: float = 1.0,
) -> np.ndarray:
    """Kinect-v1-class structured-light depth (simkinect pipeline + Nguyen axial noise).

    depth_m: (H, W) clean depth, metres. K: (3, 3). normals: optional (H, W, 3) camera-frame
    unit normals (from the renderer; their sign does not matter); estimated from depth when
    None. shift_sigma_px: lateral noise. shadow: apply :func:`projector_shadow` first.
    noise_scale: factor on Nguyen et al.'s axial std (1 = their Kinect v1; a fitted sensor
    may be noisier or cleaner).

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
    check_depth(depth_m, who)
    K = check_K(K, who)
    check_rng(rng, who)
    baseline_m = check_range(baseline_m, "baseline_m", who, 1e-6)
    f = float(K[0, 0]) if focal_px is None else check_range(focal_px, "focal_px", who, 1e-6)
    step = check_range(disparity_step_px, "disparity_step_px", who, 1e-6)
    shift_sigma_px = check_range(shift_sigma_px, "shift_sigma_px", who)
    noise_scale = check_range(noise_scale, "noise_scale", who)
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
    theta = ray_angle(clean, K, normals)
    if shadow:
        clean = projector_shadow(clean, K, baseline_m=baseline_m, direction=+1)
    if shift_sigma_px > 0:
        z, theta = shift_pixels(shift_sigma_px, rng, clean, theta)
        z, theta = z.reshape(h, w), theta.reshape(h, w)
    else:
        z = clean
    valid = z > 0
    z_safe = np.where(valid, z, np.float32(1))
    disp = fb / z_safe
    sigma_d = fb * nguyen_axial_sigma_m(z_safe, theta) / (z_safe * z_safe)
    if noise_scale != 1.0:  # skipped at 1 so that default outputs keep their exact bytes
        sigma_d = sigma_d * np.float32(noise_scale)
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
    check_depth(depth_m, who)
    K = check_K(K, who)
    baseline_m = check_range(baseline_m, "baseline_m", who)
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
