"""Pose perturbation and the canonical rotation of y-symmetric instances."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from augment.diagnostics import label_consistency_error, synthetic_sample
from augment.pose import CanonicalizeSymmetric, Pose, euler_zyx, symmetry_rotation
from augment.step import from_batch, stack_params, to_batch
from nocsforge_core.geometry import rotation_y

SETTINGS = settings(max_examples=30, deadline=None, database=None, derandomize=True)
seeds = st.integers(0, 2**32 - 1)


@SETTINGS
@given(angles=st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3))
def test_euler_is_rz_ry_rx(angles):
    a = np.array(angles)
    # extrinsic x, then y, then z == R_z R_y R_x
    np.testing.assert_allclose(euler_zyx(a), Rotation.from_euler("xyz", a).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(euler_zyx(torch.tensor(a)[None]).numpy()[0], euler_zyx(a), atol=1e-12)


def test_pose_hand_computed():
    sample = {"points": np.array([[0.1, 0.0, 1.0]]), "R": np.eye(3), "t": np.array([0.0, 0.0, 1.0])}
    params = {"active": True, "angles": np.array([0.0, 0.0, np.pi / 2]), "shift": np.array([0.01, 0.0, 0.0])}
    out = Pose(p=1.0).apply_numpy(sample, params)
    # shift then R_z(90 deg): (x, y, z) -> (-y, x, z)
    np.testing.assert_allclose(out["points"], [[0.0, 0.11, 1.0]], atol=1e-15)
    np.testing.assert_allclose(out["t"], [0.0, 0.01, 1.0], atol=1e-15)
    np.testing.assert_allclose(out["R"], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


@SETTINGS
@given(seed=seeds, cls_id=st.integers(0, 6))
def test_pose_keeps_labels_exact_and_in_range(seed, cls_id):
    rng = np.random.default_rng(seed)
    sample = synthetic_sample(rng, cls_id, 64, 128)
    step = Pose(p=1.0)
    params = step.draw_numpy(rng, sample)
    assert np.all(np.abs(params["angles"]) <= np.deg2rad(15)) and np.all(np.abs(params["shift"]) <= 0.05)
    out = step.apply_numpy(sample, params)
    err = label_consistency_error(out)
    assert err["points_m"] < 1e-12 and err["rotation"] < 1e-12 and err["surface_m"] < 1e-12
    for key in ("nocs", "model_points", "size"):
        assert out[key] is sample[key]


def test_pose_zero_strength_is_identity():
    sample = synthetic_sample(np.random.default_rng(0), 3, 64, 128)
    out = Pose(p=1.0, max_angle_deg=0.0, max_shift_m=0.0)(sample, np.random.default_rng(1))
    for key in ("points", "R", "t"):
        np.testing.assert_array_equal(out[key], sample[key])


def _canonical(R):
    return R[0, 2] - R[2, 0], R[0, 0] + R[2, 2]


@SETTINGS
@given(seed=seeds, theta=st.floats(-np.pi, np.pi), cls_id=st.sampled_from([1, 2, 4]))
def test_canonical_rotation_is_unique_per_symmetry_orbit(seed, theta, cls_id):
    rng = np.random.default_rng(seed)
    sample = synthetic_sample(rng, cls_id, 64, 128)
    step = CanonicalizeSymmetric()
    out = step(sample, rng)
    b, a = _canonical(out["R"])
    assert abs(b) < 1e-12 and a >= 0
    assert label_consistency_error(out)["points_m"] < 1e-12 and label_consistency_error(out)["rotation"] < 1e-12
    # The same object turned about its symmetry axis canonicalises to the same rotation.
    Ry = rotation_y(theta)
    turned = {**sample, "R": sample["R"] @ Ry, "nocs": sample["nocs"] @ Ry}
    np.testing.assert_allclose(step(turned, rng)["R"], out["R"], atol=1e-9)
    # Idempotent.
    np.testing.assert_allclose(step(out, rng)["R"], out["R"], atol=1e-12)


@pytest.mark.parametrize("cls_id,handle_visible,changes", [(3, True, False), (5, True, False), (6, True, False), (6, False, True), (2, True, True)])
def test_canonicalisation_only_for_symmetric_instances(cls_id, handle_visible, changes):
    sample = synthetic_sample(np.random.default_rng(1), cls_id, 32, 64, handle_visible=handle_visible)
    out = CanonicalizeSymmetric()(sample, np.random.default_rng(0))
    assert (not np.allclose(out["R"], sample["R"])) == changes
    assert out["model_points"] is sample["model_points"] and out["size"] is sample["size"]


def test_symmetry_rotation_degenerate_is_identity():
    R = np.diag([-1.0, -1.0, 1.0])  # upside down about z: R00 + R22 = R02 - R20 = 0
    np.testing.assert_array_equal(symmetry_rotation(R), np.eye(3))
    np.testing.assert_array_equal(symmetry_rotation(torch.tensor(R)[None])[0].numpy(), np.eye(3))


@pytest.mark.parametrize("step", [Pose(p=1.0), Pose(p=0.5, max_angle_deg=40), CanonicalizeSymmetric(), CanonicalizeSymmetric(p=0.5)], ids=repr)
def test_torch_path_agrees_with_numpy(step):
    rng = np.random.default_rng(5)
    samples = [synthetic_sample(rng, c, 32, 64, handle_visible=bool(i % 2)) for i, c in enumerate([1, 2, 3, 4, 5, 6, 6, 0])]
    params = [step.draw_numpy(rng, s) for s in samples]
    expected = [step.apply_numpy(s, p) for s, p in zip(samples, params)]
    got = from_batch(step.apply_torch(to_batch(samples, dtype=torch.float64), stack_params(params)))
    for e, g in zip(expected, got, strict=True):
        for key in ("points", "nocs", "R", "t"):
            np.testing.assert_allclose(g[key], e[key], atol=1e-12, err_msg=key)


def test_torch_seeded_and_per_sample():
    rng = np.random.default_rng(2)
    batch = to_batch([synthetic_sample(rng, c, 32, 64) for c in range(1, 7)] * 6, dtype=torch.float64)
    step = Pose(p=0.5)
    p1 = step.draw_torch(torch.Generator().manual_seed(3), batch)
    p2 = step.draw_torch(torch.Generator().manual_seed(3), batch)
    assert all(torch.equal(p1[k], p2[k]) for k in p1)
    out = step.apply_torch(batch, p1)
    a = p1["active"]
    assert 0 < int(a.sum()) < len(a)
    assert torch.equal(out["points"][~a], batch["points"][~a]) and not torch.equal(out["points"][a], batch["points"][a])
    assert max(label_consistency_error(s)["points_m"] for s in from_batch(out)) < 1e-12
