"""Depth-sensor models (augment/depth/): invariants, hand-computed geometry, noise levels."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from augment import depth as D
from nocsforge_core.categories import CAMERA_K

K = CAMERA_K
H, W = 480, 640
FB = K[0, 0] * 0.075  # focal (px) x baseline (m)


def wall(z: float, h: int = H, w: int = W) -> np.ndarray:
    return np.full((h, w), z, np.float32)


def box_on_wall(z_back=1.5, z_front=0.8, cols=(300, 360), rows=(180, 300)) -> np.ndarray:
    d = wall(z_back)
    d[rows[0]:rows[1], cols[0]:cols[1]] = z_front
    return d


def random_scene(seed: int, h: int = 36, w: int = 48) -> np.ndarray:
    """Piecewise-flat depth with boxes and holes, 0.3-3 m."""
    g = np.random.default_rng(seed)
    d = np.full((h, w), g.uniform(1.0, 3.0), np.float32)
    for _ in range(int(g.integers(1, 5))):
        r0, c0 = g.integers(0, h - 4), g.integers(0, w - 4)
        d[r0:r0 + g.integers(3, h // 2), c0:c0 + g.integers(3, w // 2)] = g.uniform(0.3, 2.5)
    d[g.random((h, w)) < g.uniform(0, 0.3)] = 0
    return d


def run(name, depth, seed=0, **params):
    return D.apply_depth_model(name, depth, K, np.random.default_rng(seed), **params)


# -- invariants over every model ---------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), name=st.sampled_from(sorted(D.DEPTH_MODELS)))
def test_invalid_stays_invalid_and_shape_dtype_kept(seed, name):
    depth = random_scene(seed)
    out = run(name, depth, seed)
    assert out.shape == depth.shape and out.dtype == depth.dtype
    assert np.all(out[depth == 0] == 0), f"{name} made invalid pixels valid"
    assert np.all(np.isfinite(out)) and np.all(out >= 0)


def test_float64_input_stays_float64():
    depth = random_scene(3).astype(np.float64)
    for name in D.DEPTH_MODELS:
        assert run(name, depth).dtype == np.float64, name


@pytest.mark.parametrize("name", sorted(D.DEPTH_MODELS))
def test_seeded_runs_repeat_bit_exactly(name):
    depth = box_on_wall()
    a, b = run(name, depth, seed=7), run(name, depth, seed=7)
    assert a.tobytes() == b.tobytes()
    if name not in ("quantize", "projector_shadow"):  # the deterministic ones
        assert run(name, depth, seed=8).tobytes() != a.tobytes()


@pytest.mark.parametrize("name,params", [
    ("gaussian", {"sigma_m": 0.0}),
    ("multiplicative", {"sigma": 0.0}),
    ("multiplicative", {"sigma": 0.0, "per_pixel": True}),
    ("quantize", {"unit_m": 0.0}),
    ("dropout", {"p": 0.0}),
    ("edge_dropout", {"p": 0.0}),
    ("projector_shadow", {"baseline_m": 0.0}),
    ("tof", {"shift_sigma_px": 0.0, "noise_base_m": 0.0, "noise_per_m": 0.0, "flying_p": 0.0, "invalid_spread_m": None}),
])
def test_identity_at_zero_strength(name, params):
    depth = random_scene(11, 60, 80)
    assert np.array_equal(run(name, depth, **params), depth)


# -- generic models -----------------------------------------------------------------------------


def test_gaussian_noise_std_is_constant_with_distance():
    for z in (0.5, 1.5):
        out = run("gaussian", wall(z), sigma_m=0.002)
        assert abs((out - z).std() - 0.002) < 0.00005
        assert abs((out - z).mean()) < 0.00005


def test_multiplicative_noise_scales_with_distance():
    stds = [(run("multiplicative", wall(z), sigma=0.01, per_pixel=True) - z).std() for z in (0.5, 1.5)]
    assert abs(stds[0] - 0.005) < 0.0002 and abs(stds[1] - 0.015) < 0.0005
    # per image: one factor for every pixel, spread sigma across seeds
    depth = box_on_wall()
    factors = []
    for seed in range(200):
        out = run("multiplicative", depth, seed, sigma=0.01)
        ratio = out / depth
        assert np.ptp(ratio) < 1e-6
        factors.append(ratio[0, 0])
    assert abs(np.std(factors) - 0.01) < 0.002


def test_quantize_gives_multiples_of_the_unit():
    depth = random_scene(5, 60, 80)
    for unit in (0.001, 0.005, 0.0125):
        out = D.quantize(depth, unit_m=unit)
        k = out.astype(np.float64) / unit
        assert np.allclose(k, np.round(k), atol=1e-3)
        assert np.all(np.abs(out - depth)[depth > 0] <= unit / 2 + 1e-6)


def test_random_dropout_rate():
    out = run("dropout", wall(1.0), p=0.1)
    rate = (out == 0).mean()
    assert abs(rate - 0.1) < 4 * math.sqrt(0.1 * 0.9 / out.size)


def test_edge_dropout_only_near_discontinuities():
    depth = box_on_wall()
    out = run("edge_dropout", depth, p=1.0, grad_threshold_m=0.03, width_px=1)
    dropped = (out == 0) & (depth > 0)
    rows, cols = np.nonzero(dropped)
    # the box's border: rows 180..299, cols 300..359; within 1 px on either side
    near_col = (np.abs(cols - 299.5) <= 1.5) | (np.abs(cols - 359.5) <= 1.5)
    near_row = (np.abs(rows - 179.5) <= 1.5) | (np.abs(rows - 299.5) <= 1.5)
    assert dropped.any() and np.all(near_col | near_row)
    # with p = 1 the pixel on each side of the jump goes, and only that one
    assert np.all(out[200, 299:301] == 0) and out[200, 298] > 0 and out[200, 301] > 0
    wide = run("edge_dropout", depth, p=1.0, width_px=2)
    assert np.all(wide[200, 298:302] == 0) and wide[200, 297] > 0 and wide[200, 302] > 0
    assert np.array_equal(run("edge_dropout", wall(1.0), p=1.0), wall(1.0))


# -- structured light ---------------------------------------------------------------------------


def test_nguyen_model_values():
    assert D.nguyen_axial_sigma_m(0.4) == pytest.approx(0.0012)
    assert D.nguyen_axial_sigma_m(1.4) == pytest.approx(0.0012 + 0.0019)
    theta = math.radians(60)
    extra = 0.0001 / math.sqrt(1.0) * theta**2 / (math.pi / 2 - theta) ** 2
    assert D.nguyen_axial_sigma_m(1.0, theta) == pytest.approx(0.0012 + 0.0019 * 0.36 + extra)


@pytest.mark.parametrize("z", [0.5, 1.5])
def test_structured_light_noise_follows_nguyen(z):
    out = D.structured_light(wall(z), K, np.random.default_rng(1))
    valid = out > 0
    assert valid.mean() > 0.97  # a flat wall facing the sensor has almost no holes
    err = out[valid] - z
    expected = D.nguyen_axial_sigma_m(z)
    assert abs(err.std() - expected) < 0.12 * expected
    assert abs(err.mean()) < 0.15 * expected  # no bias (simkinect's +0.5 would give one)


def test_structured_light_angle_term():
    # same wall, normals claiming a 60 degree tilt: only the angle term changes
    theta = math.radians(60)
    normals = np.zeros((H, W, 3), np.float32)
    normals[..., 1], normals[..., 2] = -math.sin(theta), -math.cos(theta)
    z = 1.0
    out = D.structured_light(wall(z), K, np.random.default_rng(2), normals=normals, shift_sigma_px=0.0)
    # the angle to each pixel's ray differs a little from 60 deg off-centre: use the centre
    c = out[200:280, 280:360]
    err = c[c > 0] - z
    expected = D.nguyen_axial_sigma_m(z, theta)
    assert expected > 1.15 * D.nguyen_axial_sigma_m(z)
    assert abs(err.std() - expected) < 0.12 * expected


def test_structured_light_disparity_quantisation():
    depth = box_on_wall()
    depth += np.linspace(0, 0.5, H, dtype=np.float32)[:, None]  # sloped, for many levels
    for focal, step in ((None, 1 / 8), (480.0, 1 / 8), (None, 1 / 4)):
        out = D.structured_light(depth, K, np.random.default_rng(3), focal_px=focal, disparity_step_px=step)
        fb = (K[0, 0] if focal is None else focal) * 0.075
        k = fb / out[out > 0].astype(np.float64) / step  # depth = f b / (k step)
        assert np.allclose(k, np.round(k), atol=2e-3), (focal, step)
        assert len(np.unique(np.round(k))) > 5


def test_structured_light_shadow_and_edge_holes():
    depth = box_on_wall()
    out = D.structured_light(depth, K, np.random.default_rng(4))
    width = FB * (1 / 0.8 - 1 / 1.5)  # 25.3 px projector shadow left of the box
    band = out[190:290, 300 - int(width) + 2:298]
    assert (band == 0).mean() > 0.95
    right = out[190:290, 365:390]  # no shadow on the right side
    assert (right == 0).mean() < 0.05
    no_shadow = D.structured_light(depth, K, np.random.default_rng(4), shadow=False)
    assert (no_shadow[190:290, 300 - int(width) + 2:298] == 0).mean() < 0.1


# -- projector shadow ---------------------------------------------------------------------------


@pytest.mark.parametrize("z_back,z_front", [(1.5, 0.8), (2.0, 0.6), (1.0, 0.9)])
def test_projector_shadow_width_and_side(z_back, z_front):
    depth = box_on_wall(z_back, z_front)
    width = FB * (1 / z_front - 1 / z_back)  # hand-computed, pixels
    out = D.projector_shadow(depth, K, baseline_m=0.075, direction=+1)
    gone = (out == 0) & (depth > 0)
    rows, cols = np.nonzero(gone)
    assert set(rows) == set(range(180, 300))  # only the box's rows
    per_row = gone[240]
    assert np.all(np.flatnonzero(per_row) < 300)  # left of the box (projector at +x)
    assert abs(per_row.sum() - width) <= 1.0
    assert np.array_equal(out[depth == z_front], depth[depth == z_front])  # the box is lit
    mirrored = D.projector_shadow(depth, K, baseline_m=0.075, direction=-1)
    gone_m = (mirrored == 0)[240]
    assert np.all(np.flatnonzero(gone_m) >= 360) and abs(gone_m.sum() - width) <= 1.0


def test_projector_shadow_leaves_planes_alone():
    # a plane tilted away (the floor seen from above) is lit everywhere
    rows = np.arange(H, dtype=np.float32)[:, None]
    depth = np.repeat(1.0 + 0.002 * rows, W, axis=1).astype(np.float32)
    assert np.array_equal(D.projector_shadow(depth, K), depth)


# -- time of flight -----------------------------------------------------------------------------


def test_tof_flying_pixels_only_at_discontinuities():
    depth = box_on_wall()
    out = D.tof(depth, K, np.random.default_rng(5), noise_base_m=0.0, noise_per_m=0.0, flying_p=1.0,
                shift_sigma_px=0.25)
    flying = (out > 0.8 + 0.01) & (out < 1.5 - 0.01)
    assert flying.sum() > 100
    rows, cols = np.nonzero(flying)
    near = ((np.abs(cols - 299.5) <= 2.5) | (np.abs(cols - 359.5) <= 2.5)) & (rows >= 177) & (rows <= 302)
    near |= ((np.abs(rows - 179.5) <= 2.5) | (np.abs(rows - 299.5) <= 2.5)) & (cols >= 297) & (cols <= 362)
    assert np.all(near)
    flat = D.tof(wall(1.2), K, np.random.default_rng(5), noise_base_m=0.0, noise_per_m=0.0, flying_p=1.0)
    assert np.array_equal(flat, wall(1.2))


def test_tof_invalidates_large_spreads_and_dark_pixels():
    depth = box_on_wall(3.0, 0.8)  # a 2.2 m jump: ambiguous, cut
    out = D.tof(depth, K, np.random.default_rng(6), shift_sigma_px=0.0, invalid_spread_m=0.8)
    assert np.all(out[240, 299:301] == 0) and out[240, 298] > 0 and out[240, 301] > 0
    rgb = np.full((H, W, 3), 128, np.uint8)
    rgb[:50] = 5
    out = D.tof(wall(1.0), K, np.random.default_rng(6), rgb=rgb)
    assert np.all(out[:50] == 0) and np.all(out[50:] > 0)


@pytest.mark.parametrize("z", [0.5, 1.5])
def test_tof_noise_std_follows_model(z):
    out = D.tof(wall(z), K, np.random.default_rng(7), shift_sigma_px=0.0, flying_p=0.0)
    rx = (np.arange(W) - K[0, 2]) / K[0, 0]
    ry = (np.arange(H) - K[1, 2]) / K[1, 1]
    ray = np.sqrt(rx[None, :] ** 2 + ry[:, None] ** 2 + 1)
    r = z * ray
    sigma_z = (0.0005 + 0.001 * np.maximum(r - 0.5, 0)) / ray  # radial noise, z component
    normalised = (out - z) / sigma_z
    assert abs(normalised.std() - 1) < 0.02 and abs(normalised.mean()) < 0.02


# -- helpers, registry, errors -------------------------------------------------------------------


def test_normals_from_depth_of_a_plane():
    e = math.radians(50)
    n_true = np.array([0, -math.cos(e), -math.sin(e)])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    depth = (-1.0 / (rays @ n_true)).astype(np.float32)  # n . X + 1 = 0
    depth[depth < 0] = 0
    n = D.normals_from_depth(depth, K)
    ok = depth > 0
    angle = np.degrees(np.arccos(np.clip(n[ok] @ n_true, -1, 1)))
    assert np.percentile(angle, 99) < 1.0


def test_apply_depth_model_validates_names_and_params():
    with pytest.raises(ValueError, match="structured_light"):
        run("kinect", wall(1.0))
    with pytest.raises(ValueError, match=r"sigma_m"):
        run("gaussian", wall(1.0), sigma=0.1)
    assert D.model_params("edge_dropout") == {"grad_threshold_m": 0.03, "p": 0.8, "width_px": 1}
    depth = box_on_wall()
    direct = D.tof(depth, K, np.random.default_rng(9), flying_p=0.3)
    assert np.array_equal(run("tof", depth, 9, flying_p=0.3), direct)
    assert np.array_equal(run("projector_shadow", depth), D.projector_shadow(depth, K))


def test_bad_inputs_name_the_problem():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="metres"):
        D.gaussian_noise(np.full((4, 4), 1000, np.uint16), rng)
    with pytest.raises(ValueError, match="NaN"):
        D.quantize(np.full((4, 4), np.nan, np.float32))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        D.random_dropout(np.ones((4, 4, 1), np.float32), rng)
    with pytest.raises(TypeError, match="Generator"):
        D.gaussian_noise(wall(1.0, 4, 4), 0)
    with pytest.raises(ValueError, match="p must lie in"):
        D.random_dropout(wall(1.0, 4, 4), rng, p=1.5)
    with pytest.raises(ValueError, match="window"):
        D.structured_light(wall(1.0, 16, 16), K, rng, window=8)
    with pytest.raises(ValueError, match="direction"):
        D.projector_shadow(wall(1.0, 4, 4), K, direction=0)
    with pytest.raises(ValueError, match="K must"):
        D.tof(wall(1.0, 4, 4), np.eye(2), rng)
