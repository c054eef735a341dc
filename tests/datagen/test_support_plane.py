"""Support-plane detection (datagen/support_plane.py) on synthetic depth and on the built-in backgrounds."""
import math

import numpy as np
import pytest

from datagen.assets.procedural_backgrounds import builtin_background
from nocsforge_core.categories import CAMERA_K
from datagen.support_plane import NO_PLANE_REASONS, NoSupportPlaneError, detect_support_plane

K = CAMERA_K
H, W = 480, 640


def rays() -> np.ndarray:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)


def plane_normal(elevation_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """Camera-frame up normal of a horizontal plane seen by a camera looking down."""
    e, r = math.radians(elevation_deg), math.radians(roll_deg)
    n = np.array([0.0, -math.cos(e), -math.sin(e)])
    c, s = math.cos(r), math.sin(r)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ n


def plane_depth(n: np.ndarray, d: float) -> np.ndarray:
    """z of the plane n . X + d = 0 per pixel; 0 where the ray misses it (above the horizon)."""
    with np.errstate(divide="ignore"):
        z = -d / (rays() @ n)
    z[(z <= 0) | (z > 6)] = 0
    return z.astype(np.float32)


def noisy(z: np.ndarray, seed: int, sigma=0.003, holes=0.2) -> np.ndarray:
    g = np.random.default_rng(seed)
    out = z + g.normal(0, sigma, z.shape).astype(np.float32) * (z > 0)
    out[g.random(z.shape) < holes] = 0
    return out.astype(np.float32)


def angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


@pytest.mark.parametrize("elev,roll,d", [(30, 0, 0.5), (50, 3, 0.8), (70, -2, 1.2), (40, 1, 0.3)])
def test_known_plane_with_noise_and_holes(elev, roll, d):
    n = plane_normal(elev, roll)
    depth = noisy(plane_depth(n, d), seed=elev)
    p = detect_support_plane(depth, K, np.random.default_rng(0), max_angle_deg=80)
    assert angle_deg(p.normal, n) < 1.0
    assert abs(p.d - d) < 0.005
    assert abs(np.linalg.norm(p.normal) - 1) < 1e-9 and p.d > 0
    # almost every measured pixel is an inlier (3 mm noise, 10 mm threshold)
    assert p.inlier_mask[depth > 0].mean() > 0.99 and not p.inlier_mask[depth == 0].any()


def test_frame_axes_polygon_and_round_trip():
    n, d = plane_normal(55), 0.9
    p = detect_support_plane(noisy(plane_depth(n, d), 1), K, np.random.default_rng(1), max_angle_deg=70)
    u, v = p.axes
    assert abs(u @ v) < 1e-9 and abs(np.linalg.norm(u) - 1) < 1e-9 and abs(np.linalg.norm(v) - 1) < 1e-9
    assert np.allclose(np.cross(u, v), p.normal, atol=1e-9)
    assert abs(p.signed_distance(p.origin[None])[0]) < 1e-9
    uv = np.random.default_rng(2).uniform(-0.3, 0.3, (50, 2))
    X = p.to_camera(uv)
    assert np.allclose(p.to_plane(X), uv) and np.allclose(p.signed_distance(X), 0, atol=1e-9)
    # a point above the plane projects onto it along the normal
    assert np.allclose(p.to_plane(X + 0.1 * p.normal), uv)
    area2 = np.sum(p.polygon[:, 0] * np.roll(p.polygon[:, 1], -1) - np.roll(p.polygon[:, 0], -1) * p.polygon[:, 1])
    assert area2 > 0  # counter-clockwise


def table_over_floor(elev=50, table_half=0.3, table_dist=0.9, floor_drop=0.75):
    """A square table top (side 2 * table_half) centred on the optical axis, over a floor."""
    n = plane_normal(elev)
    e = math.radians(elev)
    floor = plane_depth(n, table_dist * math.sin(e) + floor_drop)
    top = plane_depth(n, table_dist * math.sin(e))
    X = rays() * top[..., None]
    centre = np.array([0.0, 0.0, table_dist])  # the optical axis meets the top here
    # in-plane axes: camera x, and the horizontal forward direction
    ax_u = np.array([1.0, 0.0, 0.0])
    ax_v = np.cross(n, ax_u)
    q = X - centre
    inside = (np.abs(q @ ax_u) <= table_half) & (np.abs(q @ ax_v) <= table_half) & (top > 0)
    depth = np.where(inside, top, floor).astype(np.float32)
    return depth, inside, n, table_dist * math.sin(e)


def test_polygon_area_and_contains_on_a_square_table():
    depth, inside, n, d = table_over_floor()
    p = detect_support_plane(noisy(depth, 3, sigma=0.002, holes=0.05), K, np.random.default_rng(3), max_angle_deg=70)
    assert abs(p.d - d) < 0.005 and angle_deg(p.normal, n) < 1
    x, y = p.polygon[:, 0], p.polygon[:, 1]
    area = 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert abs(area - 0.6 * 0.6) < 0.03 * 0.36
    centre_uv = p.to_plane(np.array([[0.0, 0.0, 0.9]]))[0]
    edge_dir = p.to_plane(np.array([[0.29, 0.0, 0.9]]))[0] - centre_uv  # toward the +x edge
    edge_dir /= np.linalg.norm(edge_dir)
    near_edge = centre_uv + edge_dir * 0.25  # 5 cm inside the edge
    assert p.contains(np.array([centre_uv, near_edge]), margin=0.04).tolist() == [True, True]
    assert p.contains(near_edge[None], margin=0.06).tolist() == [False]
    assert p.contains((centre_uv + edge_dir * 0.4)[None]).tolist() == [False]
    # inliers are the table pixels, not the floor
    assert (p.inlier_mask & ~inside).sum() < 0.001 * inside.sum()


def test_prefers_the_table_over_a_larger_floor():
    depth, inside, n, d = table_over_floor(elev=35, table_half=0.2, table_dist=1.3)
    assert inside.mean() < 0.5 * (depth > 0).mean()  # the floor has more pixels
    p = detect_support_plane(noisy(depth, 4, holes=0.05), K, np.random.default_rng(4))
    assert abs(p.d - d) < 0.005


def test_box_on_the_plane_is_not_an_inlier():
    n, d = plane_normal(45), 0.7
    depth = plane_depth(n, d)
    depth[200:280, 280:360] *= 0.9  # a box top 7 cm nearer
    p = detect_support_plane(noisy(depth, 5, sigma=0.001, holes=0.0), K, np.random.default_rng(5), max_angle_deg=60)
    assert not p.inlier_mask[205:275, 285:355].any()
    assert p.inlier_mask[:150].mean() > 0.99


def test_wall_only_view_raises():
    wall = noisy(np.full((H, W), 1.2, np.float32), 6, holes=0.1)
    with pytest.raises(NoSupportPlaneError) as e:
        detect_support_plane(wall, K, np.random.default_rng(6))
    assert e.value.reason == "no_plane_within_prior" and "deg from the up prior" in str(e.value)
    assert isinstance(e.value, ValueError)


def test_other_failure_reasons():
    empty = np.zeros((H, W), np.float32)
    empty[:10, :10] = 1.0
    with pytest.raises(NoSupportPlaneError) as e:
        detect_support_plane(empty, K, np.random.default_rng(0))
    assert e.value.reason == "too_few_valid_pixels"
    # a plane patch covering 3 % of the image, the rest scattered clutter
    g = np.random.default_rng(7)
    depth = g.uniform(0.5, 3.0, (H, W)).astype(np.float32)
    patch = plane_depth(plane_normal(50), 0.8)
    depth[300:380, 300:420] = patch[300:380, 300:420]
    with pytest.raises(NoSupportPlaneError) as e:
        detect_support_plane(depth, K, np.random.default_rng(0), max_angle_deg=70)
    assert e.value.reason == "too_few_inliers"
    assert set(NO_PLANE_REASONS) == {"too_few_valid_pixels", "no_plane_within_prior", "too_few_inliers"}


def test_deterministic_with_the_same_seed():
    depth, *_ = table_over_floor()
    depth = noisy(depth, 8, sigma=0.004)
    a = detect_support_plane(depth, K, np.random.default_rng(42), max_angle_deg=70)
    b = detect_support_plane(depth, K, np.random.default_rng(42), max_angle_deg=70)
    assert np.array_equal(a.normal, b.normal) and a.d == b.d
    assert np.array_equal(a.inlier_mask, b.inlier_mask) and np.array_equal(a.polygon, b.polygon)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="metres"):
        detect_support_plane(np.ones((4, 4), np.uint16), K, rng)
    with pytest.raises(ValueError, match="K must"):
        detect_support_plane(np.ones((4, 4), np.float32), np.eye(2), rng)
    with pytest.raises(TypeError, match="Generator"):
        detect_support_plane(np.ones((4, 4), np.float32), K, 0)
    with pytest.raises(ValueError, match="up_prior"):
        detect_support_plane(np.ones((4, 4), np.float32), K, rng, up_prior=[0, 0, 0])


# -- on the built-in backgrounds ----------------------------------------------------------------

# some with much floor in view (train 1, 6: over half the image), steep and shallow views
BACKGROUNDS = [("train", 1), ("train", 2), ("train", 6), ("train", 8), ("val", 0), ("val", 5)]


@pytest.mark.parametrize("split,index", BACKGROUNDS)
def test_detects_the_true_table_plane_of_builtin_backgrounds(split, index):
    bg = builtin_background(split, index)
    truth = bg.info["plane"]
    # the default prior (camera -y within 45 deg) is too tight for cameras looking down up
    # to 80 deg: the table normal is as far from -y as the camera's elevation
    p = detect_support_plane(bg.depth, bg.K, np.random.default_rng(index), max_angle_deg=85)
    assert angle_deg(p.normal, truth["normal"]) < 1.0
    assert abs(p.d - truth["d"]) < 0.005
    top = bg.info["surfaces"] == 4
    assert (p.inlier_mask & ~top).sum() < 0.01 * p.inlier_mask.sum()  # not the floor, not clutter
    if index in (1, 6):
        assert (bg.info["surfaces"] == 1).mean() > 0.5
