"""Sampling a built-in background's scene: table, legs, clutter, room, light, materials and a
camera that sees enough of the table top."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datagen.assets.procedural_backgrounds.raycast import Prim, column, intersect, mat3, pixel_rays, rot_z, table_top_hit
from datagen.assets.procedural_backgrounds.textures import make_material, random_colour
from nocsforge_core.geometry import look_at_rotation

TABLE_TEXTURES = ("wood", "tablecloth", "marble", "painted", "speckle")
FLOOR_TEXTURES = ("planks", "carpet", "tiles", "concrete")
WALL_TEXTURES = ("paint", "stripes")

_MIN_TABLE_COVER = 0.35  # of the image, checked on a coarse ray grid
_MAX_CLUTTER_COVER = 0.04  # per clutter item, so no clutter top rivals the table


@dataclass
class Scene:
    R: np.ndarray  # (3, 3) camera axes in world coordinates (columns), OpenCV convention
    C: np.ndarray  # (3,) camera centre, world
    table: Prim
    legs: list
    clutter: list
    room_lo: np.ndarray
    room_hi: np.ndarray
    light_dir: np.ndarray  # (3,) world, unit, toward the light
    light: dict
    materials: dict
    camera: dict



def _coverage(prim: Prim, R: np.ndarray, C: np.ndarray, coarse: np.ndarray, top_only: bool = False) -> float:
    """Fraction of the coarse rays (3, M) (camera frame) that hit ``prim`` (ignoring the rest)."""
    d = mat3(R, coarse)
    if top_only:
        return float(np.isfinite(table_top_hit(prim, C, d)).mean())
    t, _ = intersect(prim, column(C), d)
    return float(np.isfinite(t).mean())


def sample_scene(rng: np.random.Generator, K: np.ndarray, width: int, height: int, index: int) -> Scene:
    coarse = pixel_rays(K, width, height, step=max(1, width // 80))
    up = np.array([0.0, 0.0, 1.0])
    hx, hy = rng.uniform(0.5, 1.0), rng.uniform(0.35, 0.6)
    thick = rng.uniform(0.025, 0.05)
    top_z = rng.uniform(0.68, 0.78)
    yaw = rng.uniform(0, 2 * np.pi)
    table = Prim("box", np.array([0.0, 0.0, top_z - thick / 2]), np.array([hx, hy, thick / 2]), yaw)
    rot = rot_z(yaw).astype(np.float64)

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
    leg_col = random_colour(rng, 0, 360, (0.0, 0.3), (0.1, 0.6))
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            p = rot @ np.array([sx * (hx - inset), sy * (hy - inset), 0.0]) + np.array([0, 0, leg_h / 2])
            legs.append(Prim("box", p, np.array([leg_w, leg_w, leg_h / 2]), yaw, leg_col, 0.1))

    # clutter on the table, away from where the camera looks (the compositor's stage)
    clutter: list[Prim] = []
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
        prim = Prim(kind, centre, size, rng.uniform(0, np.pi), random_colour(rng, 0, 360, (0.1, 0.9), (0.2, 0.95)),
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
        "table": make_material(TABLE_TEXTURES[index % len(TABLE_TEXTURES)], rng),
        "floor": make_material(FLOOR_TEXTURES[int(rng.integers(0, len(FLOOR_TEXTURES)))], rng),
        "wall": make_material(WALL_TEXTURES[int(rng.integers(0, len(WALL_TEXTURES)))], rng),
        "ceiling": make_material("paint", rng),
    }
    return Scene(R, C, table, legs, clutter, np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], ceiling]),
                  light_dir, light, materials, camera)
