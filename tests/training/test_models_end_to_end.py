"""Every registered estimator through the real commands: a training config that asks for its
declared inputs validates, ``train`` runs and resumes bit-exact, ``predict --checkpoint``
writes NOCS results pickles, and ``evaluate`` reads them. A model registered without tiny
parameters here fails this test on purpose: each estimator must be runnable end to end."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import parse_config
from training.evaluate import evaluate, load_results
from training.loop import train
from training.models import MODELS
from training.predict import main as predict_main

# Small widths of each model (the defaults are the papers'; these only make CPU tests fast).
TINY_PARAMS = {
    "baseline": {"n_sample": 32, "width": 8, "centres": [8, 4], "neighbours": [8, 4], "embed_dim": 4},
    "query6dof": {"queries": 8, "dim": 32, "hidden": 64, "coord_hidden": 8, "coord_dim": 16, "point_hidden": 16,
                  "pose_dim": 64, "head_hidden": 64, "npoints": [32, 8], "radii": [[0.04, 0.08], [0.12, 0.24]],
                  "nsamples": [[4, 8], [4, 8]], "sa_mlps": [[[16], [16]], [[32], [32]]], "fp_mlps": [[32], [32]]},
    "sgpa": {"n_prior": 64, "n_keypoints": 16, "feat_dim": 16, "n_heads": 4, "keypoint_hidden": 32,
             "global_dim": 64, "global_hidden": 32, "head_hidden": [64, 32], "psp_width": 8, "psp_dim": 8,
             "pn_npoints": [32, 16], "pn_radii": [[0.03, 0.06], [0.08, 0.16]], "pn_nsamples": [[8, 16], [8, 16]],
             "pn_sa_mlps": [[[8, 16], [8, 16]], [[16, 32], [16, 32]]], "pn_fp_mlps": [[16, 16], [32, 32]]},
    "lanet": {"n_points": 128, "widths": [16, 16, 32, 32, 64], "supports": 3, "neighbours": 8,
              "psa_neighbours": [1, 2, 4], "psa_reduction": 4, "head_hidden": [64, 32], "dropout": 0.0},
    "gsnet": {"n_prior": 64, "rgb_dim": 8, "cnn_base": 8, "psp_channels": 32, "gcn_dims": [8, 16], "supports": 3,
              "neighbours": 6, "sph_dim": 8, "sph_grid": [4, 8], "local_dim": 32, "global_dim": 64,
              "head_dims": [64, 32]},
    "fapnet": {"feature_dim": 16, "cnn_base": 8, "psp_channels": 64, "gfa_neighbours": 8, "attn_heads": 2,
               "head_dim": 32, "pn2_npoints": [32, 16], "pn2_radii": [[0.05, 0.1], [0.1, 0.2]],
               "pn2_nsamples": [[8, 16], [8, 16]], "pn2_sa_mlps": [[[8, 8, 16], [8, 8, 16]], [[16, 16, 32], [16, 16, 32]]],
               "pn2_fp_mlps": [[16, 16], [32, 32]], "switch_epoch": 1},
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("models_e2e")
    frames = [render_frame(demo_objects(v)) for v in range(6)]
    return write_nocsforge_dataset(root, {"train": frames[:4], "val": frames[4:]})


def model_config(name: str, dataset: Path, out: Path) -> dict:
    cls = MODELS[name]
    params = TINY_PARAMS[name]
    data = {"train": [{"layout": "nocsforge", "root": str(dataset), "split": "train"}],
            "n_points": 128, "n_model_points": 64 if cls.needs_model_points else 0, "batch_size": 4,
            "cache_dir": str(out.parent / "cache")}
    if cls.needs_rgb:
        data.update(with_rgb=True, crop_size=32)
    if cls.needs_intrinsics:
        data["with_intrinsics"] = True
    if cls.needs_prior:
        data["prior"] = {"kind": "medoid", "points": params.get("n_prior", 64)}
    augment = [{"name": "jitter", "p": 1.0, "sigma_m": 0.001, "clip_m": 0.005}]
    if cls.needs_rgb:  # the crops' colour jitter too, so that resuming replays it
        augment.append({"name": "color_jitter", "p": 0.5})
    return {"seed": 0, "device": "cpu", "threads": 1, "out_dir": str(out), "data": data,
            "augment": augment,
            "model": {"name": name, "params": params}, "schedule": {"epochs": 2},
            "log": {"every_steps": 1, "progress": False, "tensorboard": False}}


def test_every_registered_model_has_tiny_parameters():
    assert set(MODELS) == set(TINY_PARAMS), "give a new model its tiny parameters here"


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize("name", sorted(TINY_PARAMS))
def test_train_resume_predict_evaluate(name, dataset, tmp_path):
    full = train(parse_config(model_config(name, dataset, tmp_path / "full")))
    part_cfg = parse_config(model_config(name, dataset, tmp_path / "part"))
    stop = full["steps"] // 2 + 1  # inside the second epoch
    stopped = train(part_cfg, max_steps=stop)
    assert stopped["steps"] == stop
    resumed = train(part_cfg)  # resumes from the checkpoint where it stopped
    assert resumed["steps"] == full["steps"]
    assert resumed["weights_sha256"] == full["weights_sha256"], f"{name}: resume is not bit-exact"
    pred = tmp_path / "pred"
    assert predict_main(["--data", str(dataset), "--split", "val", "--checkpoint", str(tmp_path / "full" / "checkpoint.pt"),
                         "--out", str(pred), "--cache-dir", str(tmp_path / "cache"), "--no-progress"]) == 0
    frames = load_results(pred)
    assert len(frames) == 2
    table = evaluate(frames, tmp_path / "eval", iou_methods=["aligned"])
    assert "IoU50" in json.dumps(table)
