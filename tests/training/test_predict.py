"""``nocsforge predict`` and the trivial predictor: the files the evaluator reads, exact
ground truth, the oracle ceiling, the Umeyama path and determinism."""
from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from nocsforge_core.geometry import make_RT
from training.evaluate import evaluate, load_results
from training.predict import main, predict_split, results_name
from nocsforge_readers import open_dataset
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.models import ScaleBlindOracle, TrivialPredictor, category_means
from training.metrics.iou import box_corners_cam


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data")
    frames = [render_frame(demo_objects(v)) for v in range(6)]
    return write_nocsforge_dataset(root, {"train": frames[:4], "val": frames[4:]})


class Oracle(torch.nn.Module):
    """Returns the batch's own labels: the ceiling any predictor is measured against."""

    def forward(self, batch):
        return {"R": batch["R"], "t": batch["t"], "size": batch["size"], "nocs": batch["nocs"]}


def test_results_hold_exact_ground_truth_and_the_evaluator_reads_them(tmp_path, dataset):
    paths = predict_split(Oracle(), dataset, tmp_path / "pred", split="val", n_points=64, progress=False)
    assert [p.name for p in paths] == ["results_val_00000_0000.pkl", "results_val_00000_0001.pkl"]
    index = open_dataset(dataset, "nocsforge", "val")
    objects = [o for o in demo_objects(4) if o.cls_id]
    with open(paths[0], "rb") as f:
        res = pickle.load(f)
    assert res["image_path"] == index.frame_ids[0] == "val/00000/0000"
    assert res["gt_class_ids"].tolist() == [o.cls_id for o in objects] == res["pred_class_ids"].tolist()
    for k, o in enumerate(objects):
        np.testing.assert_allclose(res["gt_RTs"][k], make_RT(o.R, o.t, o.s), atol=1e-9)
        np.testing.assert_allclose(res["gt_scales"][k], o.extents, atol=1e-9)
    assert res["gt_handle_visibility"].tolist() == [1, 1, 0]  # the fixture mug hides its handle
    assert res["pred_bboxes"].shape == res["gt_bboxes"].shape == (3, 4) and res["pred_scores"].tolist() == [1, 1, 1]
    # The evaluator reads the folder; the oracle scores 100 % everywhere.
    frames = load_results(tmp_path / "pred")
    assert len(frames) == 2
    table = evaluate(frames, tmp_path / "eval", iou_methods=["aligned"])
    text = json.dumps(table)
    assert "5deg2cm" in text
    from training.metrics import compute_ap_tables

    ap = compute_ap_tables(frames, "aligned").table()
    assert ap["5deg2cm"]["mean"] == pytest.approx(1.0) and ap["IoU75"]["mean"] == pytest.approx(1.0)


def test_umeyama_pose_from_nocs_recovers_the_pose(tmp_path, dataset):
    paths = predict_split(Oracle(), dataset, tmp_path / "pred", split="val", n_points=256, pose_source="nocs",
                          progress=False)
    assert len(paths) == 2  # the val split's two frames
    for path in paths:
        with open(path, "rb") as f:
            res = pickle.load(f)
        # The NOCS map is 8-bit and depth is in mm: the fit is exact up to that quantisation.
        np.testing.assert_allclose(res["pred_RTs"][:, :3, 3], res["gt_RTs"][:, :3, 3], atol=3e-3)
        np.testing.assert_allclose(res["pred_RTs"][:, :3, :3], res["gt_RTs"][:, :3, :3], atol=0.03)


def test_trivial_predictor_is_mean_size_centroid_and_mean_rotation():
    R = Rotation.from_euler("x", [[10], [20], [30]], degrees=True).as_matrix()
    sizes = np.array([[0.1, 0.2, 0.1], [0.2, 0.3, 0.2], [0.3, 0.1, 0.3]])
    cls = np.array([1, 1, 3])
    mean_size, mean_R = category_means(cls, sizes, R)
    np.testing.assert_allclose(mean_size[1], [0.15, 0.25, 0.15])
    np.testing.assert_allclose(mean_size[3], [0.3, 0.1, 0.3])
    np.testing.assert_allclose(mean_R[1], Rotation.from_euler("x", 15, degrees=True).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(mean_R[2], np.eye(3))  # no bowls: identity
    pred = TrivialPredictor().fit(cls, sizes, R)
    points = torch.tensor([[[0.0, 0, 1], [0.2, 0, 1], [0.1, 0.3, 1.3]]])
    out = pred({"points": points, "cls_id": torch.tensor([3])})
    np.testing.assert_allclose(out["t"][0].numpy(), [0.1, 0.1, 1.1], atol=1e-6)
    np.testing.assert_allclose(out["size"][0].numpy(), [0.3, 0.1, 0.3], atol=1e-6)
    np.testing.assert_allclose(out["R"][0].numpy(), R[2], atol=1e-6)
    assert torch.equal(TrivialPredictor("identity").fit(cls, sizes, R)({"points": points, "cls_id": torch.tensor([3])})["R"][0],
                       torch.eye(3))
    with pytest.raises(ValueError, match="class ids must lie in 1..6"):
        category_means(np.array([0]), np.ones((1, 3)))
    with pytest.raises(ValueError, match="rotation must be"):
        TrivialPredictor("median")


def test_cli_trivial_is_deterministic_and_documents_itself(tmp_path, dataset):
    args = ["--data", str(dataset), "--split", "val", "--model", "trivial", "--no-progress", "--n-points", "128"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    name = results_name("val/00000/0001")
    assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    info = json.loads((tmp_path / "a" / "predict.json").read_text())
    assert info["model"] == "trivial" and info["frames"] == 2 and "oracle" in info["detections"]
    with open(tmp_path / "a" / name, "rb") as f:
        res = pickle.load(f)
    # Trivial: every prediction's translation is the mean of the sampled points -- off the
    # true centre, which lies inside the object behind its visible surface.
    err = np.linalg.norm(res["pred_RTs"][:, :3, 3] - res["gt_RTs"][:, :3, 3], axis=1)
    assert np.all(err > 1e-3) and np.all(err < 0.1)


def test_cli_trivial_fit_data_fits_on_another_folder(tmp_path, dataset):
    """--fit-data: the floor of a test folder fitted on a training folder equals the floor of one
    folder holding that training split and those test frames."""
    other = [render_frame(demo_objects(v)) for v in (10, 11)]
    val = [render_frame(demo_objects(v)) for v in (4, 5)]  # the frames of dataset's val split
    fit = write_nocsforge_dataset(tmp_path / "fit", {"train": other})
    merged = write_nocsforge_dataset(tmp_path / "merged", {"train": other, "val": val})
    args = ["--split", "val", "--model", "trivial", "--no-progress", "--n-points", "128"]
    assert main(["--data", str(dataset), "--fit-data", str(fit)] + args + ["--out", str(tmp_path / "a")]) == 0
    assert main(["--data", str(merged)] + args + ["--out", str(tmp_path / "b")]) == 0
    assert main(["--data", str(dataset)] + args + ["--out", str(tmp_path / "c")]) == 0
    name = results_name("val/00000/0001")
    a, b, c = (pickle.loads((tmp_path / k / name).read_bytes()) for k in "abc")
    assert np.array_equal(a["pred_scales"], b["pred_scales"]) and np.array_equal(a["pred_RTs"], b["pred_RTs"])
    assert not np.array_equal(a["pred_RTs"], c["pred_RTs"])  # fitted on the other frames, not dataset's train
    assert json.loads((tmp_path / "a" / "predict.json").read_text())["fit_data"] == str(fit)


def test_cli_trivial_box_is_rgb_only_apparent_size_depth_on_the_box_ray(tmp_path, dataset):
    """--trivial-translation box (the floor of an RGB-only model): each prediction's depth times
    its box's longer edge over f is the median of that over the category's train instances, and
    the translation lies on the ray through the box centre; predicted on the train split itself,
    a category's median instance gets its own depth back."""
    out = tmp_path / "box"
    assert main(["--data", str(dataset), "--split", "train", "--model", "trivial", "--trivial-translation", "box",
                 "--no-progress", "--n-points", "64", "--out", str(out)]) == 0
    assert json.loads((out / "predict.json").read_text())["translation"] == "box"
    K = open_dataset(dataset, "auto", "train").K
    f = (K[0, 0] + K[1, 1]) / 2
    rows = []
    for path in sorted(out.glob("results_*.pkl")):
        with open(path, "rb") as fh:
            res = pickle.load(fh)
        for k, cls in enumerate(res["pred_class_ids"]):
            g = int(np.flatnonzero((res["gt_bboxes"] == res["pred_bboxes"][k]).all(1))[0])
            y1, x1, y2, x2 = res["pred_bboxes"][k].astype(float)
            side = max(y2 - y1, x2 - x1)
            t, t_gt = res["pred_RTs"][k][:3, 3], res["gt_RTs"][g][:3, 3]
            u, v = (x1 + x2) / 2 - 0.5, (y1 + y2) / 2 - 0.5
            np.testing.assert_allclose(t[:2] / t[2], [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], atol=1e-5)
            rows.append((cls, t[2] * side / f, t_gt[2] * side / f, t[2], t_gt[2]))
    rows = np.array(rows)
    assert len(rows) >= 4
    for cls in np.unique(rows[:, 0]):
        sel = rows[rows[:, 0] == cls]
        np.testing.assert_allclose(sel[:, 1], np.median(sel[:, 2]), rtol=1e-5)
        if len(sel) % 2:  # an odd count: the median instance is predicted at its own depth
            assert np.min(np.abs(sel[:, 3] - sel[:, 4])) < 1e-5
    with pytest.raises(ValueError, match="apparent sizes"):
        TrivialPredictor(translation="box").fit(np.array([1]), np.ones((1, 3)), np.eye(3)[None])
    with pytest.raises(ValueError, match="translation must be one of"):
        TrivialPredictor(translation="depth")


def test_scale_blind_oracle_is_the_ground_truth_rescaled_about_the_camera_centre():
    """Rotation exact, t and size times k = d_c / ||size||; an instance of the category's mean
    diagonal comes back unchanged."""
    sizes = np.array([[0.1, 0.2, 0.1], [0.2, 0.4, 0.2], [0.3, 0.1, 0.3]])
    oracle = ScaleBlindOracle().fit(np.array([1, 1, 3]), sizes)
    d1 = (np.linalg.norm(sizes[0]) + np.linalg.norm(sizes[1])) / 2
    assert oracle.diagonal[1].item() == pytest.approx(d1) and oracle.diagonal[3].item() == pytest.approx(np.linalg.norm(sizes[2]))
    R = torch.tensor(Rotation.from_euler("xyz", [[10, 40, -20], [0, 90, 0]], degrees=True).as_matrix(), dtype=torch.float64)
    batch = {"R": R, "t": torch.tensor([[0.1, -0.2, 0.9], [0.0, 0.1, 1.4]], dtype=torch.float64),
             "size": torch.tensor([[0.1, 0.2, 0.1], [0.3, 0.1, 0.3]], dtype=torch.float64), "cls_id": torch.tensor([1, 3])}
    out = oracle(batch)
    k = d1 / np.linalg.norm([0.1, 0.2, 0.1])
    assert torch.equal(out["R"], R)
    np.testing.assert_allclose(out["t"][0].numpy(), k * np.array([0.1, -0.2, 0.9]))
    np.testing.assert_allclose(out["size"][0].numpy(), k * np.array([0.1, 0.2, 0.1]))
    np.testing.assert_allclose(out["t"][1].numpy(), [0.0, 0.1, 1.4])  # the class's only instance: k = 1
    gained = ScaleBlindOracle(1.1).fit(np.array([1, 1, 3]), sizes)(batch)
    np.testing.assert_allclose(gained["t"].numpy(), 1.1 * out["t"].numpy())
    with pytest.raises(ValueError, match="positive"):
        ScaleBlindOracle(0.0)


def test_cli_scale_blind_boxes_project_onto_the_ground_truth(tmp_path, dataset, capsys):
    """Every predicted box corner projects to the pixel of the ground truth's corner (a pinhole
    image cannot tell the scale), while the depth is off by the size guess."""
    out = tmp_path / "sb"
    assert main(["--data", str(dataset), "--split", "val", "--model", "scale-blind", "--scale-gain", "1.2",
                 "--no-progress", "--n-points", "32", "--out", str(out)]) == 0
    info = json.loads((out / "predict.json").read_text())
    assert info["model"] == "scale-blind" and info["scale_gain"] == 1.2
    ratios = []
    for frame in load_results(out):
        assert len(frame.pred_class_ids) == len(frame.gt_class_ids) > 0
        pred = box_corners_cam(frame.pred_RTs, frame.pred_scales)
        gt = box_corners_cam(frame.gt_RTs, frame.gt_scales)
        # float32 labels in the batch: 1e-6 in normalised coordinates is ~1e-3 px
        np.testing.assert_allclose(pred[..., :2] / pred[..., 2:], gt[..., :2] / gt[..., 2:], atol=1e-6)
        ratios.append(frame.pred_RTs[:, 2, 3] / frame.gt_RTs[:, 2, 3])
    assert not np.allclose(np.concatenate(ratios), 1.0)
    assert main(["--data", str(dataset), "--model", "scale-blind", "--scale-gain", "-1", "--no-progress",
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("nocsforge predict: scale gain must be a positive number") and "\n" not in err


def test_few_pixel_instances_stay_in_the_ground_truth_unpredicted(tmp_path, dataset):
    paths = predict_split(Oracle(), dataset, tmp_path / "pred", split="val", n_points=32,
                          min_pixels=10**7, progress=False)
    with open(paths[0], "rb") as f:
        res = pickle.load(f)
    assert len(res["gt_class_ids"]) == 3 and len(res["pred_class_ids"]) == 0
    assert res["pred_RTs"].shape == (0, 4, 4)
    assert load_results(paths[0])[0].pred_RTs.shape == (0, 4, 4)


def test_cli_errors(tmp_path, dataset, capsys):
    assert main(["--data", str(dataset), "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    torch.save({"weights": 1}, tmp_path / "other.pt")
    assert main(["--data", str(dataset), "--checkpoint", str(tmp_path / "other.pt"), "--out", str(tmp_path / "o")]) == 2
    assert "not a nocsforge training checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_predicts_with_a_trained_checkpoint(tmp_path, dataset):
    from training.config import parse_config
    from training.loop import train

    cfg = parse_config({
        "seed": 0, "device": "cpu", "threads": 1, "out_dir": str(tmp_path / "run"),
        "data": {"train": [{"layout": "nocsforge", "root": str(dataset), "split": "train"}],
                 "n_points": 96, "n_model_points": 0, "batch_size": 4},
        "model": {"name": "baseline", "params": {"n_sample": 32, "width": 8, "centres": [8, 4],
                                                  "neighbours": [4, 4], "embed_dim": 2, "nocs_head": True}},
        "schedule": {"epochs": 1}, "log": {"progress": False, "tensorboard": False},
    })
    train(cfg)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    for source in ("direct", "nocs"):
        out = tmp_path / f"pred_{source}"
        assert main(["--data", str(dataset), "--checkpoint", str(ckpt), "--out", str(out), "--no-progress",
                     "--pose-source", source]) == 0
        info = json.loads((out / "predict.json").read_text())
        assert info["n_points"] == 96 and info["pose_source"] == source  # the checkpoint's n_points
        frames = load_results(out)
        assert len(frames) == 2 and all(len(f.pred_class_ids) == 3 and f.valid_pred.all() for f in frames)



def _tiny_checkpoint_state():
    from nocsforge_testing import TINY_MODEL
    from training.models import build_model

    torch.manual_seed(0)
    model = build_model("baseline", TINY_MODEL)
    return {"model": model.state_dict(), "model_name": "baseline", "model_params": dict(TINY_MODEL),
            "config": {"model": {"name": "baseline", "params": dict(TINY_MODEL)}, "data": {"n_points": 64}}}


def _first_weight(state):
    return next(k for k, v in state["model"].items() if v.ndim >= 1)


# (case, how to spoil a good checkpoint, what the one-line error says after the file name)
_BAD_CHECKPOINTS = [
    ("unknown model", lambda s: s.update(model_name="nope"), "the checkpoint names the model 'nope'; expected one of"),
    ("config names another model", lambda s: s["config"]["model"].update(name="sgpa"),
     "the checkpoint's config names the model 'sgpa' but its weights are of 'baseline'"),
    ("weights of another model", lambda s: (s.update(model_name="sgpa"), s["config"]["model"].update(name="sgpa")),
     "model_params do not fit the 'sgpa' model"),
    ("bad params", lambda s: s["model_params"].update(width="wide"), "model_params do not fit the 'baseline' model"),
    ("wrong shape", lambda s: s["model"].update({_first_weight(s): torch.zeros(3, 2)}),
     "has shape (3, 2); the 'baseline' model built from the checkpoint's model_params expects"),
    ("missing weight", lambda s: s["model"].pop(_first_weight(s)), "the weights lack key"),
    ("extra weight", lambda s: s["model"].update(extra=torch.zeros(1)), "the weights have an unexpected key 'extra'"),
]


@pytest.mark.parametrize("case,spoil,says", _BAD_CHECKPOINTS, ids=[c[0] for c in _BAD_CHECKPOINTS])
def test_cli_bad_checkpoints_are_one_line_errors(tmp_path, dataset, capsys, case, spoil, says):
    state = _tiny_checkpoint_state()
    spoil(state)
    ckpt = tmp_path / "spoiled.pt"
    torch.save(state, ckpt)
    assert main(["--data", str(dataset), "--checkpoint", str(ckpt), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"nocsforge predict: {ckpt}: ") and says in err and err.count("\n") == 1, err


def test_model_param_overrides_a_test_time_setting_and_refuses_what_changes_the_weights(tmp_path, dataset, capsys):
    from training.inference import load_checkpoint
    from training.predict import parse_model_params

    ckpt = tmp_path / "tiny.pt"
    torch.save(_tiny_checkpoint_state(), ckpt)
    assert parse_model_params(["refine_iters=0", "extent_quantile=1.0", "box_ray=false"]) == \
        {"refine_iters": 0, "extent_quantile": 1.0, "box_ray": False}
    # a loss weight does not change the weights: the override reaches the built model
    assert load_checkpoint(ckpt, params_override={"w_rot": 2.5}).model.config.w_rot == 2.5
    assert load_checkpoint(ckpt).model.config.w_rot == 1.0
    out = tmp_path / "pred"
    assert main(["--data", str(dataset), "--checkpoint", str(ckpt), "--out", str(out), "--no-progress",
                 "--model-param", "w_rot=2.5"]) == 0
    assert json.loads((out / "predict.json").read_text())["model_params_override"] == {"w_rot": 2.5}
    capsys.readouterr()
    for item, says in (("width=16", "has shape"), ("widht=16", "model_params do not fit the 'baseline' model"),
                       ("refine_iters", "expected NAME=VALUE"), ("w_rot=[1, 2]", "must be a number")):
        assert main(["--data", str(dataset), "--checkpoint", str(ckpt), "--out", str(tmp_path / "o"),
                     "--no-progress", "--model-param", item]) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1, (item, err)
