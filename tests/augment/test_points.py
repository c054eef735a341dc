"""Point augmentation: jitter, outliers, dropout, resampling."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from augment.diagnostics import label_consistency_error, synthetic_sample
from augment.points import Dropout, Jitter, Outliers, resample, resample_indices, resample_sample
from augment.step import from_batch, stack_params, to_batch

SETTINGS = settings(max_examples=30, deadline=None, database=None, derandomize=True)
seeds = st.integers(0, 2**32 - 1)


def test_jitter_statistics_and_clip():
    sample = synthetic_sample(np.random.default_rng(0), 1, 4096, 256)
    out = Jitter(sigma_m=0.002, clip_m=0.003)(sample, np.random.default_rng(1))
    noise = out["points"] - sample["points"]
    assert np.abs(noise).max() <= 0.003 + 1e-12
    assert noise.std() == pytest.approx(0.002 * 0.9, rel=0.1)  # clipping at 1.5 sigma trims ~10 %
    for key in ("nocs", "R", "t", "size"):
        assert out[key] is sample[key]


def test_trap_jitter_does_not_scale_with_camera_coordinates():
    # GPV-Pose's defor_3D_pc scales the noise with the camera-frame coordinates. Here the same
    # seed moves a point by the same metres at 0.5 m and at 5 m.
    near = {"points": np.array([[0.01, 0.02, 0.5]] * 256)}
    far = {"points": near["points"] * 10}
    a = Jitter(p=1.0)(near, np.random.default_rng(9))["points"] - near["points"]
    b = Jitter(p=1.0)(far, np.random.default_rng(9))["points"] - far["points"]
    np.testing.assert_allclose(a, b, atol=1e-15)
    assert a.std() == pytest.approx(0.001, rel=0.15)


@SETTINGS
@given(seed=seeds, sigma=st.floats(0.0, 0.01), clip=st.floats(0.0, 0.02))
def test_jitter_is_bounded_and_leaves_labels(seed, sigma, clip):
    rng = np.random.default_rng(seed)
    sample = synthetic_sample(rng, int(rng.integers(0, 7)), 64, 64)
    out = Jitter(sigma_m=sigma, clip_m=clip)(sample, rng)
    assert np.abs(out["points"] - sample["points"]).max() <= clip + 1e-12
    for key in ("nocs", "model_points", "R", "t", "size"):
        assert out[key] is sample[key]


def test_zero_strength_is_identity():
    sample = synthetic_sample(np.random.default_rng(0), 2, 64, 64)
    for step in (Jitter(sigma_m=0.0), Outliers(p=1.0, min_count=0, max_count=0)):
        out = step(sample, np.random.default_rng(1))
        np.testing.assert_array_equal(out["points"], sample["points"])
        np.testing.assert_array_equal(out["nocs"], sample["nocs"])


@SETTINGS
@given(seed=seeds, centered=st.booleans())
def test_outliers_are_placed_and_labelled(seed, centered):
    rng = np.random.default_rng(seed)
    sample = synthetic_sample(rng, int(rng.integers(1, 7)), 128, 128)
    step = Outliers(p=1.0, centered=centered)
    params = step.draw_numpy(rng, sample)
    out = step.apply_numpy(sample, params)
    moved = np.nonzero(np.any(out["points"] != sample["points"], axis=1))[0]
    assert len(moved) == params["count"] and 1 <= params["count"] <= 10
    rel = (out["points"][moved] - sample["t"]) / (0.6 * sample["size"])
    lo = -0.5 if centered else 0.0
    assert np.all(rel >= lo - 1e-12) and np.all(rel <= lo + 1 + 1e-12)
    # Their NOCS is where they are in the object frame: the pose still maps NOCS to points.
    assert label_consistency_error(out)["points_m"] < 1e-12


@SETTINGS
@given(seed=seeds, mode=st.sampled_from(["random", "occlusion"]), max_ratio=st.floats(0.05, 0.9))
def test_dropout_keeps_rows_aligned(seed, mode, max_ratio):
    rng = np.random.default_rng(seed)
    sample = synthetic_sample(rng, int(rng.integers(1, 7)), 256, 128)
    sample["choose"] = np.arange(256)
    step = Dropout(p=1.0, max_ratio=max_ratio, mode=mode)
    params = step.draw_numpy(rng, sample)
    out = step.apply_numpy(sample, params)
    assert out["points"].shape == sample["points"].shape
    # Every row is a copy of one input row, with its own NOCS and pixel index; kept rows stay put.
    np.testing.assert_array_equal(out["points"], sample["points"][out["choose"]])
    np.testing.assert_array_equal(out["nocs"], sample["nocs"][out["choose"]])
    kept = out["choose"] == np.arange(256)
    assert kept.any() and set(out["choose"][~kept]) <= set(np.nonzero(kept)[0])
    if mode == "random":  # each point dropped with probability `ratio`
        assert abs((~kept).mean() - params["ratio"]) < 0.15
    else:  # nothing beyond the cut survives
        proj = sample["points"] @ params["direction"]
        cut = proj.min() + (1 - params["ratio"]) * (proj.max() - proj.min())
        assert (out["points"] @ params["direction"]).max() <= cut + 1e-12
    assert label_consistency_error(out)["points_m"] < 1e-12


def test_dropout_zero_ratio_is_identity():
    sample = synthetic_sample(np.random.default_rng(0), 3, 64, 64)
    out = Dropout(p=1.0, max_ratio=0.0)(sample, np.random.default_rng(0))
    np.testing.assert_array_equal(out["points"], sample["points"])


@pytest.mark.parametrize("n_in,n", [(100, 64), (64, 64), (10, 64)])
def test_resample_keeps_nocs_aligned(n_in, n):
    rng = np.random.default_rng(n_in)
    pts, nocs = rng.random((n_in, 3)), rng.random((n_in, 3))
    p2, n2 = resample(pts, n, np.random.default_rng(1), nocs)
    idx = resample_indices(n_in, n, np.random.default_rng(1))
    np.testing.assert_array_equal(p2, pts[idx])
    np.testing.assert_array_equal(n2, nocs[idx])
    if n_in >= n:
        assert len(np.unique(idx)) == n
    else:
        assert set(idx.tolist()) == set(range(n_in))  # every observed point kept
    s = resample_sample({"points": pts, "nocs": nocs, "choose": np.arange(n_in)}, n, np.random.default_rng(1))
    np.testing.assert_array_equal(s["choose"], idx)
    with pytest.raises(ValueError, match="at least one point"):
        resample(np.zeros((0, 3)), 4, rng)
    with pytest.raises(ValueError, match="aligned array 0 has 3 rows"):
        resample(pts, 4, rng, nocs[:3])


def test_float32_samples_stay_float32():
    sample = synthetic_sample(np.random.default_rng(0), 2, 64, 64)
    sample = {k: v.astype(np.float32) if isinstance(v, np.ndarray) else v for k, v in sample.items()}
    for step in (Jitter(), Outliers(p=1.0), Dropout(p=1.0)):
        out = step(sample, np.random.default_rng(0))
        assert out["points"].dtype == np.float32 and out["nocs"].dtype == np.float32


@pytest.mark.parametrize(
    "step", [Jitter(), Jitter(p=0.5), Outliers(p=1.0), Outliers(p=0.5, centered=True), Dropout(p=1.0), Dropout(p=0.5, mode="occlusion", max_ratio=0.5)], ids=repr
)
def test_torch_path_agrees_with_numpy(step):
    rng = np.random.default_rng(8)
    samples = [synthetic_sample(rng, c, 128, 64) for c in [1, 2, 3, 4, 5, 6, 2, 6, 0]]
    for i, s in enumerate(samples):
        s["choose"] = np.arange(128) + 1000 * i
    params = [step.draw_numpy(rng, s) for s in samples]
    expected = [step.apply_numpy(s, p) for s, p in zip(samples, params)]
    batch = to_batch(samples, dtype=torch.float64)
    batch["choose"] = torch.as_tensor(np.stack([s["choose"] for s in samples]))
    out = step.apply_torch(batch, stack_params(params))
    got = from_batch(out)
    for e, g in zip(expected, got, strict=True):
        for key in ("points", "nocs", "choose"):
            np.testing.assert_allclose(g[key], e[key], atol=1e-12, err_msg=key)


def test_torch_draws_repeat_with_the_seed():
    batch = to_batch([synthetic_sample(np.random.default_rng(i), 2, 64, 64) for i in range(8)])
    for step in (Jitter(), Outliers(p=0.5), Dropout()):
        a = step.apply_torch(batch, step.draw_torch(torch.Generator().manual_seed(5), batch))
        b = step.apply_torch(batch, step.draw_torch(torch.Generator().manual_seed(5), batch))
        assert torch.equal(a["points"], b["points"])
        assert not torch.equal(a["points"], batch["points"])
