"""Tests of training.evaluate: reading NOCS results pickles, the outputs, the CLI."""
from __future__ import annotations

import argparse
import json
import math
import pickle

import numpy as np
import pytest
from matplotlib.image import imread

from nocsforge import cli
from nocsforge_core.geometry import make_RT, rotation_y
from training.evaluate import (ResultsFormatError, _rounded, add_arguments, evaluate, load_results, run)
from training.metrics import compute_ap_tables, depth_error_table

SIZE = (np.array([0.5, 0.6, 0.62]) / np.linalg.norm([0.5, 0.6, 0.62])).astype(np.float32)
GT = make_RT(rotation_y(0.3), np.array([0.0, 0.05, 0.9]), 0.2).astype(np.float32)
TURN = np.eye(4, dtype=np.float32)
TURN[:3, :3] = rotation_y(np.radians(36))


def spd_dict(gt, pred, hv_key="gt_handle_visibility"):
    """An SPD-style results dict: gt (cls, RT, scales, handle), pred (cls, RT, scales, score);
    float32 arrays and 2D boxes as in the published pickles."""
    d = {
        "gt_class_ids": np.array([g[0] for g in gt], dtype=np.int32),
        "gt_bboxes": np.zeros((len(gt), 4), dtype=np.int32),
        "gt_RTs": np.array([g[1] for g in gt], dtype=np.float32).reshape(-1, 4, 4),
        "gt_scales": np.array([g[2] for g in gt], dtype=np.float32).reshape(-1, 3),
        "pred_class_ids": np.array([p[0] for p in pred], dtype=np.int32),
        "pred_bboxes": np.zeros((len(pred), 4), dtype=np.int32),
        "pred_scores": np.array([p[3] for p in pred], dtype=np.float32),
        "pred_RTs": np.array([p[1] for p in pred], dtype=np.float32) if pred else np.zeros(0),
        "pred_scales": np.array([p[2] for p in pred], dtype=np.float32) if pred else np.zeros(0),
    }
    if hv_key:
        d[hv_key] = np.array([g[3] for g in gt], dtype=np.int32)
    return d


def write_results(folder):
    """Three frames with hand-known AP (corrected IoU):
    camera: 1 ground truth, predictions .9 at 0.7 x size (IoU .343), .8 and .7 exact ->
      IoU25 1, IoU50 0.5, every pose metric 1 (only .9 passes the IoU 0.1 gate, exact pose);
    bottle: exact up to 36 deg about y -> 1 everywhere; mug, handle hidden (via the
    `handle_visibility` key, in a list pickle), same turn -> 1; laptop: not detected -> 0."""
    folder.mkdir(parents=True, exist_ok=True)
    far = make_RT(rotation_y(1.0), np.array([0.3, 0.0, 1.2]), 0.25)
    frame0 = spd_dict(
        gt=[(3, GT, SIZE, 1), (1, far, SIZE, 1)],
        pred=[(3, GT, 0.7 * SIZE, 0.9), (3, GT, SIZE, 0.8), (3, GT, SIZE, 0.7), (1, far @ TURN, SIZE, 0.95)])
    frame1 = [spd_dict(gt=[(6, GT, SIZE, 0)], pred=[(6, GT @ TURN, SIZE, 0.6)], hv_key="handle_visibility")]
    frame2 = spd_dict(gt=[(5, far, SIZE, 1)], pred=[], hv_key=None)
    for name, content in (("results_real_test_scene_1_0000.pkl", frame0),
                          ("results_real_test_scene_1_0001.pkl", frame1),
                          ("scene_2/results_real_test_scene_2_0000.pkl", frame2)):
        (folder / name).parent.mkdir(exist_ok=True)
        with open(folder / name, "wb") as f:
            pickle.dump(content, f)
    (folder / "notes.txt").write_text("not a result")
    with open(folder / "mrcnn_0000.pkl", "wb") as f:  # other pickles are not results
        pickle.dump({"class_ids": [1]}, f)
    return folder


def cli_args(*argv):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args([str(a) for a in argv])


def test_load_results_reads_spd_pickles(tmp_path):
    frames = load_results(write_results(tmp_path / "res"))
    assert len(frames) == 3
    assert frames[0].source.endswith("results_real_test_scene_1_0000.pkl")
    assert frames[1].source.endswith("results_real_test_scene_1_0001.pkl[0]")
    assert frames[1].gt_handle_visibility.tolist() == [False]  # read from `handle_visibility`
    assert frames[2].pred_RTs.shape == (0, 4, 4) and frames[2].gt_handle_visibility.tolist() == [True]
    # Single files and lists of paths work too, in the given order.
    again = load_results([tmp_path / "res" / "results_real_test_scene_1_0001.pkl"])
    assert len(again) == 1 and again[0].gt_class_ids.tolist() == [6]


def test_run_writes_json_markdown_png(tmp_path, capsys):
    res = write_results(tmp_path / "res")
    assert run(cli_args(res, "--out", tmp_path / "out")) == 0
    out = tmp_path / "out"
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["num_frames"] == 3 and summary["iou_methods"] == ["legacy", "aligned", "oriented"]
    assert summary["num_gt"] == {"bottle": 1, "bowl": 0, "camera": 1, "can": 0, "laptop": 1, "mug": 1}
    for method in ("aligned", "oriented"):
        m = summary["methods"][method]["metrics"]
        assert m["IoU25"]["camera"] == 1.0 and m["IoU50"]["camera"] == 0.5
        assert m["IoU75"]["bottle"] == 1.0 and m["IoU75"]["mug"] == 1.0 and m["IoU25"]["laptop"] == 0.0
        assert m["IoU50"]["bowl"] is None  # no ground truth
        assert m["IoU50"]["mean"] == pytest.approx((0.5 + 1 + 1 + 0) / 4)
        assert m["5deg2cm"]["camera"] == 1.0 and m["5deg2cm"]["mean"] == pytest.approx(0.75)
    # The JSON holds what compute_ap_tables gives, curves included.
    legacy = compute_ap_tables(load_results(res), "legacy")
    curves = summary["methods"]["legacy"]["curves"]
    np.testing.assert_allclose(np.array(curves["iou"]["ap"]["camera"], float), legacy.iou_ap[2], atol=1e-6)
    assert len(curves["degrees"]["thresholds"]) == 61 and curves["degrees"]["at_cm"] == 100
    assert len(curves["cm"]["thresholds"]) == 21 and curves["cm"]["at_degrees"] == 360
    assert summary["methods"]["legacy"]["metrics"]["IoU50"]["mean"] == pytest.approx(legacy.iou_at(0.5)[-1])
    # Markdown: one labelled table per method, percent values.
    md = (out / "metrics.md").read_text()
    assert "## IoU: legacy - legacy IoU (NOCS compute_3d_iou_new" in md
    assert "## IoU: aligned - corrected IoU" in md and "## IoU: oriented - exact oriented-box IoU" in md
    assert "| camera | 100.0 | 50.0 | 50.0 | 100.0 |" in md and "| bowl | - | - |" in md
    # The depth errors of the predictions that point at an object, as training.metrics computes them.
    assert summary["depth"] == json.loads(json.dumps(_rounded(depth_error_table(load_results(res)))))
    assert "## Depth of the predictions that point at an object" in md and "| bowl | 0 | 0 | - |" in md
    img = imread(out / "ap_curves.png")
    assert img.shape[0] == 990 and img.shape[1] == 1100  # 3 methods x (IoU, deg, cm) panels
    # The same tables in one self-contained page, the curves embedded (and not linked from metrics.md).
    page = (out / "metrics.html").read_text()
    assert "<h2>IoU: aligned - corrected IoU" in page and "<td>camera</td><td>100.0</td><td>50.0</td>" in page
    assert page.count("data:image/png;base64,") == 1 and "ap_curves.png" not in md
    printed = capsys.readouterr().out
    assert "3 frames, 4 ground truths, 5 predictions" in printed and "aligned" in printed


def test_outputs_are_deterministic_and_default_folder(tmp_path):
    res = write_results(tmp_path / "res")
    frames = load_results(res)
    evaluate(frames, tmp_path / "a", ["legacy", "aligned"])
    evaluate(frames, tmp_path / "b", ["legacy", "aligned"])
    for name in ("metrics.json", "metrics.md", "metrics.html", "ap_curves.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert run(cli_args(res, "--iou", "aligned")) == 0
    summary = json.loads((res / "evaluation" / "metrics.json").read_text())
    assert summary["iou_methods"] == ["aligned"]


def test_nocsforge_cli_entry(tmp_path):
    res = write_results(tmp_path / "res")
    assert cli.main(["evaluate", str(res), "--out", str(tmp_path / "o"), "--iou", "legacy,oriented"]) == 0
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["iou_methods"] == ["legacy", "oriented"]


def test_bad_inputs_are_named(tmp_path, capsys):
    res = write_results(tmp_path / "res")
    broken = spd_dict(gt=[(3, GT, SIZE, 1)], pred=[(3, GT, SIZE, 0.5)])
    del broken["pred_scores"]
    with open(res / "results_bad_0000.pkl", "wb") as f:
        pickle.dump(broken, f)
    with pytest.raises(ResultsFormatError, match=r"results_bad_0000\.pkl: missing key 'pred_scores'"):
        load_results(res)
    assert run(cli_args(res)) == 2
    err = capsys.readouterr().err
    assert "results_bad_0000.pkl" in err and "'pred_scores'" in err

    shaped = spd_dict(gt=[(3, GT, SIZE, 1)], pred=[(3, GT, SIZE, 0.5)])
    shaped["pred_RTs"] = shaped["pred_RTs"][:, :3]
    with open(tmp_path / "results_shape.pkl", "wb") as f:
        pickle.dump(shaped, f)
    with pytest.raises(ResultsFormatError, match=r"results_shape\.pkl: 'pred_RTs' has shape \(1, 3, 4\); expected \(1, 4, 4\)"):
        load_results(tmp_path / "results_shape.pkl")
    zero_based = spd_dict(gt=[(0, GT, SIZE, 1)], pred=[])
    with open(tmp_path / "results_ids.pkl", "wb") as f:
        pickle.dump(zero_based, f)
    with pytest.raises(ResultsFormatError, match="gt_class_ids.*1-based"):
        load_results(tmp_path / "results_ids.pkl")
    (tmp_path / "results_junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(ResultsFormatError, match=r"results_junk\.pkl: not a readable pickle"):
        load_results(tmp_path / "results_junk.pkl")
    with open(tmp_path / "results_str.pkl", "wb") as f:
        pickle.dump("text", f)
    with pytest.raises(ResultsFormatError, match="holds a str; expected a dict"):
        load_results(tmp_path / "results_str.pkl")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty: no results_\*\.pkl files"):
        load_results(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="no such results file or folder"):
        load_results(tmp_path / "missing")
    assert run(cli_args(tmp_path / "empty", "--iou", "legacy,exact")) == 2
    assert "unknown IoU method(s) ['exact']" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no frames"):
        evaluate([], tmp_path / "x")


def test_nan_free_json(tmp_path):
    # Classes without ground truth are null, never NaN (strict JSON parsers reject NaN).
    res = write_results(tmp_path / "res")
    evaluate(load_results(res), tmp_path / "o", ["legacy"])
    text = (tmp_path / "o" / "metrics.json").read_text()
    assert "NaN" not in text
    values = json.loads(text)["methods"]["legacy"]["curves"]["iou"]["ap"]["can"]
    assert all(v is None for v in values) and not any(isinstance(v, float) and math.isnan(v) for v in values)


# (layout: file name -> image_path, or a list of them for a list pickle; expected: the number of
# frames, or the (later, earlier) entries an error names, in sorted file order)
_DUPLICATES = [
    ("stale copy", {"results_a.pkl": "scene_1/0000", "old/results_a.pkl": "scene_1/0000"},
     ("results_a.pkl", "old/results_a.pkl")),
    ("two names", {"results_0.pkl": "scene_1/0000", "results_1.pkl": "scene_1/0000"},
     ("results_1.pkl", "results_0.pkl")),
    ("inside a list", {"results_l.pkl": ["scene_1/0000", "scene_1/0000"]}, ("results_l.pkl[1]", "results_l.pkl[0]")),
    ("distinct frames", {"results_0.pkl": "scene_1/0000", "results_1.pkl": "scene_1/0001"}, 2),
]


@pytest.mark.parametrize("name,layout,expected", _DUPLICATES, ids=[c[0] for c in _DUPLICATES])
def test_one_result_per_image_path(tmp_path, name, layout, expected):
    res = tmp_path / "res"
    for file, images in layout.items():
        one = lambda image: {**spd_dict(gt=[(3, GT, SIZE, 1)], pred=[(3, GT, SIZE, 0.9)]), "image_path": image}
        content = [one(i) for i in images] if isinstance(images, list) else one(images)
        (res / file).parent.mkdir(parents=True, exist_ok=True)
        (res / file).write_bytes(pickle.dumps(content))
    if isinstance(expected, int):
        assert len(load_results(res)) == expected
        return
    with pytest.raises(ResultsFormatError) as err:
        load_results(res)
    later, earlier = expected
    assert str(err.value) == (f"{res / later}: image_path 'scene_1/0000' is also in {res / earlier}; the evaluation "
                              f"counts each frame once (remove the stale results file)")


def test_the_same_file_named_twice_is_read_once(tmp_path):
    res = write_results(tmp_path / "res")
    assert len(load_results([res, res / "results_real_test_scene_1_0000.pkl"])) == 3


_NONFINITE = [("nan pose", "pred_RTs", np.nan, 1), ("inf size", "pred_scales", np.inf, 1), ("finite", None, 0, 0)]


@pytest.mark.parametrize("name,key,value,count", _NONFINITE, ids=[c[0] for c in _NONFINITE])
def test_nonfinite_predictions_warn_and_miss(tmp_path, capsys, name, key, value, count):
    d = spd_dict(gt=[(3, GT, SIZE, 1)], pred=[(3, GT, SIZE, 0.9), (3, GT, SIZE, 0.8)])
    if key:
        d[key][0, 0] = value
    (tmp_path / "results_x.pkl").write_bytes(pickle.dumps(d))
    frames = load_results(tmp_path)
    err = capsys.readouterr().err
    if count:
        assert err == f"warning: {tmp_path / 'results_x.pkl'}: {count} prediction(s) with a NaN or infinite " \
                      f"pose or size, counted as misses\n"
    else:
        assert err == ""
    assert frames[0].valid_pred.tolist() == [not count, True]
