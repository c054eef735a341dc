"""Built-in procedural RGB-D backgrounds (datagen/assets/procedural_backgrounds/)."""
import functools
import math

import numpy as np
import pytest

from datagen.assets import procedural_backgrounds as pb
from datagen.assets.procedural_backgrounds.raycast import Prim
from datagen.assets.procedural_backgrounds.scene import sample_scene
from datagen.assets.procedural_backgrounds.shading import render_scene
from datagen.assets.base import Background
from nocsforge_core.categories import CAMERA_K, REAL_K

SAMPLE = [("train", i) for i in range(0, 10)] + [("val", i) for i in range(0, 4)]


@functools.lru_cache(maxsize=None)
def bg(split: str, index: int) -> Background:
    return pb.builtin_background(split, index)


def test_shapes_dtypes_and_ids():
    b = bg("train", 0)
    assert b.rgb.shape == (480, 640, 3) and b.rgb.dtype == np.uint8
    assert b.depth.shape == (480, 640) and b.depth.dtype == np.float32
    assert np.array_equal(b.K, CAMERA_K) and b.size == (640, 480)
    assert b.bg_id == "nf-bg-train-0000" and b.source == "builtin:procedural/train/0"
    assert pb.POOL_SIZES == {"train": 64, "val": 16}


def back_project(depth: np.ndarray, mask: np.ndarray, K: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    z = depth[rows, cols].astype(np.float64)
    return np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], 1)


def test_custom_size_and_intrinsics():
    K = REAL_K.copy()
    K[:2] *= 0.5
    b = pb.builtin_background("val", 3, width=320, height=240, K=K)
    assert b.rgb.shape == (240, 320, 3) and b.depth.shape == (240, 320) and np.array_equal(b.K, K)
    # rendered through this K: the table pixels back-projected with it lie on the true plane
    n, d = np.array(b.info["plane"]["normal"]), b.info["plane"]["d"]
    X = back_project(b.info["depth_clean"], b.info["surfaces"] == 4, K)
    assert len(X) > 0.3 * 320 * 240 and np.abs(X @ n + d).max() < 2e-4
    k = 8 * K[0, 0] * 0.075 / b.depth[b.depth > 0].astype(np.float64)  # sensor at this focal length
    assert np.allclose(k, np.round(k), atol=2e-3)


def test_deterministic_and_distinct():
    a, b = pb.builtin_background("train", 5), bg("train", 5)
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.depth.tobytes() == b.depth.tobytes()
    assert a.info["depth_clean"].tobytes() == b.info["depth_clean"].tobytes()
    assert a.rgb.tobytes() != bg("train", 6).rgb.tobytes()
    assert bg("val", 5).rgb.tobytes() != bg("train", 5).rgb.tobytes()  # distinct split seeds


@pytest.mark.parametrize("split,index", SAMPLE)
def test_plane_label_matches_the_clean_depth(split, index):
    b = bg(split, index)
    n, d = np.array(b.info["plane"]["normal"]), b.info["plane"]["d"]
    assert abs(np.linalg.norm(n) - 1) < 1e-9 and d > 0
    top = b.info["surfaces"] == 4
    X = back_project(b.info["depth_clean"], top, CAMERA_K)
    assert np.abs(X @ n + d).max() < 2e-4  # float32 depth of metres
    # the camera: elevation (looking down) 20-80 deg, 0.4-1.5 m from the table point it looks
    # at, which lies on the optical axis: z = d / sin(elevation) there
    elevation = math.degrees(math.asin(-n[2]))
    assert 20 - 1e-6 <= elevation <= 80 + 1e-6
    assert 0.4 - 1e-6 <= d / -n[2] <= 1.5 + 1e-6
    assert abs(b.info["camera"]["elevation_deg"] - elevation) < 1e-6
    # the table covers a good part of the view, no clutter item rivals it
    assert top.mean() >= 0.3


@pytest.mark.parametrize("split,index", SAMPLE[:6])
def test_sensor_depth_is_structured_light_like(split, index):
    b = bg(split, index)
    clean, depth = b.info["depth_clean"], b.depth
    assert np.all(clean > 0) and np.all(depth >= 0)  # every ray hits the room
    holes = (depth == 0).mean()
    assert 0.005 < holes < 0.4
    valid = depth > 0
    # disparity quantised to 1/8 px: depth = f b / (k / 8)
    k = 8 * CAMERA_K[0, 0] * 0.075 / depth[valid].astype(np.float64)
    assert np.allclose(k, np.round(k), atol=2e-3)
    top = (b.info["surfaces"] == 4) & valid
    err = depth[top] - clean[top]
    assert np.median(np.abs(err)) < 0.004 and not np.array_equal(depth[top], clean[top])
    # holes concentrate at depth discontinuities (projector shadows, edges)
    grad = np.zeros_like(clean)
    grad[:, 1:] = np.abs(np.diff(clean, axis=1))
    edge = grad > 0.03
    near_edge = np.zeros_like(edge)
    for s in range(-3, 4):
        near_edge |= np.roll(edge, s, axis=1)
    assert (depth[near_edge] == 0).mean() > 3 * holes


def test_light_info():
    for split, index in SAMPLE:
        light = bg(split, index).info["light"]
        direction = np.array(light["direction"])
        assert direction.shape == (3,) and abs(np.linalg.norm(direction) - 1) < 1e-9
        n = np.array(bg(split, index).info["plane"]["normal"])
        assert direction @ n > math.sin(math.radians(35)) - 1e-9  # the light is above the table
        assert 0.6 <= light["intensity"] <= 1.0 and 0.15 <= light["ambient"] <= 0.4
        assert len(light["colour"]) == 3 and max(light["colour"]) == pytest.approx(1.0)


def test_shading_and_shadows_follow_the_light():
    # a plain white table with one box and a known light: table pixels in the box's cast
    # shadow get only the ambient term, lit ones ambient + intensity * (n . l)
    rng = np.random.default_rng(0)
    scene = sample_scene(rng, CAMERA_K, 640, 480, 3)
    white = np.ones(3, np.float32) * 0.6
    scene.materials["table"] = {"kind": "paint", "c0": white, "c1": white, "offset": (0.0, 0.0), "gloss": 0.0,
                                "freq": 1.0, "warp": 1.0}
    # the box stands on the table point the camera looks at
    look = scene.C + scene.R[:, 2] * (scene.camera["distance_m"])
    half = np.array([0.05, 0.05, 0.08])
    scene.clutter = [Prim("box", look + np.array([0, 0, half[2]]), half, 0.0, white, 0.0)]
    el, az = math.radians(50), math.radians(30)
    scene.light_dir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    scene.light.update(ambient=0.3, intensity=0.8)
    rgb, depth, _, surf, _ = render_scene(scene, CAMERA_K, 640, 480, np.random.default_rng(1))
    rows, cols = np.nonzero(surf == 4)
    z = depth[rows, cols].astype(np.float64)
    X = np.stack([(cols - CAMERA_K[0, 2]) * z / CAMERA_K[0, 0], (rows - CAMERA_K[1, 2]) * z / CAMERA_K[1, 1], z], 1)
    P = X @ scene.R.T + scene.C
    # hand-written slab test of P + s L against the box
    lo, hi = look - [half[0], half[1], 0], look + [half[0], half[1], 2 * half[2]]
    with np.errstate(divide="ignore"):
        t1, t2 = (lo - P) / scene.light_dir, (hi - P) / scene.light_dir
    enter, leave = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
    shadow = (enter <= leave) & (leave > 0)
    dist = np.linalg.norm(P[:, :2] - look[:2], axis=1)
    lit = ~shadow & (dist < 0.3)
    assert shadow.sum() > 200 and lit.sum() > 200
    linear = (rgb[rows, cols].astype(np.float64).mean(1) / 255) ** 2.2
    ratio = np.median(linear[shadow]) / np.median(linear[lit])
    expected = 0.3 / (0.3 + 0.8 * scene.light_dir[2])  # the table normal is world +z
    assert abs(ratio - expected) < 0.15 * expected


def test_variety_over_the_pool():
    tables = {bg("train", i).info["textures"]["table"] for i in range(5)}
    assert tables == set(pb.TABLE_TEXTURES)  # cycled by index
    floor_views = [(bg(s, i).info["surfaces"] == 1).mean() for s, i in SAMPLE]
    assert max(floor_views) > 0.3 and min(floor_views) < 0.15  # some views show much floor
    elevations = [bg(s, i).info["camera"]["elevation_deg"] for s, i in SAMPLE]
    assert min(elevations) < 35 and max(elevations) > 65
    means = [bg(s, i).rgb.mean() for s, i in SAMPLE]
    assert 30 < min(means) and max(means) < 220 and np.std(means) > 5
    for s, i in SAMPLE[:4]:
        assert bg(s, i).rgb.std() > 8  # textured, not flat


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown split 'test'"):
        pb.builtin_background("test", 0)
    with pytest.raises(ValueError, match="0 <= index < 64"):
        pb.builtin_background("train", 64)
    with pytest.raises(ValueError, match="index must be an int"):
        pb.builtin_background("train", 1.0)
    with pytest.raises(ValueError, match="K must"):
        pb.builtin_background("train", 0, K=np.eye(2))
    with pytest.raises(ValueError, match="width and height"):
        pb.builtin_background("train", 0, width=0)


def test_room_exit_of_a_ray_with_a_zero_component_is_ahead():
    """A ray with d_x == 0 exactly must leave through a floor / wall ahead of it; dividing
    (lo - o) / +0 made t = -inf there, and then NaN depth (issue 12: REAL_K, train 49)."""
    from datagen.assets.procedural_backgrounds.raycast import hit_room

    o = np.array([[0.38], [0.04], [1.15]], np.float32)
    d = np.array([[0.0], [0.1127], [-1.0695]], np.float32)
    t, surf, normal = hit_room(o, d, np.array([-2.5, -0.9, 0.0]), np.array([2.8, 2.3, 2.8]))
    assert np.isfinite(t).all() and (t > 0).all()
    assert np.isclose(t[0], 1.15 / 1.0695, rtol=1e-5) and surf[0] == 1  # the floor


@pytest.mark.slow
def test_real_intrinsics_background_has_finite_depth():
    """The background behind the skipped frame of issue 12 (REAL_K, train 49)."""
    bg = pb.builtin_background("train", 49, K=REAL_K)
    assert np.isfinite(bg.info["depth_clean"]).all() and np.isfinite(bg.depth).all()
