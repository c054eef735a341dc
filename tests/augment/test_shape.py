"""Shape augmentation: exact labels, the symmetric coupling, hand-computed deformations, the
mesh path, numpy/torch agreement, and the published label traps (augmentation.md)."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from augment.diagnostics import label_consistency_error, synthetic_mesh, synthetic_sample
from augment.pipeline import deform_mesh_vertices
from augment.shape import BoxCage, BoxScale, NonLinear, cubic_deform, taper_deform
from augment.step import stack_params, to_batch, from_batch

SETTINGS = settings(max_examples=25, deadline=None, database=None, derandomize=True)
EXACT = 1e-9  # metres / NOCS units: float64 round-off, far below any real error


def consistent(sample, tol=EXACT):
    err = label_consistency_error(sample)
    for key in ("points_m", "size_m", "unit_diagonal", "box_centre", "surface_m"):
        assert err[key] < tol, (key, err)


samples = st.builds(
    lambda seed, cls_id, hidden: synthetic_sample(np.random.default_rng(seed), cls_id, 64, 128, handle_visible=not hidden),
    st.integers(0, 2**32 - 1),
    st.integers(1, 6),
    st.booleans(),
)
STEPS = [
    BoxScale(p=1.0),
    BoxScale(p=1.0, flare=True),
    BoxScale(p=1.0, couple_symmetric=False, range=(0.5, 1.5)),
    BoxCage(p=1.0),
    BoxCage(p=1.0, range=(0.5, 1.5)),
    NonLinear(p=1.0),
]


@SETTINGS
@given(sample=samples, step=st.sampled_from(STEPS), seed=st.integers(0, 2**32 - 1))
def test_labels_stay_exact(sample, step, seed):
    out = step(sample, np.random.default_rng(seed))
    consistent(out)
    # Size is the tight extent of the deformed model points, times the new diagonal.
    m = out["model_points"]
    np.testing.assert_allclose((m.max(0) - m.min(0)) * np.linalg.norm(out["size"]), out["size"], atol=1e-12)
    np.testing.assert_array_equal(out["R"], sample["R"])  # a shape change never rotates


@SETTINGS
@given(sample=samples, seed=st.integers(0, 2**32 - 1))
def test_symmetric_coupling_keeps_the_cross_section(sample, seed):
    step = BoxScale(p=1.0)
    params = step.draw_numpy(np.random.default_rng(seed), sample)
    out = step.apply_numpy(sample, params)
    symmetric = sample["cls_id"] in (1, 2, 4) or (sample["cls_id"] == 6 and not sample["handle_visible"])
    if symmetric:
        assert params["e"][0] == params["e"][2]
        ratio = lambda s: s["size"][0] / s["size"][2]  # noqa: E731
        assert ratio(out) == pytest.approx(ratio(sample), rel=1e-12)
    else:
        assert params["e"][0] != params["e"][2]  # independent draws (equal with probability 0)
    assert np.all((params["e"] >= 0.8) & (params["e"] <= 1.2))


@pytest.mark.parametrize(
    "step",
    [
        BoxScale(p=1.0, range=(1.0, 1.0)),
        BoxScale(p=1.0, range=(1.0, 1.0), flare=True, flare_range=(0.0, 0.0)),
        BoxCage(p=1.0, range=(1.0, 1.0)),
        NonLinear(p=1.0, r_max_range=(1.0, 1.0), r_min_range=(1.0, 1.0)),
    ],
)
@pytest.mark.parametrize("cls_id", [2, 3, 6])
def test_identity_at_zero_strength(step, cls_id):
    sample = synthetic_sample(np.random.default_rng(cls_id), cls_id, 64, 128)
    out = step(sample, np.random.default_rng(1))
    for key in ("points", "nocs", "model_points", "t", "size"):
        np.testing.assert_allclose(out[key], sample[key], atol=1e-12, err_msg=key)


def test_probability_zero_and_other_classes_are_untouched():
    bowl = synthetic_sample(np.random.default_rng(0), 2, 64, 128)
    laptop = synthetic_sample(np.random.default_rng(0), 5, 64, 128)
    for sample, step in ((bowl, BoxCage(p=0.0)), (laptop, BoxCage(p=1.0)), (laptop, NonLinear(p=1.0))):
        out = step(sample, np.random.default_rng(3))
        for key in ("points", "nocs", "model_points", "t", "size"):
            assert out[key] is sample[key]


def _box_sample(model_nocs, d=0.2):
    """A sample whose model points are given (NOCS, centred, unit diagonal), pose identity + t."""
    m = np.asarray(model_nocs, dtype=np.float64)
    ext = m.max(0) - m.min(0)
    assert abs(np.linalg.norm(ext) - 1) < 1e-12 and np.abs(m.max(0) + m.min(0)).max() < 1e-12
    t = np.array([0.0, 0.0, 1.0])
    return {"points": d * m + t, "nocs": m.copy(), "model_points": m, "R": np.eye(3), "t": t, "size": ext * d, "cls_id": 2}


def test_box_cage_hand_computed_recentres_the_box():
    # Bottom-left A, top-right B, two mid-height points C, D fixing z; scaled to unit diagonal.
    raw = np.array([[-0.3, -0.2, 0.0], [0.3, 0.2, 0.0], [0.0, 0.0, 0.05], [0.0, 0.0, -0.05]])
    c = np.linalg.norm([0.6, 0.4, 0.1])
    sample = _box_sample(raw / c)
    d = np.linalg.norm(sample["size"])
    out = BoxCage(p=1.0).apply_numpy(sample, {"active": True, "e_up": np.float64(2.0), "e_down": np.float64(0.5)})
    # A (bottom): x * 0.5 -> -0.15; B (top): x * 2 -> 0.6; C, D (mid-height): factor 1.25 on z.
    # New box: x in [-0.15, 0.6] (centre 0.225, extent 0.75), y 0.4, z 0.125 (raw units).
    np.testing.assert_allclose(out["size"], np.array([0.75, 0.4, 0.125]) / c * d, atol=1e-15)
    np.testing.assert_allclose(out["t"], sample["t"] + np.array([0.225, 0.0, 0.0]) / c * d, atol=1e-15)
    # The observed points are where the taper put them, in the camera frame.
    expected = np.array([[-0.15, -0.2, 0.0], [0.6, 0.2, 0.0], [0.0, 0.0, 0.0625], [0.0, 0.0, -0.0625]]) / c * d + sample["t"]
    np.testing.assert_allclose(out["points"], expected, atol=1e-15)
    consistent(out)


def test_nonlinear_hand_computed():
    # Points on the y axis at s_y/2 and s_y/4 (NOCS units), one x/z pair fixing the box.
    s_y = 0.6
    raw = np.array([[0, s_y / 2, 0], [0, -s_y / 2, 0], [0, s_y / 4, 0], [0.4, 0, 0.48], [-0.4, 0, -0.48]])
    raw[:, [0, 2]] /= np.linalg.norm([0.8, 0.96]) / np.sqrt(1 - s_y**2)  # unit diagonal
    sample = _box_sample(raw)
    d = np.linalg.norm(sample["size"])
    params = {"active": True, "r_max": np.float64(1.2), "r_min": np.float64(0.8), "axis": np.array([0.0, 1.0, 0.0])}
    out = NonLinear(p=1.0).apply_numpy(sample, params)
    # Ends stretched by r_max, s_y/4 by r_min + (r_max - r_min) / 4 = 0.9; x and z untouched.
    p_obj = out["points"] - out["t"]
    np.testing.assert_allclose(p_obj[:3, 1], np.array([1.2 * s_y / 2, -1.2 * s_y / 2, 0.9 * s_y / 4]) * d, atol=1e-15)
    np.testing.assert_allclose(out["size"], sample["size"] * [1.0, 1.2, 1.0], atol=1e-15)
    consistent(out)


def test_box_scale_hand_computed():
    sample = synthetic_sample(np.random.default_rng(5), 3, 64, 128)
    e = np.array([1.1, 0.9, 1.2])
    out = BoxScale(p=1.0).apply_numpy(sample, {"active": True, "e": e, "flare": np.float64(0.0)})
    np.testing.assert_allclose(out["size"], sample["size"] * e, rtol=1e-12)
    k = np.linalg.norm(sample["size"] * e) / np.linalg.norm(sample["size"])
    np.testing.assert_allclose(out["nocs"], sample["nocs"] * e / k, atol=1e-12)
    np.testing.assert_allclose(out["model_points"], sample["model_points"] * e / k, atol=1e-12)


def test_deformation_formulas_at_published_extremes():
    size = np.array([0.5, 0.6, 0.62])
    q = np.array([[0.1, -0.3, 0.2], [0.1, 0.3, 0.2], [0.1, 0.0, 0.2]]).T  # bottom, top, middle
    out = taper_deform(q, size, np.float64(1.2), np.float64(0.8))
    np.testing.assert_allclose(out[[0, 2]], q[[0, 2]] * np.array([0.8, 1.2, 1.0]), atol=1e-15)
    np.testing.assert_array_equal(out[1], q[1])
    out = cubic_deform(q, size, np.float64(1.3), np.float64(0.7), np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(out[1], [-0.3 * 1.3, 0.3 * 1.3, 0.0], atol=1e-15)
    np.testing.assert_array_equal(out[[0, 2]], q[[0, 2]])


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="low <= high"):
        BoxScale(range=(1.2, 0.8))
    with pytest.raises(ValueError, match="unknown category 'cup'"):
        BoxCage(classes=("cup",))
    with pytest.raises(ValueError, match="non-monotone"):
        NonLinear(r_max_range=(0.5, 0.6), r_min_range=(0.85, 0.9))
    with pytest.raises(KeyError, match="model_points"):
        BoxScale(p=1.0)({"points": np.zeros((4, 3)), "R": np.eye(3), "t": np.zeros(3), "size": np.ones(3), "cls_id": 1}, np.random.default_rng(0))


# ------------------------------------------------------------------------------ numpy vs torch
@pytest.mark.parametrize("step", STEPS + [BoxScale(p=0.5), BoxCage(p=0.5), NonLinear(p=0.5)], ids=repr)
def test_torch_path_agrees_with_numpy(step):
    rng = np.random.default_rng(7)
    samples = [synthetic_sample(rng, c, 64, 128, handle_visible=bool(i % 2)) for i, c in enumerate([1, 2, 3, 4, 5, 6, 6, 2, 0])]
    params = [step.draw_numpy(rng, s) for s in samples]
    expected = [step.apply_numpy(s, p) for s, p in zip(samples, params)]
    batch = to_batch(samples, dtype=torch.float64)
    got = from_batch(step.apply_torch(batch, stack_params(params)))
    for e, g in zip(expected, got, strict=True):
        for key in ("points", "nocs", "model_points", "R", "t", "size"):
            np.testing.assert_allclose(g[key], e[key], atol=1e-12, err_msg=key)
    # float32 batches agree to float32 precision
    got32 = from_batch(step.apply_torch(to_batch(samples), stack_params(params, dtype=torch.float32)))
    for e, g in zip(expected, got32, strict=True):
        np.testing.assert_allclose(g["points"], e["points"], atol=2e-6)


def test_torch_flags_are_per_sample_and_seeded():
    rng = np.random.default_rng(3)
    batch = to_batch([synthetic_sample(rng, c, 64, 128) for c in [2, 6] * 16], dtype=torch.float64)
    step = BoxCage(p=0.5)
    params = step.draw_torch(torch.Generator().manual_seed(11), batch)
    out = step.apply_torch(batch, params)
    active = params["active"]
    assert 0 < int(active.sum()) < len(active)
    for key in ("points", "nocs", "model_points", "t", "size"):
        assert torch.equal(out[key][~active], batch[key][~active]), key
        assert not torch.equal(out[key][active], batch[key][active]), key
    again = step.apply_torch(batch, step.draw_torch(torch.Generator().manual_seed(11), batch))
    for key in out:
        assert torch.equal(out[key], again[key])
    for s in from_batch(out):
        consistent(s)
    assert set(batch) == set(out)


# ------------------------------------------------------------------------------ mesh path
def test_mesh_path_renormalises_and_matches_the_sample_path():
    v = np.asarray(synthetic_mesh(6).vertices)
    block = [{"name": "box_scale", "p": 1.0}, {"name": "box_cage", "p": 1.0}, {"name": "jitter"}]
    new, info = deform_mesh_vertices(v, 6, np.random.default_rng(4), block)
    lo, hi = new.min(0), new.max(0)
    assert np.abs(lo + hi).max() < 1e-12 and abs(np.linalg.norm(hi - lo) - 1) < 1e-12
    assert [s["name"] for s in info["steps"]] == ["box_scale", "box_cage"]  # jitter is not a mesh step
    assert all(s["fired"] for s in info["steps"])
    # Same seed, same block, the mesh as a sample's model points: the same vertices.
    sample = {"model_points": v, "size": (v.max(0) - v.min(0)) * 0.15, "R": np.eye(3), "t": np.zeros(3), "cls_id": 6}
    from augment.pipeline import build_pipeline

    out = build_pipeline(block[:2]).apply_numpy(sample, np.random.default_rng(4))
    np.testing.assert_allclose(out["model_points"], new, atol=1e-12)
    assert info["scale_factor"] == pytest.approx(np.linalg.norm(out["size"]) / 0.15, rel=1e-12)
    again, _ = deform_mesh_vertices(v, 6, np.random.default_rng(4), block)
    assert np.array_equal(again, new)


def test_mesh_path_rejects_unnormalised_vertices():
    with pytest.raises(ValueError, match="NOCS-normalised"):
        deform_mesh_vertices(np.random.default_rng(0).random((10, 3)), 2, np.random.default_rng(0), [{"name": "box_cage"}])
    with pytest.raises(ValueError, match=r"\(V>=2, 3\)"):
        deform_mesh_vertices(np.zeros((4, 2)), 2, np.random.default_rng(0), [])


# ------------------------------------------------------------------------------ published traps
def _hs_pose_box_cage(sample, e_up, e_down):
    """GPV-Pose / HS-Pose ``defor_3D_bc``: the model's taper divides unit-diagonal model points by
    the *metric* s_y (the trap), and the size is taken from that model."""
    R, t, s = sample["R"], sample["t"], sample["size"]
    p = (sample["points"] - t) @ R
    f = (p[:, 1] + s[1] / 2) / s[1] * (e_up - e_down) + e_down
    p[:, [0, 2]] *= f[:, None]
    m = sample["model_points"].copy()
    fm = (m[:, 1] + s[1] / 2) / s[1] * (e_up - e_down) + e_down  # NOCS m_y over metric s_y
    m[:, [0, 2]] *= fm[:, None]
    ext = np.array([2 * np.abs(m[:, 0]).max(), np.ptp(m[:, 1]), np.ptp(m[:, 2])])
    k = np.linalg.norm(ext)
    n = sample["nocs"].copy()
    fn = (n[:, 1] + s[1] / 2) / s[1] * (e_up - e_down) + e_down
    n[:, [0, 2]] *= fn[:, None]
    return {**sample, "points": p @ R.T + t, "model_points": m / k, "nocs": n / k, "size": ext * np.linalg.norm(s)}


def test_trap_box_cage_units():
    # A 16.5 cm bowl, e_up = 1.2, e_down = 0.8 (the reference's example).
    bowl = synthetic_sample(np.random.default_rng(0), 2, 256, 512, diagonal_m=0.165)
    ours = BoxCage(p=1.0).apply_numpy(bowl, {"active": True, "e_up": np.float64(1.2), "e_down": np.float64(0.8)})
    consistent(ours)
    bad = _hs_pose_box_cage(bowl, 1.2, 0.8)
    # The published rule's size is several cm off the true extent of the deformed object, and
    # the label check sees it.
    assert np.abs(bad["size"] - ours["size"]).max() > 0.02
    assert label_consistency_error(bad)["points_m"] > 0.01


def test_trap_box_scale_updates_model_points_then_box_cage():
    mug = synthetic_sample(np.random.default_rng(1), 6, 128, 256)
    e = np.array([1.2, 0.85, 1.1])
    bb = BoxScale(p=1.0).apply_numpy(mug, {"active": True, "e": e, "flare": np.float64(0.0)})
    cage = {"active": True, "e_up": np.float64(1.15), "e_down": np.float64(0.9)}
    both = BoxCage(p=1.0).apply_numpy(bb, cage)
    consistent(both)
    # By hand, metric object frame: scale the model, then taper it by its own box.
    d = np.linalg.norm(mug["size"])
    m = mug["model_points"] * d * e
    ext = m.max(0) - m.min(0)
    f = (m[:, 1] / ext[1] + 0.5) * (1.15 - 0.9) + 0.9
    m[:, [0, 2]] *= f[:, None]
    np.testing.assert_allclose(both["size"], m.max(0) - m.min(0), atol=1e-12)
    # GPV-Pose's bb leaves the model points unscaled: bc then loses bb, and the check sees it.
    gpv_bb = {**bb, "model_points": mug["model_points"]}
    assert label_consistency_error(gpv_bb)["size_m"] > 0.005
    lost = BoxCage(p=1.0).apply_numpy(gpv_bb, cage)
    assert np.abs(lost["size"] - both["size"]).max() > 0.005
    assert label_consistency_error(lost)["surface_m"] > 0.005


def test_trap_flare_is_in_the_size():
    bowl = synthetic_sample(np.random.default_rng(2), 2, 128, 256)
    e = np.array([1.0, 1.0, 1.0])
    out = BoxScale(p=1.0, flare=True).apply_numpy(bowl, {"active": True, "e": e, "flare": np.float64(0.2)})
    consistent(out)
    # FS-Net would report size * e; the flared top rim is 20 % wider, and so is the box in x / z.
    assert out["size"][0] > bowl["size"][0] * 1.1 and out["size"][1] == pytest.approx(bowl["size"][1], rel=1e-12)
    assert label_consistency_error({**out, "size": bowl["size"] * e})["size_m"] > 0.005


def test_shape_steps_by_default_take_every_category_of_any_set():
    """The default ``classes`` is every category: ids past NOCS's six (a HouseCat6D tube, 10)
    are deformed too; a named list still limits the step to those NOCS categories."""
    from augment.shape import BoxScale

    step = BoxScale()
    assert step.applies_numpy({"cls_id": 10}) and step.applies_numpy({"cls_id": 1})
    assert not BoxScale(classes=("mug",)).applies_numpy({"cls_id": 10})
