"""Analytic ray casting for the built-in backgrounds: primitives, ray-primitive hits, the
room box, the table top, and the pixel rays of a camera.

Rays are stored component-first, (3, M) float32, so every elementwise step runs on
contiguous rows; ``d`` need not be unit length (primary rays have camera z = 1, so their hit
distance t is the z-depth). World frame: metres, z up, floor at z = 0.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

SURFACES: dict[int, str] = {1: "floor", 2: "ceiling", 3: "wall", 4: "table_top", 5: "table_side", 6: "table_leg", 7: "clutter"}
FLOOR, CEILING, WALL, TOP, SIDE, LEG, CLUTTER = 1, 2, 3, 4, 5, 6, 7


@dataclass
class Prim:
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



def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], np.float32)


def column(v) -> np.ndarray:
    return np.asarray(v, np.float32).reshape(3, -1)


def mat3(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M @ v`` for a 3x3 M and (3, N) v by np.einsum (its own loops): BLAS threads only add
    overhead for a 3-long inner dimension, and stall when other processes share the cores."""
    return np.einsum("ij,jn->in", np.asarray(M, np.float32), v)


def intersect(prim: Prim, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hit ``t`` (M,) of rays ``o + t d`` (inf = miss) and the world normal (3, M).
    o: (3, 1) or (3, M); d: (3, M)."""
    m = d.shape[1]
    normal = np.zeros((3, m), np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if prim.kind == "box":
            rot = rot_z(prim.yaw)
            ol = mat3(rot.T, o - column(prim.centre))  # into the box frame
            dl = mat3(rot.T, d)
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
            return np.where(hit, t_near, np.inf).astype(np.float32), mat3(rot, nl)
        oc = o - column(prim.centre)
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


def hit_room(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Where rays from inside the room box leave it: t (M,), surface id (M,) uint8 and the
    normal (3, M) facing into the room."""
    # A ray with d[a] == 0 (it happens: float32 rotations give exact zeros) never leaves
    # through the a-walls: t = inf. Dividing would give -inf for (lo - o) / +0, i.e. an exit
    # behind the camera, and then NaN hit points and NaN depth.
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = [np.where(d[a] != 0, (np.where(d[a] > 0, np.float32(hi[a]), np.float32(lo[a])) - o[a]) / d[a],
                       np.float32(np.inf)) for a in range(3)]
    t = np.minimum(np.minimum(ts[0], ts[1]), ts[2])
    on_x = ts[0] <= t
    on_y = ~on_x & (ts[1] <= t)
    on_z = ~on_x & ~on_y
    normal = np.stack([-np.sign(d[0]) * on_x, -np.sign(d[1]) * on_y, -np.sign(d[2]) * on_z]).astype(np.float32)
    surf = np.where(on_z, np.where(d[2] < 0, FLOOR, CEILING), WALL).astype(np.uint8)
    return t.astype(np.float32), surf, normal



def pixel_rays(K: np.ndarray, width: int, height: int, step: int = 1) -> np.ndarray:
    """Camera-frame ray directions with z = 1, (3, N) float32, row-major over the pixel grid."""
    return _rays_cached(tuple(np.asarray(K, np.float64).ravel()[[0, 2, 4, 5]]), width, height, step)


@functools.lru_cache(maxsize=8)
def _rays_cached(k: tuple, width: int, height: int, step: int) -> np.ndarray:
    fx, cx, fy, cy = k
    u, v = np.meshgrid(np.arange(0, width, step, dtype=np.float64), np.arange(0, height, step, dtype=np.float64))
    rays = np.stack([(u.ravel() - cx) / fx, (v.ravel() - cy) / fy, np.ones(u.size)]).astype(np.float32)
    rays.flags.writeable = False  # shared by every call
    return rays



def table_top_hit(table: Prim, C: np.ndarray, d: np.ndarray) -> np.ndarray:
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
