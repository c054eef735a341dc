"""Rendering a built-in background's scene: hits per pixel, albedo, Lambert + ambient +
Blinn-Phong shading with cast shadows, then the camera (exposure, colour cast, vignetting,
blur, grain, gamma)."""
from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from datagen.assets.procedural_backgrounds.raycast import (
    CLUTTER, FLOOR, CEILING, LEG, SIDE, TOP, WALL, Prim, column, hit_room, intersect, mat3, pixel_rays, rot_z, table_top_hit,
)
from datagen.assets.procedural_backgrounds.scene import Scene
from datagen.assets.procedural_backgrounds.textures import Noise, surface_albedo


def _corners(prim: Prim) -> np.ndarray:
    """(8, 3) world corners of a box around the primitive."""
    if prim.kind == "box":
        half = prim.size
    elif prim.kind == "cylinder":
        half = np.array([prim.size[0], prim.size[0], prim.size[1] / 2])
    else:
        half = np.full(3, prim.size[0])
    centre = prim.bound()[0]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    return centre + (signs * half) @ rot_z(prim.yaw).T.astype(np.float64)


def _pixels_of(prim: Prim, scene: Scene, K: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """Flat indices of the pixels whose rays can hit ``prim``: the bounding rectangle of its
    box's projection, the box first clipped to the near plane (a box partly behind the
    camera projects as the hull of its corners in front and its edges' near-plane points)."""
    near = 1e-3
    cam = (_corners(prim) - scene.C) @ scene.R  # (8, 3) camera frame
    front = cam[:, 2] > near
    if not front.any():
        return None
    pts = [cam[front]]
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1 and front[i] != front[j]:  # an edge crossing the plane
                a, b = cam[i], cam[j]
                pts.append((a + (near - a[2]) / (b[2] - a[2]) * (b - a))[None])
    cam = np.concatenate(pts)
    uv = cam[:, :2] / cam[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    lo = np.floor(np.clip(uv.min(0), -1, [width, height])).astype(int)
    hi = np.ceil(np.clip(uv.max(0), -1, [width, height])).astype(int) + 1
    u0, v0 = max(lo[0], 0), max(lo[1], 0)
    u1, v1 = min(hi[0], width), min(hi[1], height)
    if u0 >= u1 or v0 >= v1:
        return None
    return (np.arange(v0, v1)[:, None] * width + np.arange(u0, u1)[None, :]).ravel()


@functools.lru_cache(maxsize=4)
def _vignette_r2(width: int, height: int, cx: float, cy: float) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    return ((xx - cx) ** 2 + (yy - cy) ** 2) / np.float32((width / 2) ** 2 + (height / 2) ** 2)


_GAMMA_LUT = (np.linspace(0, 1, 4096, dtype=np.float32) ** np.float32(1 / 2.2)).astype(np.float32)


def render_scene(scene: Scene, K: np.ndarray, width: int, height: int, rng: np.random.Generator):
    """rgb (H, W, 3) uint8, clean depth (H, W) float32, camera-frame normals (H, W, 3),
    surface ids (H, W) uint8, and a mask of too-dark-for-IR pixels."""
    h, w = height, width
    C = column(scene.C)
    dirs = mat3(scene.R, pixel_rays(K, w, h))  # (3, N) world

    t, surf, nrm = hit_room(C, dirs, scene.room_lo, scene.room_hi)
    item = np.full(h * w, -1, np.int16)
    tab = scene.table
    t_top = table_top_hit(tab, scene.C, dirs)  # the camera is above it: the top is hit first
    top_hit = t_top < t
    t = np.where(top_hit, t_top, t)
    surf[top_hit] = TOP
    nrm = np.where(top_hit, np.array([[0.0], [0.0], [1.0]], np.float32), nrm)

    solids = [(tab, SIDE, -1)] + [(leg, LEG, -1) for leg in scene.legs]
    solids += [(p, CLUTTER, k) for k, p in enumerate(scene.clutter)]
    for prim, label, k in solids:
        sel = _pixels_of(prim, scene, K, w, h)
        if sel is None:
            continue
        if label == SIDE:  # the slab only where the top was missed: its edges
            sel = sel[~top_hit[sel]]
        ti, ni = intersect(prim, C, dirs[:, sel])
        closer = ti < t[sel]
        idx = sel[closer]
        t[idx] = ti[closer]
        nrm[:, idx] = ni[:, closer]
        surf[idx] = label
        item[idx] = k

    P = C + t * dirs  # (3, N) world hit points
    noise = Noise(rng)
    albedo = np.zeros((3, h * w), np.float32)
    gloss = np.zeros(h * w, np.float32)
    mats = scene.materials
    trot = rot_z(tab.yaw)
    for sid in (FLOOR, CEILING, WALL, TOP, SIDE, LEG):
        sel = np.flatnonzero(surf == sid)
        if sel.size == 0:
            continue
        p = P[:, sel]
        if sid in (FLOOR, CEILING):
            s, tt, mat = p[0], p[1], mats["floor" if sid == FLOOR else "ceiling"]
        elif sid == WALL:
            s, tt, mat = np.where(np.abs(nrm[0, sel]) > 0.5, p[1], p[0]), p[2], mats["wall"]
        elif sid in (TOP, SIDE):
            local = mat3(trot.T, p - column(tab.centre))  # table frame
            if sid == TOP:
                s, tt = local[0], local[1]
            else:
                along_y = np.abs(mat3(trot.T, nrm[:, sel])[0]) > 0.5
                s, tt = np.where(along_y, local[1], local[0]), local[2]
            mat = mats["table"]
        else:
            leg = scene.legs[0]
            albedo[:, sel] = leg.albedo[:, None] * (0.9 + 0.2 * noise(p[2] * 40.0, p[0] * 40.0))
            gloss[sel] = leg.gloss
            continue
        albedo[:, sel] = surface_albedo(mat, s, tt, noise)
        gloss[sel] = mat["gloss"]
    sel = np.flatnonzero(surf == CLUTTER)
    if sel.size:
        base = np.stack([p.albedo for p in scene.clutter], axis=1).astype(np.float32)[:, item[sel]]
        albedo[:, sel] = base * (0.85 + 0.3 * noise.fbm(P[0, sel] * 30.0, (P[1, sel] + P[2, sel]) * 30.0))
        gloss[sel] = np.array([p.gloss for p in scene.clutter], np.float32)[item[sel]]

    # shading: Lambert + ambient + Blinn-Phong, with cast shadows toward the light
    L = scene.light_dir.astype(np.float32)
    lit = np.ones(h * w, np.float32)
    top = np.flatnonzero(surf == TOP)
    top_x, top_y = P[0, top], P[1, top]
    for prim in scene.clutter:
        # shadow rays of table-top points, culled in the table plane: a ray from P toward
        # the light passes within r of the bound's centre c only if P lies within r / L_z of
        # c's projection along L onto the plane
        c, r = prim.bound()
        k = (c[2] - (tab.centre[2] + tab.size[2])) / L[2]
        cx, cy = c[0] - k * L[0], c[1] - k * L[1]
        near = top[(top_x - cx) ** 2 + (top_y - cy) ** 2 < (r / L[2]) ** 2]
        if near.size:
            origin = P[:, near] + np.float32(1e-4) * nrm[:, near]
            ts, _ = intersect(prim, origin, np.repeat(L[:, None], near.size, axis=1))
            lit[near[np.isfinite(ts)]] = 0
    floor = np.flatnonzero(surf == FLOOR)  # the table's shadow on the floor
    s_f = np.float32(tab.centre[2] - tab.size[2]) / L[2]  # floor z = 0 up to the underside
    qx = P[0, floor] + s_f * L[0] - np.float32(tab.centre[0])
    qy = P[1, floor] + s_f * L[1] - np.float32(tab.centre[1])
    ca, sa = math.cos(tab.yaw), math.sin(tab.yaw)
    under = (np.abs(ca * qx + sa * qy) <= tab.size[0]) & (np.abs(-sa * qx + ca * qy) <= tab.size[1])
    lit[floor[under]] = 0
    ndotl = np.maximum(L[0] * nrm[0] + L[1] * nrm[1] + L[2] * nrm[2], 0) * lit
    view = -dirs / np.sqrt((dirs * dirs).sum(0))
    half = view + L[:, None]
    half /= np.sqrt((half * half).sum(0))
    spec = gloss * np.maximum((nrm * half).sum(0), 0) ** 40 * lit
    lc = np.asarray(scene.light["colour"], np.float32)
    amb, inten = np.float32(scene.light["ambient"]), np.float32(scene.light["intensity"])
    shade = amb + inten * ndotl
    lin = np.stack([albedo[c] * shade * lc[c] + inten * spec * lc[c] for c in range(3)])

    # camera: auto exposure, colour cast, vignetting, blur, noise, gamma (a 12-bit table)
    img = lin.reshape(3, h, w)
    gain = (rng.uniform(0.16, 0.26) / max(float(img.mean()), 1e-4)) * (1.0 + rng.uniform(-0.06, 0.06, 3))
    vignette = 1.0 - np.float32(rng.uniform(0.1, 0.35)) * _vignette_r2(w, h, float(K[0, 2]), float(K[1, 2]))
    blur = rng.uniform(0.4, 0.9)
    # sensor grain: uniform with std 0.004-0.015 (uniforms are 4x cheaper than normals)
    grain = (rng.random((h, w), dtype=np.float32) - np.float32(0.5)) * np.float32(rng.uniform(0.004, 0.015) * 12**0.5)
    rgb = np.empty((h, w, 3), np.uint8)
    for c in range(3):
        plane = cv2.GaussianBlur(img[c] * (np.float32(gain[c]) * vignette), (0, 0), blur)
        plane = _GAMMA_LUT[(np.clip(plane, 0, 1) * 4095).astype(np.int16)] + grain
        rgb[..., c] = np.clip(plane * 255 + 0.5, 0, 255).astype(np.uint8)

    depth = t.reshape(h, w)
    normals_cam = np.moveaxis(mat3(scene.R.T, nrm).reshape(3, h, w), 0, -1)
    dark = (0.2126 * albedo[0] + 0.7152 * albedo[1] + 0.0722 * albedo[2]).reshape(h, w) < 0.01
    return rgb, depth, normals_cam, surf.reshape(h, w), dark
