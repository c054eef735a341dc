"""Training on a dataset of another category set: the baseline's heads and tables are sized
from the set, the set travels in the checkpoint, predict writes it beside the results and
evaluate reads it (one AP row per category, the rotation error over each symmetry group)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nocsforge_core.category_set import load_category_set
from nocsforge_testing.synthetic_data import FixtureObject, demo_objects, render_frame, write_nocsforge_dataset
from training.config import parse_config
from training.evaluate import main as evaluate_main
from training.loop import train
from training.models import TrivialPredictor, build_model
from training.predict import main as predict_main

# Seven categories, more than NOCS's six (the fixture frames use ids 1, 3, 6 and a tray, 7).
SEVEN = """\
name: seven
categories:
  - {name: jar, id: 1, symmetry: {kind: continuous_y}}
  - {name: dish, id: 2, symmetry: {kind: continuous_y}}
  - {name: gadget, id: 3}
  - {name: tin, id: 4, symmetry: {kind: nfold_y, n: 2}}
  - {name: book, id: 5}
  - {name: cup, id: 6, symmetry: {kind: mug_rule}}
  - {name: tray, id: 7, symmetry: {kind: discrete, axes: [{axis: [1, 0, 0], order: 2}, {axis: [0, 1, 0], order: 2}]}}
"""
TINY = {"n_sample": 32, "width": 8, "centres": [8, 4], "neighbours": [8, 4], "embed_dim": 4}


@pytest.fixture(scope="module")
def seven_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("seven")
    tray = FixtureObject(8, 7, "tray_a", "box", [0.7, 0.2, 0.68], np.eye(3), [-0.12, 0.17, 0.75], 0.14,
                         synset="90000007")
    frames = [render_frame(demo_objects(v) + [tray]) for v in range(4)]
    write_nocsforge_dataset(root, {"train": frames[:3], "val": frames[3:]})
    (root / "categories.yaml").write_text(SEVEN)
    return root


def test_models_are_sized_from_the_set_and_follow_its_rule(tmp_path):
    (tmp_path / "seven.yaml").write_text(SEVEN)
    seven = load_category_set(tmp_path / "seven.yaml")
    model = build_model("baseline", TINY, seven)
    assert model.n_classes == 7 and model.mean_size.shape == (8, 3) and model.head.out_features == 8 * 12
    batch = {"cls_id": torch.tensor([1, 4, 6, 6, 7]), "handle_visible": torch.tensor([1, 1, 1, 0, 1])}
    assert model.symmetric(batch).tolist() == [True, False, False, True, False]
    with pytest.raises(ValueError, match=r"'sgpa' knows only the six NOCS categories.*\['baseline'\]"):
        build_model("sgpa", {}, seven)
    # the trivial predictor's tables take the set's ids too
    trivial = TrivialPredictor(categories=seven).fit(np.array([7, 7, 2]), np.array([[0.1, 0.2, 0.3]] * 3),
                                                     np.stack([np.eye(3)] * 3))
    assert trivial.mean_size.shape == (8, 3) and trivial.mean_size[7].tolist() == pytest.approx([0.1, 0.2, 0.3])


def test_train_predict_evaluate_under_the_set(seven_dataset, tmp_path, capsys):
    cfg = {"seed": 0, "device": "cpu", "threads": 1, "out_dir": str(tmp_path / "run"),
           "data": {"train": [{"layout": "nocsforge", "root": str(seven_dataset), "split": "train"}],
                    "val": [{"layout": "nocsforge", "root": str(seven_dataset), "split": "val"}],
                    "n_points": 64, "n_model_points": 0, "batch_size": 3, "cache_dir": str(tmp_path / "cache")},
           "augment": [{"name": "jitter", "p": 1.0, "sigma_m": 0.001, "clip_m": 0.005},
                       {"name": "canonicalize_symmetric"}],
           "model": {"name": "baseline", "params": TINY}, "schedule": {"epochs": 1},
           "log": {"every_steps": 1, "progress": False, "tensorboard": False}}
    summary = train(parse_config(cfg))
    assert summary["val_instances"] == 4  # validation under the set: id 7 included
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert [c["name"] for c in state["categories"]["categories"]] == ["jar", "dish", "gadget", "tin", "book", "cup",
                                                                       "tray"]
    assert state["model"]["head.weight"].shape[0] == 8 * 12
    pred = tmp_path / "pred"
    assert predict_main(["--data", str(seven_dataset), "--split", "val", "--checkpoint",
                         str(tmp_path / "run" / "checkpoint.pt"), "--out", str(pred), "--no-progress"]) == 0
    assert load_category_set(pred / "categories.yaml").names[-1] == "tray"
    assert evaluate_main([str(pred), "--iou", "aligned"]) == 0
    summary = json.loads((pred / "evaluation" / "metrics.json").read_text())
    assert summary["category_set"] == "seven" and len(summary["categories"]) == 7
    assert summary["num_gt"]["cup"] == 1 and summary["num_gt"]["tray"] == 1 and summary["num_gt"]["tin"] == 0


def test_the_loss_compares_with_the_nearest_symmetric_ground_truth(tmp_path):
    (tmp_path / "seven.yaml").write_text(SEVEN)
    seven = load_category_set(tmp_path / "seven.yaml")
    model = build_model("baseline", TINY, seven)
    half_z = torch.tensor([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])  # in the tray's group (D2)
    R_gt = torch.eye(3)[None].repeat(2, 1, 1)
    R_pred = half_z[None].repeat(2, 1, 1)
    got = model.nearest_symmetric_rotation(R_pred, R_gt, torch.tensor([7, 5]), torch.tensor([False, False]))
    assert torch.allclose(got[0], half_z) and torch.allclose(got[1], torch.eye(3))  # the book (5) has no group
    nocs = build_model("baseline", TINY)
    assert nocs.symmetry_groups is None and nocs.nearest_symmetric_rotation(R_pred, R_gt, torch.tensor([1, 2]),
                                                                            torch.tensor([True, False])) is R_gt
