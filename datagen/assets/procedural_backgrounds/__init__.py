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

import numpy as np

from augment.depth import random_dropout, structured_light
from datagen.assets.base import Background
from datagen.assets.procedural_backgrounds.raycast import SURFACES
from datagen.assets.procedural_backgrounds.scene import FLOOR_TEXTURES, TABLE_TEXTURES, WALL_TEXTURES, sample_scene
from datagen.assets.procedural_backgrounds.shading import render_scene
from nocsforge_core.categories import CAMERA_K
from nocsforge_core.seeds import hash_int, seed_sequence

__all__ = ["POOL_SIZES", "SURFACES", "TABLE_TEXTURES", "FLOOR_TEXTURES", "WALL_TEXTURES", "builtin_background"]

POOL_SIZES: dict[str, int] = {"train": 64, "val": 16}
_SEED_TAG = "nocsforge/procedural-background/v1"
_MAX_RANGE_M = 4.0  # structured-light sensors report nothing beyond about this


def _check(split: str, index) -> None:
    if split not in POOL_SIZES:
        raise ValueError(f"unknown split {split!r}; expected one of {list(POOL_SIZES)}")
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise ValueError(f"index must be an int, got {index!r} ({type(index).__name__})")
    if not 0 <= int(index) < POOL_SIZES[split]:
        raise ValueError(f"index {index} out of range for split {split!r}: expected 0 <= index < {POOL_SIZES[split]}")


def _seed(split: str, index: int) -> np.random.SeedSequence:
    """A stable seed from (split, index) (sha256, never Python's salted hash())."""
    return seed_sequence(hash_int(f"{_SEED_TAG}/{split}", 16), index)


def builtin_background(split: str, index: int, width: int = 640, height: int = 480, K: np.ndarray | None = None) -> Background:
    """Procedural table-top RGB-D background ``index`` of ``split`` ("train" / "val").

    Returns a :class:`Background` with rgb (height, width, 3) uint8, depth (height, width)
    float32 metres, sensor-like (structured-light noise, quantisation and holes; 0 = no
    measurement), and K (3, 3) (default :data:`nocsforge_core.categories.CAMERA_K`). Deterministic:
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
    scene = sample_scene(np.random.default_rng(scene_ss), K, width, height, int(index))
    rgb, clean, normals, surfaces, dark = render_scene(scene, K, width, height, np.random.default_rng(look_ss))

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
