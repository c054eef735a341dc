"""Built-in RGB-D backgrounds: procedural table-top rooms, ray cast analytically in numpy.

CAMERA25 (Wang et al., CVPR 2019) composes rendered objects over real table-top RGB-D
views; these stand in for them when no recordings are at hand. Each scene is a room (floor,
walls, ceiling) with a table (a slab on four legs) and a few clutter primitives (boxes,
cylinders, spheres) standing on it, seen by a camera 0.4-1.5 m from a point of the table top,
looking down 20-80 degrees with a few degrees of roll. Surfaces get procedural textures
(wood grain, planks, tablecloth, marble, paint, carpet, tiles), Lambert + ambient shading with
a Blinn-Phong highlight under one directional light, cast shadows of the clutter and of the
table top, then camera effects (exposure, colour cast, vignetting, blur, noise). The depth is
made sensor-like with :func:`augment.depth.structured_light` (Kinect v1 class: projector
shadows, disparity quantisation, dot-window holes, Nguyen et al. axial noise).

Why hand-written: no GL or ray-tracing library is needed for a few analytic primitives, and
closed-form intersections over all pixels at once in numpy take tens of milliseconds.

World frame (internal): metres, z up, floor at z = 0. Everything returned is in the OpenCV
camera frame (x right, y down, z forward).
"""
from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass

import cv2
import numpy as np

from augment.depth import random_dropout, structured_light
from datagen.assets.base import Background
from nocsforge.geometry import look_at_rotation
from nocsforge.categories import CAMERA_K

POOL_SIZES: dict[str, int] = {"train": 64, "val": 16}
_SEED_TAG = "nocsforge/procedural-background/v1"

SURFACES: dict[int, str] = {1: "floor", 2: "ceiling", 3: "wall", 4: "table_top", 5: "table_side", 6: "table_leg", 7: "clutter"}
_FLOOR, _CEILING, _WALL, _TOP, _SIDE, _LEG, _CLUTTER = 1, 2, 3, 4, 5, 6, 7
TABLE_TEXTURES = ("wood", "tablecloth", "marble", "painted", "speckle")
FLOOR_TEXTURES = ("planks", "carpet", "tiles", "concrete")
WALL_TEXTURES = ("paint", "stripes")

_MIN_TABLE_COVER = 0.35  # of the image, checked on a coarse ray grid
_MAX_CLUTTER_COVER = 0.04  # per clutter item, so no clutter top rivals the table
_MAX_RANGE_M = 4.0  # structured-light sensors report nothing beyond about this


@dataclass
class _Prim:
    """An analytic solid: a box (yawed about z), a vertical cylinder or a sphere.
    centre: box centre / cylinder base centre / sphere centre (world, m). size: box half
    extents; cylinder (radius, height, 0); sphere (radius, 0, 0)."""

    kind: str
    centre: np.ndarray
    size: np.ndarray
    yaw: float = 0.0
    albedo: np.ndarray | None = None
    gloss: float = 0.0

    def bound(self) -> tuple[np.ndarray, float]:
        if self.kind == "box":
            return self.centre, float(np.linalg.norm(self.size))
        if self.kind == "cylinder":
            r, h = self.size[0], self.size[1]
            return self.centre + np.array([0, 0, h / 2]), float(math.hypot(r, h / 2))
        return self.centre, float(self.size[0])


# --------------------------------------------------------------------------- intersections
# Rays are stored component-first, (3, M) float32, so every elementwise step runs on
# contiguous rows; ``d`` need not be unit length (primary rays have camera z = 1, so their
# hit distance t is the z-depth).


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], np.float32)


def _col(v) -> np.ndarray:
    return np.asarray(v, np.float32).reshape(3, -1)


def _mat3(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M @ v`` for a 3x3 M and (3, N) v by np.einsum (its own loops): BLAS threads only add
    overhead for a 3-long inner dimension, and stall when other processes share the cores."""
    return np.einsum("ij,jn->in", np.asarray(M, np.float32), v)


def _intersect(prim: _Prim, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hit ``t`` (M,) of rays ``o + t d`` (inf = miss) and the world normal (3, M).
    o: (3, 1) or (3, M); d: (3, M)."""
    m = d.shape[1]
    normal = np.zeros((3, m), np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if prim.kind == "box":
            rot = _rot_z(prim.yaw)
            ol = _mat3(rot.T, o - _col(prim.centre))  # into the box frame
            dl = _mat3(rot.T, d)
            t_near = np.full(m, -np.inf, np.float32)
            t_far = np.full(m, np.inf, np.float32)
            near_of = []
            for a in range(3):
                inv = np.float32(1.0) / dl[a]
                t1 = (-np.float32(prim.size[a]) - ol[a]) * inv
                t2 = (np.float32(prim.size[a]) - ol[a]) * inv
                tn = np.fmin(t1, t2)
                near_of.append(tn)
                t_near = np.fmax(t_near, tn)
                t_far = np.fmin(t_far, np.fmax(t1, t2))
            hit = (t_near <= t_far) & (t_near > 1e-5)
            nl = np.zeros((3, m), np.float32)
            taken = np.zeros(m, bool)
            for a in range(3):  # the face entered last is the one hit
                this = ~taken & (near_of[a] >= t_near)
                nl[a] = np.where(this, -np.sign(dl[a]), 0)
                taken |= this
            return np.where(hit, t_near, np.inf).astype(np.float32), _mat3(rot, nl)
        oc = o - _col(prim.centre)
        if prim.kind == "cylinder":
            r, h = np.float32(prim.size[0]), np.float32(prim.size[1])
            ox, oy, oz = np.broadcast_to(oc, (3, m))
            a = d[0] * d[0] + d[1] * d[1]
            b = ox * d[0] + oy * d[1]
            c = ox * ox + oy * oy - r * r
            disc = b * b - a * c
            t_side = (-b - np.sqrt(np.maximum(disc, 0))) / a
            z_side = oz + t_side * d[2]
            side = (disc >= 0) & (a > 0) & (t_side > 1e-5) & (z_side >= 0) & (z_side <= h)
            t_top = (h - oz) / d[2]
            xt, yt = ox + t_top * d[0], oy + t_top * d[1]
            top = (t_top > 1e-5) & (xt * xt + yt * yt <= r * r)
            ts = np.where(side, t_side, np.inf).astype(np.float32)
            tt = np.where(top, t_top, np.inf).astype(np.float32)
            use_top = tt < ts
            normal[0] = np.where(use_top, 0, (ox + ts * d[0]) / r)
            normal[1] = np.where(use_top, 0, (oy + ts * d[1]) / r)
            normal[2] = use_top
            return np.minimum(ts, tt), normal
        r = np.float32(prim.size[0])  # sphere
        oc = np.broadcast_to(oc, (3, m))
        a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        b = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2]
        c = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r * r
        disc = b * b - a * c
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        t = np.where((disc >= 0) & (t > 1e-5), t, np.inf).astype(np.float32)
        normal = (oc + np.where(np.isfinite(t), t, 0) * d) / r
        return t, normal.astype(np.float32)


def _hit_room(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Where rays from inside the room box leave it: t (M,), surface id (M,) uint8 and the
    normal (3, M) facing into the room."""
    with np.errstate(divide="ignore", invalid="ignore"):  # d = 0: t = inf, never the exit
        ts = [(np.where(d[a] > 0, np.float32(hi[a]), np.float32(lo[a])) - o[a]) / d[a] for a in range(3)]
    t = np.minimum(np.minimum(ts[0], ts[1]), ts[2])
    on_x = ts[0] <= t
    on_y = ~on_x & (ts[1] <= t)
    on_z = ~on_x & ~on_y
    normal = np.stack([-np.sign(d[0]) * on_x, -np.sign(d[1]) * on_y, -np.sign(d[2]) * on_z]).astype(np.float32)
    surf = np.where(on_z, np.where(d[2] < 0, _FLOOR, _CEILING), _WALL).astype(np.uint8)
    return t.astype(np.float32), surf, normal


# --------------------------------------------------------------------------- textures


def _pad_wrap(lattice: np.ndarray) -> np.ndarray:
    return cv2.copyMakeBorder(lattice, 0, 1, 0, 1, cv2.BORDER_WRAP)


class _Noise:
    """Tileable noise lattices (256 x 256, wrapping), sampled bilinearly by cv2.remap at
    (s, t) in lattice cells: ``noise`` is value noise (a lattice of uniforms, one feature per
    cell); ``fbm`` is fractal noise by spectral synthesis (random phases, amplitude 1/f^1.5,
    inverse FFT, which is periodic, so it tiles), in [0, 1]."""

    def __init__(self, rng: np.random.Generator):
        self.white = _pad_wrap(rng.random((256, 256), dtype=np.float32))
        fy = np.fft.fftfreq(256)[:, None]
        fx = np.fft.rfftfreq(256)[None, :]
        f = np.hypot(fx, fy)
        amp = np.where(f > 0, np.maximum(f, 1 / 16) ** -1.5, 0)
        spec = amp * np.exp(2j * np.pi * rng.random(f.shape))
        field = np.fft.irfft2(spec, s=(256, 256))
        field = (field - field.min()) / (field.max() - field.min())
        self.fractal = _pad_wrap(field.astype(np.float32))

    @staticmethod
    def _sample(lattice: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        n = s.size
        cols = 1024  # cv2.remap wants maps under 32767 per side: fold the points into rows
        rows = -(-n // cols)
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        # wrap into [0, 256) here: remap's border path is 10x slower than its inner loop, and
        # the lattices carry one wrapped extra row and column, so no tap leaves them
        mx[:n] = _wrap(s, 256.0)
        my[:n] = _wrap(t, 256.0)
        out = cv2.remap(lattice, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.ravel()[:n]

    def __call__(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self._sample(self.white, s, t)

    def fbm(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Fractal noise with its largest features about one unit of (s, t) across."""
        return self._sample(self.fractal, s * 16.0, t * 16.0)


def _wrap(x: np.ndarray, period: float) -> np.ndarray:
    """``x mod period`` in [0, period); np.mod is ~20x slower (it handles signs of zero)."""
    p = np.float32(period)
    return x - np.floor(x * (np.float32(1) / p)) * p


def _mix(c0: np.ndarray, c1: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(3, N) colours from c0 (m = 0) to c1 (m = 1)."""
    return c0[:, None] + (c1 - c0)[:, None] * m[None, :]


def _albedo(mat: dict, s: np.ndarray, t: np.ndarray, noise: _Noise) -> np.ndarray:
    """Linear albedo (3, N) float32 of material ``mat`` at plane coordinates (s, t) metres."""
    kind = mat["kind"]
    c0, c1 = mat["c0"], mat["c1"]
    ox, oy = (np.float32(v) for v in mat["offset"])
    s, t = s + ox, t + oy
    if kind in ("wood", "planks"):
        if kind == "planks":  # boards of width pw along s, each with its own offset and tone
            board = np.floor(t / np.float32(mat["plank_w"])).astype(np.int64)
            b0 = board.min() if board.size else 0
            ids = np.arange(b0, b0 + (np.ptp(board) if board.size else 0) + 1, dtype=np.float32)
            board -= b0  # per-board values from a small table, not per pixel
            s = s + (noise(ids * 7.31, ids * 3.17) * 40.0)[board]
            tone = (0.8 + 0.4 * noise(ids * 11.7 + 3.0, ids * 5.3 + 9.0))[board]
        warp = noise.fbm(s * 1.5, t * 9.0)
        ring = 0.5 + 0.5 * np.sin(2 * np.pi * (t * mat["freq"] + warp * mat["warp"]))
        fibre = noise(s * 5.0, t * 180.0)
        col = _mix(c0, c1, ring ** np.float32(mat["sharp"]) * np.float32(0.75) + fibre * np.float32(0.25))
        if kind == "planks":
            seam = _wrap(t, mat["plank_w"]) < 0.004
            col *= tone * np.where(seam, np.float32(0.45), np.float32(1.0))
        return col
    if kind == "marble":
        turb = noise.fbm(s * 6.0, t * 6.0)
        v = np.abs(np.sin(2 * np.pi * (s * mat["freq"] + t * mat["freq"] * 0.6 + turb * mat["warp"])))
        return _mix(c1, c0, np.sqrt(np.sqrt(v)))
    if kind == "tablecloth":
        w = mat["cell"]
        a = (_wrap(s, w) < w * 0.5).astype(np.float32)
        b = (_wrap(t, w) < w * 0.5).astype(np.float32)
        weave = 0.9 + 0.2 * noise(s * 400.0, t * 400.0)
        if mat["checker"]:
            m = np.abs(a - b)
        else:  # plaid: overlapping stripes
            m = 0.5 * (a + b)
        return _mix(c0, c1, m) * weave
    if kind == "carpet":
        fine = noise(s * 350.0, t * 350.0)
        return _mix(c0, c1, noise.fbm(s * 3.0, t * 3.0)) * (0.7 + 0.6 * fine)
    if kind == "tiles":
        w = mat["cell"]
        i = np.floor(s / np.float32(w)).astype(np.int64)
        j = np.floor(t / np.float32(w)).astype(np.int64)
        grout = (_wrap(s, w) < 0.006) | (_wrap(t, w) < 0.006)
        i0, j0 = (i.min(), j.min()) if i.size else (0, 0)
        ii, jj = np.meshgrid(np.arange(i0, i.max() + 1 if i.size else 1, dtype=np.float32),
                             np.arange(j0, j.max() + 1 if j.size else 1, dtype=np.float32), indexing="ij")
        table = 0.85 + 0.3 * noise((ii * 9.1 + jj * 1.3).ravel(), (jj * 7.7 + 2.0).ravel()).reshape(ii.shape)
        tone = table[i - i0, j - j0]  # per tile, from a small table
        col = _mix(c0, c1, noise.fbm(s * 8.0, t * 8.0)) * tone
        col[:, grout] = (c1 * 0.5)[:, None]
        return col
    if kind == "speckle":
        speck = noise(s * 250.0, t * 250.0) > 0.78
        col = _mix(c0, c0 * 0.9, noise.fbm(s * 4.0, t * 4.0))
        col[:, speck] = c1[:, None]
        return col
    if kind == "stripes":
        m = (_wrap(s, mat["cell"]) < mat["cell"] * 0.5).astype(np.float32)
        return _mix(c0, c1, m * 0.6) * (0.95 + 0.1 * noise.fbm(s * 4.0, t * 4.0))
    # "paint", "painted", "concrete": a base colour with soft blotches
    strength = 0.35 if kind == "concrete" else 0.12
    return _mix(c0, c1, noise.fbm(s * mat["freq"], t * mat["freq"])) * (
        1 - strength / 2 + strength * noise(s * 60.0, t * 60.0)
    )


def _colour(rng: np.random.Generator, hue_lo: float, hue_hi: float, sat: tuple, val: tuple) -> np.ndarray:
    """A linear RGB colour from HSV ranges (hue in degrees)."""
    hsv = np.array([[[rng.uniform(hue_lo, hue_hi) / 2, rng.uniform(*sat) * 255, rng.uniform(*val) * 255]]], np.float32)
    rgb = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255
    return (rgb**2.2).astype(np.float32)


def _material(kind: str, rng: np.random.Generator) -> dict:
    mat = {"kind": kind, "offset": rng.uniform(0, 8, 2), "gloss": 0.0, "freq": 1.0, "warp": 1.0}
    if kind in ("wood", "planks"):
        light = _colour(rng, 18, 40, (0.35, 0.7), (0.45, 0.85))
        mat.update(c0=light * rng.uniform(0.45, 0.7), c1=light, freq=rng.uniform(25, 60), warp=rng.uniform(1.5, 4),
                   sharp=rng.uniform(0.6, 2.5), plank_w=rng.uniform(0.09, 0.2), gloss=rng.uniform(0.05, 0.3))
    elif kind == "marble":
        base = _colour(rng, 0, 360, (0.0, 0.12), (0.75, 0.95))
        mat.update(c0=base, c1=base * rng.uniform(0.25, 0.55), freq=rng.uniform(2, 6), warp=rng.uniform(2, 5),
                   gloss=rng.uniform(0.3, 0.6))
    elif kind == "tablecloth":
        mat.update(c0=_colour(rng, 0, 360, (0.0, 0.25), (0.8, 0.97)), c1=_colour(rng, 0, 360, (0.4, 0.9), (0.35, 0.8)),
                   cell=rng.uniform(0.03, 0.12), checker=bool(rng.random() < 0.5))
    elif kind == "carpet":
        c = _colour(rng, 0, 360, (0.1, 0.6), (0.25, 0.6))
        mat.update(c0=c, c1=c * rng.uniform(0.6, 0.9))
    elif kind == "tiles":
        c = _colour(rng, 0, 360, (0.0, 0.3), (0.55, 0.9))
        mat.update(c0=c, c1=c * rng.uniform(0.7, 0.95), cell=rng.uniform(0.2, 0.5))
    elif kind == "speckle":  # laminate / terrazzo
        mat.update(c0=_colour(rng, 0, 360, (0.0, 0.35), (0.55, 0.9)), c1=_colour(rng, 0, 360, (0.0, 0.5), (0.1, 0.5)),
                   gloss=rng.uniform(0.1, 0.4))
    elif kind == "stripes":
        c = _colour(rng, 0, 360, (0.05, 0.35), (0.6, 0.92))
        mat.update(c0=c, c1=c * rng.uniform(0.75, 0.92), cell=rng.uniform(0.05, 0.2))
    else:  # paint, painted, concrete
        sat = (0.0, 0.08) if kind == "concrete" else (0.05, 0.6)
        c = _colour(rng, 0, 360, sat, (0.45, 0.92))
        mat.update(c0=c, c1=c * rng.uniform(0.8, 0.95), freq=rng.uniform(1, 4), gloss=rng.uniform(0, 0.25) if kind == "painted" else 0)
    return mat


# --------------------------------------------------------------------------- scene sampling


@dataclass
class _Scene:
    R: np.ndarray  # (3, 3) camera axes in world coordinates (columns), OpenCV convention
    C: np.ndarray  # (3,) camera centre, world
    table: _Prim
    legs: list
    clutter: list
    room_lo: np.ndarray
    room_hi: np.ndarray
    light_dir: np.ndarray  # (3,) world, unit, toward the light
    light: dict
    materials: dict
    camera: dict


def _rays(K: np.ndarray, width: int, height: int, step: int = 1) -> np.ndarray:
    """Camera-frame ray directions with z = 1, (3, N) float32, row-major over the pixel grid."""
    return _rays_cached(tuple(np.asarray(K, np.float64).ravel()[[0, 2, 4, 5]]), width, height, step)


@functools.lru_cache(maxsize=8)
def _rays_cached(k: tuple, width: int, height: int, step: int) -> np.ndarray:
    fx, cx, fy, cy = k
    u, v = np.meshgrid(np.arange(0, width, step, dtype=np.float64), np.arange(0, height, step, dtype=np.float64))
    rays = np.stack([(u.ravel() - cx) / fx, (v.ravel() - cy) / fy, np.ones(u.size)]).astype(np.float32)
    rays.flags.writeable = False  # shared by every call
    return rays


def _table_top_hit(table: _Prim, C: np.ndarray, d: np.ndarray) -> np.ndarray:
    """t (M,) where rays from C (below nothing: the camera is above the top) meet the table
    top rectangle; inf elsewhere."""
    z_top = np.float32(table.centre[2] + table.size[2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_top - np.float32(C[2])) / d[2]
    c, s = math.cos(table.yaw), math.sin(table.yaw)
    x = np.float32(C[0] - table.centre[0]) + t * d[0]
    y = np.float32(C[1] - table.centre[1]) + t * d[1]
    inside = (t > 0) & (np.abs(c * x + s * y) <= table.size[0]) & (np.abs(-s * x + c * y) <= table.size[1])
    return np.where(inside, t, np.inf).astype(np.float32)


def _coverage(prim: _Prim, R: np.ndarray, C: np.ndarray, coarse: np.ndarray, top_only: bool = False) -> float:
    """Fraction of the coarse rays (3, M) (camera frame) that hit ``prim`` (ignoring the rest)."""
    d = _mat3(R, coarse)
    if top_only:
        return float(np.isfinite(_table_top_hit(prim, C, d)).mean())
    t, _ = _intersect(prim, _col(C), d)
    return float(np.isfinite(t).mean())


def _sample_scene(rng: np.random.Generator, K: np.ndarray, width: int, height: int, index: int) -> _Scene:
    coarse = _rays(K, width, height, step=max(1, width // 80))
    up = np.array([0.0, 0.0, 1.0])
    hx, hy = rng.uniform(0.5, 1.0), rng.uniform(0.35, 0.6)
    thick = rng.uniform(0.025, 0.05)
    top_z = rng.uniform(0.68, 0.78)
    yaw = rng.uniform(0, 2 * np.pi)
    table = _Prim("box", np.array([0.0, 0.0, top_z - thick / 2]), np.array([hx, hy, thick / 2]), yaw)
    rot = _rot_z(yaw).astype(np.float64)

    # the camera: resampled until the table top fills enough of the view (the best of 60
    # tries otherwise; later tries come closer)
    best = None
    for attempt in range(60):
        target_t = np.array([rng.uniform(-0.45, 0.45) * hx, rng.uniform(-0.45, 0.45) * hy, 0.0])
        target = rot @ target_t + np.array([0.0, 0.0, top_z])
        dist = rng.uniform(0.4, 1.5) if attempt < 40 else rng.uniform(0.4, 0.8)
        elev = math.radians(rng.uniform(20, 80))
        azim = rng.uniform(0, 2 * np.pi)
        roll = math.radians(rng.uniform(-3, 3))
        fwd_h = np.array([math.cos(azim), math.sin(azim), 0.0])
        C = target - dist * (math.cos(elev) * fwd_h - math.sin(elev) * up)
        R = look_at_rotation(target - C, up)
        c, s = math.cos(roll), math.sin(roll)
        R = R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        cover = _coverage(table, R, C, coarse, top_only=True)
        if best is None or cover > best[0]:
            best = (cover, target_t, C, R, {"distance_m": dist, "elevation_deg": math.degrees(elev),
                                             "roll_deg": math.degrees(roll), "azimuth_deg": math.degrees(azim),
                                             "attempts": attempt + 1})
        if cover >= _MIN_TABLE_COVER:
            break
    _, target_t, C, R, camera = best

    # legs: inset from the corners, from the floor to the underside
    leg_w = rng.uniform(0.025, 0.05)
    inset = rng.uniform(0.04, 0.12)
    leg_h = top_z - thick
    leg_col = _colour(rng, 0, 360, (0.0, 0.3), (0.1, 0.6))
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            p = rot @ np.array([sx * (hx - inset), sy * (hy - inset), 0.0]) + np.array([0, 0, leg_h / 2])
            legs.append(_Prim("box", p, np.array([leg_w, leg_w, leg_h / 2]), yaw, leg_col, 0.1))

    # clutter on the table, away from where the camera looks (the compositor's stage)
    clutter: list[_Prim] = []
    footprints: list[tuple[np.ndarray, float]] = [(target_t[:2], rng.uniform(0.15, 0.25))]
    for _ in range(int(rng.integers(2, 7))):
        kind = ("box", "cylinder", "sphere")[int(rng.integers(0, 3))]
        for _try in range(10):
            if kind == "box":
                size = np.array([rng.uniform(0.02, 0.08), rng.uniform(0.02, 0.08), rng.uniform(0.01, 0.08)])
                radius = float(np.hypot(size[0], size[1]))
            elif kind == "cylinder":
                size = np.array([rng.uniform(0.02, 0.05), rng.uniform(0.04, 0.2), 0.0])
                radius = float(size[0])
            else:
                size = np.array([rng.uniform(0.02, 0.06), 0.0, 0.0])
                radius = float(size[0])
            xy = np.array([rng.uniform(-hx + radius, hx - radius), rng.uniform(-hy + radius, hy - radius)])
            if all(np.linalg.norm(xy - c) > r + radius + 0.02 for c, r in footprints):
                break
        else:
            continue
        base = rot @ np.array([xy[0], xy[1], 0.0]) + np.array([0, 0, top_z])
        if kind == "box":
            centre = base + np.array([0, 0, size[2]])
        elif kind == "cylinder":
            centre = base
        else:
            centre = base + np.array([0, 0, size[0]])
        prim = _Prim(kind, centre, size, rng.uniform(0, np.pi), _colour(rng, 0, 360, (0.1, 0.9), (0.2, 0.95)),
                     rng.uniform(0, 0.5))
        bc, br = prim.bound()
        if np.linalg.norm(C - bc) > br + 0.05 and _coverage(prim, R, C, coarse) <= _MAX_CLUTTER_COVER:
            clutter.append(prim)
            footprints.append((xy, radius))

    # the room around table and camera
    corners = np.array([rot @ np.array([sx * hx, sy * hy, 0]) for sx in (-1, 1) for sy in (-1, 1)])
    lo = np.minimum(corners[:, :2].min(0), C[:2]) - rng.uniform(0.3, 2.0, 2)
    hi = np.maximum(corners[:, :2].max(0), C[:2]) + rng.uniform(0.3, 2.0, 2)
    ceiling = max(C[2] + 0.3, rng.uniform(2.4, 3.0))

    el, az = math.radians(rng.uniform(35, 85)), rng.uniform(0, 2 * np.pi)
    light_dir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    warm = rng.uniform(0, 1)  # 0 = cool daylight, 1 = warm tungsten
    colour = np.array([0.92 + 0.08 * warm, 0.95, 1.0 - 0.22 * warm])
    light = {"intensity": float(rng.uniform(0.6, 1.0)), "colour": colour / colour.max(),
             "ambient": float(rng.uniform(0.15, 0.4))}
    materials = {
        "table": _material(TABLE_TEXTURES[index % len(TABLE_TEXTURES)], rng),
        "floor": _material(FLOOR_TEXTURES[int(rng.integers(0, len(FLOOR_TEXTURES)))], rng),
        "wall": _material(WALL_TEXTURES[int(rng.integers(0, len(WALL_TEXTURES)))], rng),
        "ceiling": _material("paint", rng),
    }
    return _Scene(R, C, table, legs, clutter, np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], ceiling]),
                  light_dir, light, materials, camera)


# --------------------------------------------------------------------------- rendering


def _corners(prim: _Prim) -> np.ndarray:
    """(8, 3) world corners of a box around the primitive."""
    if prim.kind == "box":
        half = prim.size
    elif prim.kind == "cylinder":
        half = np.array([prim.size[0], prim.size[0], prim.size[1] / 2])
    else:
        half = np.full(3, prim.size[0])
    centre = prim.bound()[0]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    return centre + (signs * half) @ _rot_z(prim.yaw).T.astype(np.float64)


def _pixels_of(prim: _Prim, scene: _Scene, K: np.ndarray, width: int, height: int) -> np.ndarray | None:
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


def _render(scene: _Scene, K: np.ndarray, width: int, height: int, rng: np.random.Generator):
    """rgb (H, W, 3) uint8, clean depth (H, W) float32, camera-frame normals (H, W, 3),
    surface ids (H, W) uint8, and a mask of too-dark-for-IR pixels."""
    h, w = height, width
    C = _col(scene.C)
    dirs = _mat3(scene.R, _rays(K, w, h))  # (3, N) world

    t, surf, nrm = _hit_room(C, dirs, scene.room_lo, scene.room_hi)
    item = np.full(h * w, -1, np.int16)
    tab = scene.table
    t_top = _table_top_hit(tab, scene.C, dirs)  # the camera is above it: the top is hit first
    top_hit = t_top < t
    t = np.where(top_hit, t_top, t)
    surf[top_hit] = _TOP
    nrm = np.where(top_hit, np.array([[0.0], [0.0], [1.0]], np.float32), nrm)

    solids = [(tab, _SIDE, -1)] + [(leg, _LEG, -1) for leg in scene.legs]
    solids += [(p, _CLUTTER, k) for k, p in enumerate(scene.clutter)]
    for prim, label, k in solids:
        sel = _pixels_of(prim, scene, K, w, h)
        if sel is None:
            continue
        if label == _SIDE:  # the slab only where the top was missed: its edges
            sel = sel[~top_hit[sel]]
        ti, ni = _intersect(prim, C, dirs[:, sel])
        closer = ti < t[sel]
        idx = sel[closer]
        t[idx] = ti[closer]
        nrm[:, idx] = ni[:, closer]
        surf[idx] = label
        item[idx] = k

    P = C + t * dirs  # (3, N) world hit points
    noise = _Noise(rng)
    albedo = np.zeros((3, h * w), np.float32)
    gloss = np.zeros(h * w, np.float32)
    mats = scene.materials
    trot = _rot_z(tab.yaw)
    for sid in (_FLOOR, _CEILING, _WALL, _TOP, _SIDE, _LEG):
        sel = np.flatnonzero(surf == sid)
        if sel.size == 0:
            continue
        p = P[:, sel]
        if sid in (_FLOOR, _CEILING):
            s, tt, mat = p[0], p[1], mats["floor" if sid == _FLOOR else "ceiling"]
        elif sid == _WALL:
            s, tt, mat = np.where(np.abs(nrm[0, sel]) > 0.5, p[1], p[0]), p[2], mats["wall"]
        elif sid in (_TOP, _SIDE):
            local = _mat3(trot.T, p - _col(tab.centre))  # table frame
            if sid == _TOP:
                s, tt = local[0], local[1]
            else:
                along_y = np.abs(_mat3(trot.T, nrm[:, sel])[0]) > 0.5
                s, tt = np.where(along_y, local[1], local[0]), local[2]
            mat = mats["table"]
        else:
            leg = scene.legs[0]
            albedo[:, sel] = leg.albedo[:, None] * (0.9 + 0.2 * noise(p[2] * 40.0, p[0] * 40.0))
            gloss[sel] = leg.gloss
            continue
        albedo[:, sel] = _albedo(mat, s, tt, noise)
        gloss[sel] = mat["gloss"]
    sel = np.flatnonzero(surf == _CLUTTER)
    if sel.size:
        base = np.stack([p.albedo for p in scene.clutter], axis=1).astype(np.float32)[:, item[sel]]
        albedo[:, sel] = base * (0.85 + 0.3 * noise.fbm(P[0, sel] * 30.0, (P[1, sel] + P[2, sel]) * 30.0))
        gloss[sel] = np.array([p.gloss for p in scene.clutter], np.float32)[item[sel]]

    # shading: Lambert + ambient + Blinn-Phong, with cast shadows toward the light
    L = scene.light_dir.astype(np.float32)
    lit = np.ones(h * w, np.float32)
    top = np.flatnonzero(surf == _TOP)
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
            ts, _ = _intersect(prim, origin, np.repeat(L[:, None], near.size, axis=1))
            lit[near[np.isfinite(ts)]] = 0
    floor = np.flatnonzero(surf == _FLOOR)  # the table's shadow on the floor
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
    normals_cam = np.moveaxis(_mat3(scene.R.T, nrm).reshape(3, h, w), 0, -1)
    dark = (0.2126 * albedo[0] + 0.7152 * albedo[1] + 0.0722 * albedo[2]).reshape(h, w) < 0.01
    return rgb, depth, normals_cam, surf.reshape(h, w), dark


# --------------------------------------------------------------------------- public API


def _check(split: str, index) -> None:
    if split not in POOL_SIZES:
        raise ValueError(f"unknown split {split!r}; expected one of {list(POOL_SIZES)}")
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise ValueError(f"index must be an int, got {index!r} ({type(index).__name__})")
    if not 0 <= int(index) < POOL_SIZES[split]:
        raise ValueError(f"index {index} out of range for split {split!r}: expected 0 <= index < {POOL_SIZES[split]}")


def _seed(split: str, index: int) -> np.random.SeedSequence:
    """A stable seed from (split, index) (sha256, never Python's salted hash())."""
    digest = hashlib.sha256(f"{_SEED_TAG}/{split}".encode()).digest()
    return np.random.SeedSequence([int.from_bytes(digest[:16], "little"), int(index)])


def builtin_background(split: str, index: int, width: int = 640, height: int = 480, K: np.ndarray | None = None) -> Background:
    """Procedural table-top RGB-D background ``index`` of ``split`` ("train" / "val").

    Returns a :class:`Background` with rgb (height, width, 3) uint8, depth (height, width)
    float32 metres, sensor-like (structured-light noise, quantisation and holes; 0 = no
    measurement), and K (3, 3) (default :data:`nocsforge.categories.CAMERA_K`). Deterministic:
    the same arguments give the same bytes; train and val scenes come from distinct seeds.
    bg_id "nf-bg-<split>-<index:04d>" names the scene; its pixels also depend on width,
    height and K.

    ``info`` (the compositor reads only "light"; the rest is ground truth for tests):
    - "light": {"direction": (3,) camera frame, unit, from the scene toward the light;
      "intensity": directional strength (linear, the albedo multiplier at normal incidence);
      "colour": (3,) RGB, max 1; "ambient": ambient strength (same units)};
    - "plane": {"normal": (3,), "d": float} the true table top, ``n . X + d = 0`` in the
      camera frame, n pointing up out of the table (toward the camera, so d > 0);
    - "depth_clean": (H, W) float32, the exact depth;
    - "surfaces": (H, W) uint8 surface ids, names in "surface_names" (:data:`SURFACES`);
    - "camera": distance (m, to the looked-at table point), elevation, roll, azimuth (deg);
    - "textures": the table / floor / wall texture kinds; "sensor": the depth model used.
    """
    _check(split, index)
    if int(width) != width or int(height) != height or width < 16 or height < 16:
        raise ValueError(f"width and height must be integers >= 16, got {width}x{height}")
    width, height = int(width), int(height)
    K = CAMERA_K.copy() if K is None else np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {np.asarray(K).tolist()}")
    scene_ss, look_ss, sensor_ss = _seed(split, int(index)).spawn(3)
    scene = _sample_scene(np.random.default_rng(scene_ss), K, width, height, int(index))
    rgb, clean, normals, surfaces, dark = _render(scene, K, width, height, np.random.default_rng(look_ss))

    sensor_rng = np.random.default_rng(sensor_ss)
    depth = structured_light(clean, K, sensor_rng, normals=normals)
    depth[dark | (depth > _MAX_RANGE_M)] = 0  # too little IR return; out of range
    depth = random_dropout(depth, sensor_rng, p=float(sensor_rng.uniform(0.0, 0.005)))

    Rt = scene.R.T
    n_cam = Rt @ np.array([0.0, 0.0, 1.0])
    top_point = Rt @ (np.array([0.0, 0.0, scene.table.centre[2] + scene.table.size[2]]) - scene.C)
    info = {
        "light": {
            "direction": (Rt @ scene.light_dir).tolist(),
            "intensity": scene.light["intensity"],
            "colour": np.asarray(scene.light["colour"]).tolist(),
            "ambient": scene.light["ambient"],
        },
        "plane": {"normal": n_cam.tolist(), "d": float(-n_cam @ top_point)},
        "depth_clean": clean,
        "surfaces": surfaces,
        "surface_names": dict(SURFACES),
        "camera": scene.camera,
        "textures": {k: m["kind"] for k, m in scene.materials.items()},
        "sensor": "structured_light",
    }
    return Background(bg_id=f"nf-bg-{split}-{int(index):04d}", rgb=rgb, depth=depth, K=K,
                      source=f"builtin:procedural/{split}/{int(index)}", info=info)
