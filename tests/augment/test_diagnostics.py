"""The label-consistency checker (hand-computed errors) and the PNG writers."""
import cv2
import numpy as np
import pytest
import torch

from augment.diagnostics import audit_pipeline, contact_sheet, label_consistency_error, size_distributions, synthetic_mesh, synthetic_sample
from augment.pipeline import build_pipeline
from augment.step import to_batch


def _unit_box_sample():
    m = np.array([[-0.3, -0.4, 0.0], [0.3, 0.4, 0.0], [0.0, 0.0, 0.0]])  # extents (0.6, 0.8, 0): diagonal 1
    t = np.array([0.1, 0.0, 0.8])
    return {"points": 0.5 * m + t, "nocs": m.copy(), "model_points": m, "R": np.eye(3), "t": t, "size": np.array([0.3, 0.4, 0.0])}


def test_errors_are_zero_for_a_consistent_sample_and_hand_computed_otherwise():
    s = _unit_box_sample()
    err = label_consistency_error(s)
    assert set(err) == {"rotation", "points_m", "size_m", "unit_diagonal", "box_centre", "surface_m"}
    assert max(err.values()) < 1e-15
    moved = {**s, "points": s["points"] + [0.0, 0.003, 0.004]}  # 5 mm off
    assert label_consistency_error(moved)["points_m"] == pytest.approx(0.005)
    assert label_consistency_error(moved)["surface_m"] == pytest.approx(0.005)
    wrong_size = {**s, "size": np.array([0.3, 0.45, 0.0])}  # y 5 cm too big; diagonal now 0.54
    err = label_consistency_error(wrong_size)
    d = np.linalg.norm([0.3, 0.45])  # extents (0.6, 0.8) * d = (0.3245, 0.4327): x is 24.5 mm off
    assert err["size_m"] == pytest.approx(max(abs(0.6 * d - 0.3), abs(0.8 * d - 0.45)))
    assert err["size_m"] == pytest.approx(0.0244996, abs=1e-6)
    shifted = {**s, "model_points": s["model_points"] + [0.01, 0.0, 0.0]}
    assert label_consistency_error(shifted)["box_centre"] == pytest.approx(0.01)
    shrunk = {**s, "model_points": s["model_points"] * 0.9}
    assert label_consistency_error(shrunk)["unit_diagonal"] == pytest.approx(0.1)
    not_rotation = {**s, "R": np.diag([1.0, 1.0, -1.0])}
    assert label_consistency_error(not_rotation)["rotation"] == pytest.approx(2.0)


def test_batches_and_lists_take_the_worst_sample():
    rng = np.random.default_rng(0)
    good = [synthetic_sample(rng, c, 32, 64) for c in (1, 6)]
    bad = {**good[1], "points": good[1]["points"] + [0.0, 0.0, 0.01]}
    assert label_consistency_error([good[0], bad])["points_m"] == pytest.approx(0.01)
    assert label_consistency_error(to_batch([good[0], bad], dtype=torch.float64))["points_m"] == pytest.approx(0.01)


def test_audit_pipeline_counts_fired_steps():
    pipe = build_pipeline([{"name": "box_cage", "p": 1.0}, {"name": "pose", "p": 0.0}])
    rng = np.random.default_rng(1)
    rows = audit_pipeline(pipe, [synthetic_sample(rng, c, 32, 64) for c in (2, 3, 6)], rng)
    assert rows[0]["step"] == "box_cage" and rows[0]["fired"] == 2  # bowl and mug only
    assert rows[1] == {"step": "pose", "fired": 0}
    assert rows[0]["size_m"] < 1e-12


def test_synthetic_instances_are_normalised_and_partial():
    for c in range(7):
        mesh = synthetic_mesh(c)
        lo, hi = mesh.bounds
        assert np.abs(lo + hi).max() < 1e-12 and np.linalg.norm(hi - lo) == pytest.approx(1.0)
        s = synthetic_sample(np.random.default_rng(c), c, 256, 256)
        assert max(label_consistency_error(s).values()) < 1e-12
        assert len(np.unique(s["nocs"], axis=0)) < 256  # only the side facing the camera


@pytest.mark.slow  # matplotlib's first figure costs several seconds
def test_pictures_are_written(tmp_path):
    rng = np.random.default_rng(2)
    before = [synthetic_sample(rng, c, 128, 256) for c in range(1, 7)]
    pipe = build_pipeline([{"name": "box_scale", "p": 1.0}, {"name": "box_cage", "p": 1.0}])
    after = [pipe.apply_numpy(s, rng) for s in before]
    for path in (contact_sheet(before, after, tmp_path / "sheet.png"), size_distributions(before, after, tmp_path / "sizes.png")):
        img = cv2.imread(str(path))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
        assert img.std() > 5  # not blank
    size_distributions(to_batch(before), to_batch(after), tmp_path / "sizes_batch.png")
    with pytest.raises(ValueError, match="as many samples"):
        contact_sheet(before, after[:2], tmp_path / "x.png")
