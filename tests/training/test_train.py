"""The training config and loop: validation errors, learning, logs, checkpoints and exact
resume, and two-process data-parallel training under torchrun (gloo on CPU)."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from nocsforge_testing import REPO, SMALL_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import ConfigError, load_config, parse_config
from training.datasets import build_dataset
from training.distributed import weights_digest
from training.inference import label_arrays, load_checkpoint
from training.loop import CHECKPOINT, make_model, make_scheduler, train
from training.train import main


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """8 training and 2 validation fixture frames (3 category objects + a distractor each)."""
    root = tmp_path_factory.mktemp("data")
    frames = [render_frame(demo_objects(v)) for v in range(10)]
    return write_nocsforge_dataset(root, {"train": frames[:8], "val": frames[8:]})


def tiny_config(dataset: Path, out: Path, **over) -> dict:
    cfg = {
        "seed": 0, "device": "cpu", "threads": 1, "out_dir": str(out),
        "data": {"train": [{"layout": "nocsforge", "root": str(dataset), "split": "train"}],
                 "val": [{"layout": "nocsforge", "root": str(dataset), "split": "val"}],
                 "n_points": 128, "n_model_points": 0, "batch_size": 4},
        "augment": [{"name": "jitter", "p": 1.0, "sigma_m": 0.001, "clip_m": 0.005},
                    {"name": "pose", "p": 0.5, "max_angle_deg": 15, "max_shift_m": 0.05}],
        "model": {"name": "baseline", "params": dict(SMALL_MODEL)},
        "schedule": {"epochs": 3},
        "log": {"every_steps": 1, "progress": False, "tensorboard": False},
        "val": {"every_epochs": 3},
    }
    for key, value in over.items():
        block, _, leaf = key.partition("__")
        if leaf:
            cfg[block][leaf] = value
        else:
            cfg[key] = value
    return cfg


def write_yaml(path: Path, cfg: dict) -> Path:
    path.write_text(yaml.safe_dump(cfg))
    return path


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# -- config ----------------------------------------------------------------------------------
@pytest.mark.parametrize("mutate, key", [
    (lambda c: c["optim"].update(lrr=1e-3), "optim.lrr"),
    (lambda c: c["schedule"].update(kind="linear"), "schedule.kind"),
    (lambda c: c["model"]["params"].update(widht=8), "model: baseline params.widht"),
    (lambda c: c["model"].update(name="no_such_model"), "model"),
    (lambda c: c["data"].pop("train"), "data.train"),
    (lambda c: c["data"]["train"][0].update(weight=-1), "data.train.0.weight"),
    (lambda c: c.update(augment=[{"name": "spin"}]), "augment"),
    (lambda c: c.update(device="tpu"), "device"),
])
def test_config_errors_name_the_file_and_key(tmp_path, dataset, mutate, key):
    cfg = tiny_config(dataset, tmp_path / "run")
    cfg["optim"] = {}
    mutate(cfg)
    path = write_yaml(tmp_path / "bad.yaml", cfg)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value) and key in str(err.value)


def test_config_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="training config not found"):
        load_config(tmp_path / "missing.yaml")
    (tmp_path / "broken.yaml").write_text("data: [unclosed\n")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        load_config(tmp_path / "broken.yaml")
    with pytest.raises(ConfigError, match="expected a mapping"):
        parse_config([1, 2], "list.yaml")


def test_augment_blocks_are_built_once_at_load_and_handed_on(tmp_path, dataset, monkeypatch):
    import augment.pipeline

    built, real = [], augment.pipeline.build_pipeline

    def counting(block, where="augment"):
        if block:
            built.append((where, [e["name"] for e in block]))
        return real(block, where)

    monkeypatch.setattr(augment.pipeline, "build_pipeline", counting)
    depth = [{"name": "depth", "model": "gaussian", "p": 1.0, "params": {"sigma_m": 0.005}}]
    raw = tiny_config(dataset, tmp_path / "run", data__train=[{"layout": "nocsforge", "root": str(dataset),
                                                                "split": "train", "depth_augment": depth}])
    cfg = parse_config(raw)
    assert built == [("depth_augment", ["depth"]), ("augment", ["jitter", "pose"])]
    assert [s.name for s in cfg.augment.pipeline.steps] == ["jitter", "pose"]
    dumped = cfg.model_dump(mode="json")  # the blocks as written (the run's identity and cache keys)
    assert dumped["augment"] == raw["augment"] and dumped["data"]["train"][0]["depth_augment"] == depth
    again = parse_config({**raw, "augment": cfg.augment, "data": {**raw["data"], "train": cfg.data.train}})
    assert again.augment is cfg.augment and again.identity() == cfg.identity()
    ds, _ = build_dataset(cfg.data.train, n_points=64, n_model_points=0)
    assert len(ds) > 0 and built == [("depth_augment", ["depth"]), ("augment", ["jitter", "pose"])]


def test_shipped_configs_validate():
    paths = sorted((REPO / "configs").glob("*.yaml"))
    assert REPO / "configs" / "quick.yaml" in paths
    for path in paths:
        cfg = load_config(path)
        assert cfg.data.train and cfg.schedule.epochs >= 1, path


# -- the loop ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_trains_logs_and_checkpoints(tmp_path, dataset):
    cfg = parse_config(tiny_config(dataset, tmp_path / "run", augment=[], schedule={"epochs": 12, "kind": "constant"},
                                   optim={"lr": 3e-3}, val={"every_epochs": 5}))
    summary = train(cfg)
    out = tmp_path / "run"
    rows = read_csv(out / "train_log.csv")
    # 24 kept training instances (8 frames x 3), batch 4 -> 6 steps per epoch.
    assert summary["steps"] == len(rows) == 12 * 6 and summary["epochs_done"] == 12
    first, last = ({k: np.mean([float(r[k]) for r in part]) for k in ("loss", "loss_t", "loss_size")}
                   for part in (rows[:6], rows[-12:]))
    # Translation and size residuals are learnt within these 72 steps (rotation needs longer:
    # test_model overfits it on a fixed batch).
    assert last["loss_t"] < 0.4 * first["loss_t"] and last["loss_size"] < 0.4 * first["loss_size"]
    assert last["loss"] < 0.8 * first["loss"]
    shares = [summary[f"share_{k}"] for k in ("data", "augment", "step")]
    assert abs(sum(shares) - 1) < 1e-6 and min(shares) >= 0 and summary["samples_per_s"] > 0
    val = read_csv(out / "val_log.csv")
    assert [int(r["epoch"]) for r in val] == [5, 10, 12] and int(val[-1]["val_instances"]) == 6
    assert {"val_map_5deg5cm", "val_map_IoU50", "val_acc_5deg5cm", "val_rot_deg_median"} <= set(val[-1])
    assert json.loads((out / "summary.json").read_text())["steps"] == 72
    # The checkpoint holds what resuming and predicting need, and the size prior is the
    # per-category mean of the training labels.
    state = torch.load(out / CHECKPOINT, map_location="cpu", weights_only=False)
    assert {"model", "optimizer", "scheduler", "augment_generator", "epoch", "step", "config"} <= set(state)
    loaded = load_checkpoint(out / CHECKPOINT)
    model, config = loaded.model, loaded.config
    assert config["model"]["params"]["width"] == SMALL_MODEL["width"]
    train_set, _ = build_dataset(cfg.data.train, n_points=8, n_model_points=0)
    cls_ids, sizes, _ = label_arrays(train_set)
    assert len(cls_ids) > 0
    for c in np.unique(cls_ids):
        np.testing.assert_allclose(model.mean_size[c].numpy(), sizes[cls_ids == c].mean(0), rtol=1e-6)
    assert not (out / (CHECKPOINT + ".tmp")).exists()


@pytest.mark.slow
def test_resume_is_bit_exact_and_checks_the_config(tmp_path, dataset):
    full = parse_config(tiny_config(dataset, tmp_path / "full"))
    a = train(full)
    part = parse_config(tiny_config(dataset, tmp_path / "part"))
    stopped = train(part, max_steps=8)  # inside epoch 2 (6 steps per epoch)
    assert stopped["steps"] == 8 and stopped["epochs_done"] == 1
    b = train(part)  # resumes automatically from the checkpoint
    assert b["steps"] == a["steps"] == 18
    assert b["weights_sha256"] == a["weights_sha256"]
    assert a["val_loss_rot"] == b["val_loss_rot"]
    steps = [int(r["step"]) for r in read_csv(tmp_path / "part" / "train_log.csv")]
    assert steps == list(range(1, 19))  # appended across the resume, no gap, no repeat
    # Another seed trains other weights; a changed config refuses to resume.
    other = train(parse_config(tiny_config(dataset, tmp_path / "other", seed=1)))
    assert other["weights_sha256"] != a["weights_sha256"]
    changed = parse_config(tiny_config(dataset, tmp_path / "part", optim={"lr": 5e-4}))
    with pytest.raises(ConfigError, match="optim.lr"):
        train(changed)
    restarted = train(changed, fresh=True, max_steps=2)
    assert restarted["steps"] == 2
    with pytest.raises(ConfigError, match="--resume: no checkpoint"):
        train(parse_config(tiny_config(dataset, tmp_path / "none")), resume=True)


def test_same_seed_same_weights_with_a_cold_a_warm_or_no_cache(tmp_path, dataset):
    """The extraction and model-point caches change where inputs come from, never their values:
    a first run filling a cache, a second reading it and a run without one train the same bytes."""
    def run(name, cache):
        cfg = tiny_config(dataset, tmp_path / name, schedule={"epochs": 1}, val={"every_epochs": 5},
                          data__n_model_points=64)
        cfg["data"]["cache_dir"] = None if cache is None else str(cache)
        return train(parse_config(cfg))["weights_sha256"]

    cold = run("cold", tmp_path / "cache")
    assert any((tmp_path / "cache" / "models").iterdir())  # the model points were cached
    assert run("warm", tmp_path / "cache") == cold == run("none", None)


def test_cli_runs_and_reports_config_errors(tmp_path, dataset, capsys):
    path = write_yaml(tmp_path / "tiny.yaml", tiny_config(dataset, tmp_path / "cli"))
    assert main(["--config", str(path), "--max-steps", "3", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 3
    bad = tiny_config(dataset, tmp_path / "cli")
    bad["schedule"]["epochs"] = 0
    assert main(["--config", str(write_yaml(tmp_path / "bad.yaml", bad))]) == 2
    assert "schedule.epochs" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.integration
def test_torchrun_two_processes_keep_identical_weights(tmp_path, dataset):
    cfg = tiny_config(dataset, tmp_path / "ddp", schedule={"epochs": 2})
    path = write_yaml(tmp_path / "ddp.yaml", cfg)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "training.train",
           "--config", str(path), "--no-progress"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "ddp" / "summary.json").read_text())
    assert summary["world_size"] == 2 and len(summary["weights_sha256"]) == 2
    assert summary["weights_identical"], summary["weights_sha256"]
    # 24 instances over 2 ranks of batch 4 -> 3 steps per epoch; rank 0 alone logged them.
    assert summary["steps"] == 6
    assert [int(r["step"]) for r in read_csv(tmp_path / "ddp" / "train_log.csv")] == list(range(1, 7))
    # The weights moved away from the initialisation.
    model = load_checkpoint(tmp_path / "ddp" / CHECKPOINT).model
    assert weights_digest(model) == summary["weights_sha256"][0]
    init = make_model(parse_config(cfg))
    init.load_state_dict({**init.state_dict(), "mean_size": model.mean_size})
    assert weights_digest(init) != summary["weights_sha256"][0]


def test_schedule_hand_computed(tmp_path, dataset):
    cfg = parse_config(tiny_config(dataset, tmp_path, optim={"lr": 1.0},
                                   schedule={"epochs": 1, "warmup_steps": 2, "min_lr_ratio": 0.1}))
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0)
    sched = make_scheduler(opt, cfg, total_steps=6)
    lrs = []
    for _ in range(6):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    # warm-up 1/2, 2/2, then cosine from 1 to 0.1 over the 4 remaining steps.
    cos = [0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * k / 4)) for k in range(4)]
    np.testing.assert_allclose(lrs, [0.5, 1.0] + cos, rtol=1e-12)


def test_resume_identity_ignores_only_where_and_how_fast(tmp_path, dataset):
    base = parse_config(tiny_config(dataset, tmp_path))
    same = parse_config(tiny_config(dataset, tmp_path / "moved", threads=2, device="auto",
                                    log={"every_steps": 5, "progress": True}))
    assert base.identity() == same.identity()
    other = parse_config(tiny_config(dataset, tmp_path, seed=3))
    assert base.identity() != other.identity()


def test_train_log_widens_its_header_when_a_later_phase_adds_loss_parts(tmp_path):
    """FAP-Net's second phase logs other loss parts than its first: the CSV keeps every column
    (it silently dropped the new ones when the header was fixed at the first row)."""
    import csv

    from training.logs import Logs
    logs = Logs(tmp_path, enabled=True, tensorboard=False)
    logs.write("train_log.csv", {"step": 1, "loss": 0.5, "loss_depth": 0.2}, 1)
    logs.write("train_log.csv", {"step": 2, "loss": 11.0, "loss_pose": 1.5}, 2)
    logs.write("train_log.csv", {"step": 3, "loss": 10.0, "loss_pose": 1.4}, 3)
    rows = list(csv.DictReader(open(tmp_path / "train_log.csv", newline="")))
    assert list(rows[0]) == ["step", "loss", "loss_depth", "loss_pose"]
    assert [r["loss_pose"] for r in rows] == ["", "1.5", "1.4"] and [r["loss_depth"] for r in rows] == ["0.2", "", ""]
    assert not [p for p in tmp_path.iterdir() if p.name != "train_log.csv"]  # no temporary left behind
