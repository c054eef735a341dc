"""Recipes in the papers' units: a schedule given in optimiser steps (``schedule.steps``,
``epoch_steps``, ``milestone_steps``) runs that many steps whatever the dataset size, and every
gpu recipe of ``configs/models`` runs its published iteration count (``nocsforge models --json``)."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

from nocsforge_testing import REPO, TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import ConfigError, parse_config, recipe_summary
from training.models import MODELS, BaselineModel
from training.loop import train
from training.optim import lr_factor


def _schedule(**kw):
    base = {"epochs": 10, "steps": None, "epoch_steps": None, "kind": "step", "warmup_steps": 0,
            "min_lr_ratio": 0.0, "milestones": [], "milestone_steps": [], "factors": [], "anneal_start": 0.72}
    return type("S", (), {**base, **kw})()


def test_gpu_recipes_run_the_published_iterations():
    # `nocsforge models --json` lists these per model (test_interfaces.test_models_listing_json);
    # read here without building every model at full width.
    from training.models.listing import recipes

    rows = {name: {"recipes": recipes(name)} for name in MODELS}
    checked = []
    for name, row in rows.items():
        gpu = [r for r in row["recipes"] if r["recipe"].startswith("gpu")]
        assert gpu, f"{name}: no gpu recipe listed"
        for r in gpu:
            pub = r["published"]
            assert pub and pub["figure"] and pub["source"], f"{name} {r['recipe']}: no published figure / source"
            if pub["steps"] is None:  # nothing published in iterations: the recipe must not pretend
                assert name in ("baseline", "fapnet"), f"{name} {r['recipe']}: no published iteration count"
                continue
            assert r["total_steps"] == pytest.approx(pub["steps"], rel=0.05), (name, r)
            assert r["batch"] == pub["batch"], (name, r)
            checked.append(name)
    # The four with a published (or base-method) iteration count: 42k, 120k, 225k (x2), 75k.
    assert sorted(set(checked)) == ["gsnet", "lanet", "query6dof", "sgpa"]
    totals = {n: [r["total_steps"] for r in rows[n]["recipes"] if r["recipe"].startswith("gpu")] for n in checked}
    assert totals == {"query6dof": [42000], "sgpa": [120000], "lanet": [225000, 225000], "gsnet": [75000]}
    sgpa = next(r for r in rows["sgpa"]["recipes"] if r["recipe"] == "gpu")
    assert sgpa["epoch_steps"] == 8000 and sgpa["milestone_steps"] == [40000, 80000]


def test_cpu_recipes_keep_their_budgets_on_the_quick_dataset():
    # The quick dataset's 1,707 training instances, batch 16: 106 steps a pass, as before.
    steps = {n: recipe_summary(REPO / "configs" / "models" / f"{n}.yaml", "cpu", 1707)["total_steps"]
             for n in ("query6dof", "sgpa", "lanet", "gsnet", "fapnet")}
    assert steps == {"query6dof": 636, "sgpa": 1272, "lanet": 2120, "gsnet": 848, "fapnet": 1696}


def test_milestones_in_steps_hand_computed():
    s = _schedule(milestone_steps=[40000, 80000], factors=[0.6, 0.3])
    # SGPA: x1 for steps 0..39999, x0.6 from the step after 40k are done, x0.3 after 80k.
    assert [lr_factor(s, k, 120000, 8000) for k in (0, 39999, 40000, 79999, 80000, 119999)] == \
        [1.0, 1.0, 0.6, 0.6, 0.3, 0.3]


@pytest.mark.parametrize("schedule,key", [
    ({"steps": 10, "epochs": 3}, "schedule.epochs"),  # (the default 10 beside steps is a dumped schedule)
    ({"epoch_steps": 5}, "schedule.epoch_steps"),
    ({"steps": 10, "kind": "step", "milestones": [2], "factors": [0.5]}, "schedule.milestones"),
    ({"steps": 10, "kind": "step", "milestone_steps": [4, 12], "factors": [0.5, 0.1]}, "schedule.milestone_steps"),
    ({"kind": "cosine", "milestone_steps": [4], "factors": [0.5]}, "only for kind 'step'"),
])
def test_schedule_in_steps_is_validated(tmp_path, schedule, key):
    cfg = {"data": {"train": [{"layout": "nocsforge", "root": str(tmp_path), "split": "train"}]},
           "schedule": schedule}
    with pytest.raises(ConfigError, match=key):
        parse_config(cfg)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data")
    return write_nocsforge_dataset(root, {"train": [render_frame(demo_objects(v)) for v in range(5)]})


def _config(dataset: Path, out: Path, schedule: dict) -> dict:
    return {"seed": 0, "device": "cpu", "threads": 1, "out_dir": str(out),
            "data": {"train": [{"layout": "nocsforge", "root": str(dataset), "split": "train"}],
                     "n_points": 64, "n_model_points": 0, "batch_size": 4},
            "model": {"name": "recorder", "params": dict(TINY_MODEL)}, "schedule": schedule,
            "log": {"every_steps": 1, "progress": False, "tensorboard": False}}


def test_a_run_in_steps_takes_that_many_steps_and_resumes_bit_exactly(tmp_path, dataset, monkeypatch):
    calls = []

    class Recorder(BaselineModel):
        def set_epoch(self, epoch):
            calls.append(epoch)

    monkeypatch.setitem(MODELS, "recorder", Recorder)
    # 15 instances / batch 4 = 3 steps a pass; epochs of 5 steps draw past one pass, the last is cut at 7.
    sched = {"steps": 7, "epoch_steps": 5, "kind": "step", "milestone_steps": [5], "factors": [0.5]}
    full = train(parse_config(_config(dataset, tmp_path / "full", sched)))
    assert full["steps"] == 7 and full["epochs_done"] == 2 and calls == [0, 1]
    with open(tmp_path / "full" / "train_log.csv", newline="") as fh:
        lrs = [float(row["lr"]) for row in csv.DictReader(fh)]
    assert lrs == pytest.approx([1e-3] * 4 + [5e-4] * 3)  # the LR after each step: x0.5 once 5 are done
    part = parse_config(_config(dataset, tmp_path / "part", sched))
    assert train(part, max_steps=6)["steps"] == 6  # inside the second, shorter epoch
    again = train(part)
    assert again["steps"] == 7 and again["weights_sha256"] == full["weights_sha256"]


def test_departures_named_with_their_switches():
    def listed(name: str, *words: str) -> None:
        deps = MODELS[name].departures  # what `nocsforge models` prints
        assert any(all(w in d for w in words) for d in deps), f"{name}: no departure mentions {words}"

    listed("lanet", "LS-Layer", "bias")
    listed("lanet", "Fig. 6")
    listed("lanet", "28 %", "anneal_start: 0.72")
    listed("lanet", "mask augmentation")
    listed("lanet", "gradient centralisation")
    listed("gsnet", "spherical convolution")
    listed("gsnet", "prior is SPD's", "medoid")
    listed("gsnet", "per_category_heads")
    listed("gsnet", "ICP", "refine_iters: 0")
    listed("gsnet", "SPD's", "GSNet publishes none")
    listed("sgpa", "re-creates Adam")
    listed("fapnet", "switch_epoch", "val split")


def test_lanet_gpu_recipes_train_each_dataset_as_published():
    from training.config import load_config

    path = REPO / "configs" / "models" / "lanet.yaml"
    layouts = {}
    for name in ("gpu", "gpu_camera"):
        cfg = load_config(path, name)
        layouts[name] = [s.layout for s in cfg.data.train]
        assert cfg.optim.kind == "ranger" and cfg.optim.grad_clip == 5.0 and cfg.optim.betas == (0.95, 0.999)
        assert cfg.optim.eps == 1e-5 and cfg.schedule.anneal_start == 0.28 and cfg.data.batch_size == 16
        steps = {s.name for s in cfg.augment.pipeline.steps}
        assert {"box_scale", "pose", "box_cage", "jitter"} <= steps, steps
    assert layouts == {"gpu": ["real275"], "gpu_camera": ["camera25"]}
