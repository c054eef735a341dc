"""The NOCS metric under a category set other than NOCS: per-category rows and the rotation
error as the minimum over each category's symmetry group."""
from __future__ import annotations

import numpy as np
import pytest

from nocsforge_core.category_set import CategorySet, load_category_set
from nocsforge_core.symmetry import axis_angle
from training.evaluate import evaluate, frame_from_dict
from training.metrics import FrameResult, compute_ap_tables, rot_trans_error


def _RT(R, t, s=0.3):
    RT = np.eye(4)
    RT[:3, :3] = s * R
    RT[:3, 3] = t
    return RT


def _frame(cats, cls, R_pred, source="f"):
    gt = _RT(np.eye(3), [0.0, 0.0, 1.0])
    pred = _RT(R_pred, [0.0, 0.0, 1.0])
    scales = np.array([[0.6, 0.5, 0.6245]])
    return FrameResult(gt_class_ids=[cls], gt_RTs=gt[None], gt_scales=scales, pred_class_ids=[cls],
                       pred_RTs=pred[None], pred_scales=scales, pred_scores=[0.9], source=source,
                       categories=cats)


def test_a_half_turn_of_a_box_is_no_error_under_its_group_and_180_degrees_without():
    boxes = load_category_set("boxes")
    plain = CategorySet(name="plain", categories=[{"name": "box", "id": 1}])
    R = axis_angle((0, 0, 1), np.pi)  # half turn about z: in the box's group
    with_group = compute_ap_tables([_frame(boxes, 1, R)], "aligned")
    without = compute_ap_tables([_frame(plain, 1, R)], "aligned")
    assert with_group.names == ("box", "square_box", "cylinder") and without.names == ("box",)
    assert with_group.table()["5deg2cm"]["box"] == 1.0 and without.table()["5deg2cm"]["box"] == 0.0
    assert with_group.table()["IoU50"]["box"] == 1.0 == without.table()["IoU50"]["box"]
    assert np.isnan(with_group.table()["5deg2cm"]["square_box"])  # no ground truth: left out


def test_rot_trans_error_reads_the_set():
    boxes = load_category_set("boxes")
    pred = _RT(axis_angle((0, 1, 0), np.radians(93)), [0.0, 0.0, 1.0])
    gt = _RT(np.eye(3), [0.0, 0.02, 1.0])
    deg, cm = rot_trans_error(pred, gt, 2, categories=boxes)  # square_box: quarter turns about y
    assert deg == pytest.approx(3.0, abs=1e-6) and cm == pytest.approx(2.0)
    assert rot_trans_error(pred, gt, 1, categories=boxes)[0] == pytest.approx(87.0, abs=1e-6)  # box: half turns
    assert rot_trans_error(pred, gt, 3, categories=boxes)[0] == pytest.approx(0.0, abs=1e-6)   # cylinder


def test_ids_beyond_the_set_are_refused_naming_it():
    house = load_category_set("housecat6d")
    d = {"gt_class_ids": [10], "gt_RTs": _RT(np.eye(3), [0, 0, 1])[None], "gt_scales": [[0.6, 0.5, 0.6245]],
         "pred_class_ids": [11], "pred_RTs": np.zeros((1, 4, 4)), "pred_scales": [[1, 1, 1]], "pred_scores": [1]}
    with pytest.raises(ValueError, match=r"1\.\.10 of category set 'housecat6d'"):
        frame_from_dict(d, "r.pkl", house)
    d["pred_class_ids"] = [10]
    assert frame_from_dict(d, "r.pkl", house).gt_class_ids.tolist() == [10]


def test_evaluate_writes_one_row_per_category_of_the_set(tmp_path):
    house = load_category_set("housecat6d")
    summary = evaluate([_frame(house, 9, np.eye(3))], tmp_path, ["aligned"])
    assert summary["categories"] == list(house.names) and summary["category_set"] == "housecat6d"
    assert summary["methods"]["aligned"]["metrics"]["5deg2cm"]["shoe"] == 1.0
    assert "| shoe |" in (tmp_path / "metrics.md").read_text()
