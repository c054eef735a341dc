"""The models x variants audit: model entries merge recipe and overrides into each model's own
audit; the comparison table holds each model's paired effects and gap closed, equal to the
numbers of that model's own audit; Ray runs the same trainings as local processes.

The trained audit is one module fixture: the report test reads it, and the Ray test compares
its Ray-trained run with the same run of that local audit. Three headline metrics (one with its
own IoU method) instead of the default seven keep the report figures small."""
from __future__ import annotations

import csv
import json
import warnings

import pytest
import yaml

from nocsforge_testing import TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import ConfigError
from studies.audit import execute_audit
from studies.config import AuditConfig, model_audit, validate_study
from studies.estimators import drop_panels


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("models_audit_data")
    frames = [render_frame(demo_objects(v)) for v in range(6)]
    src = write_nocsforge_dataset(root / "src", {"train": frames[:4], "val": frames[4:]})
    tgt = write_nocsforge_dataset(root / "tgt", {"val": [render_frame(demo_objects(v)) for v in (20, 21)]})
    return {"src": src, "tgt": tgt}


def models_audit(data: dict, out, recipe=None, **over) -> dict:
    cfg = {
        "name": "models", "out": str(out),
        "sources": [{"root": str(data["src"]), "layout": "nocsforge", "split": "train"}],
        "targets": {"val": {"root": str(data["src"]), "split": "val"}, "shifted": {"root": str(data["tgt"]), "split": "val"}},
        "variants": {"none": {"augment": []}, "linear": {"augment": [{"name": "box_scale", "p": 0.5}]}},
        "gap_reference": "val",
        "seeds": [0, 1],
        "train": {"device": "cpu", "threads": 1, "data": {"n_points": 64, "n_model_points": 64, "batch_size": 4},
                  "model": {"name": "baseline", "params": TINY_MODEL}, "schedule": {"epochs": 1}},
        "models": {"tiny": {"label": "tiny baseline"},
                   "wider": {"recipe": str(recipe) if recipe else None,
                             "train": {"model": {"name": "baseline", "params": {**TINY_MODEL, "width": 12}}}}},
        "predict": {"seed": 3},
        "metrics": ["IoU50", "legacy/IoU50", "5deg5cm"],
    }
    cfg.update(over)
    return cfg


def validate(cfg: dict) -> AuditConfig:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return validate_study(AuditConfig, cfg, "models.yaml")


def test_model_entries_merge_study_recipe_and_overrides(tmp_path, data):
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(yaml.safe_dump({"augment": [{"name": "jitter"}], "recipes": {
        "cpu": {"optim": {"lr": 0.002}, "schedule": {"epochs": 2}, "data": {"train": [], "batch_size": 4}},
        "gpu": {"schedule": {"epochs": 150}}}}))
    cfg = validate(models_audit(data, tmp_path / "out", recipe))
    tiny, wider = model_audit(cfg, "tiny"), model_audit(cfg, "wider")
    # 'tiny' names no model and is no registered model name: the study's train.model applies.
    assert wider.train.model.params["width"] == 12 and wider.train.optim.lr == 0.002
    assert wider.train.schedule.epochs == 2  # recipe's cpu block over the study's train block
    assert wider.out == cfg.out / "models" / "wider" and wider.cache == cfg.cache
    assert tiny.train.model.name == "baseline"
    assert not wider.models and wider.variants.keys() == cfg.variants.keys() and wider.seeds == cfg.seeds


def test_bad_model_entries_name_the_key(tmp_path, data):
    bad = models_audit(data, tmp_path / "o")
    bad["models"]["wider"]["train"]["model"]["name"] = "no_such_model"
    with pytest.raises(ConfigError, match="models.wider"):
        validate(bad)
    bad = models_audit(data, tmp_path / "o", recipe=tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="missing.yaml"):
        validate(bad)
    (tmp_path / "r.yaml").write_text("recipes: {gpu: {}}\n")
    with pytest.raises(ConfigError, match="recipes.cpu"):
        validate(models_audit(data, tmp_path / "o", recipe=tmp_path / "r.yaml"))
    bad = models_audit(data, tmp_path / "o")
    bad["models"]["bad name!"] = {}
    with pytest.raises(ConfigError, match="models"):
        validate(bad)
    # a colour step in a variant: the point model that cannot take it is named
    bad = models_audit(data, tmp_path / "o")
    bad["variants"]["colour"] = {"augment": [{"name": "color_jitter"}]}
    with pytest.raises(ConfigError, match=r"(?s)models\.tiny: variants\.colour.*color_jitter.*data\.with_rgb: true"):
        validate(bad)


@pytest.fixture(scope="module")
def local_audit(tmp_path_factory, data) -> tuple[AuditConfig, dict]:
    """The models x variants audit of ``models_audit``, trained locally (in this process)."""
    cfg = validate(models_audit(data, tmp_path_factory.mktemp("models_audit") / "out"))
    return cfg, execute_audit(cfg, log=lambda m: None)


def weights_digest(out, model: str = "tiny", variant: str = "none", seed: int = 0) -> str:
    run = out / "models" / model / "runs" / variant / f"seed{seed}" / "run.json"
    return json.loads(run.read_text())["summary"]["weights_sha256"]


@pytest.mark.slow
@pytest.mark.integration
def test_models_by_variants_report_matches_each_models_audit(local_audit):
    cfg, res = local_audit
    assert set(res["models"]) == {"tiny", "wider"}
    for key in ("tiny", "wider"):
        own = json.loads((cfg.out / "models" / key / "results.json").read_text())
        assert len(own["runs"]) == 4  # 2 variants x 2 seeds
        delta = next(d for d in own["deltas"] if d["variant"] == "linear" and d["target"] == "shifted"
                     and d["iou_method"] == "aligned" and d["metric"] == "IoU50" and d["class"] == "mean")
        row = next(r for r in res["comparison"] if r["model"] == key and r["variant"] == "linear"
                   and r["target"] == "shifted" and r["label"] == "IoU50")
        assert row["delta_mean"] == delta["mean"] and row["delta_ci_low"] == delta["ci_low"]
        gap = next(g for g in own["gaps"] if g["variant"] == "linear" and g["target"] == "shifted"
                   and g["iou_method"] == "aligned" and g["metric"] == "IoU50" and g["class"] == "mean")
        assert row["gap_closed"] == gap["gap_closed"]
    with open(cfg.out / "models.csv") as f:
        assert len(list(csv.DictReader(f))) == len(res["comparison"]) == 2 * 2 * 2 * len(cfg.headline())
    md = (cfg.out / "report.md").read_text()
    assert "tiny baseline" in md and "effect of each variant for each model" in md
    # The drop plot shows each model's own paired drop val -> shifted, with its interval.
    own = {k: json.loads((cfg.out / "models" / k / "results.json").read_text()) for k in ("tiny", "wider")}
    entries = dict(drop_panels(cfg, own, "shifted")["IoU50"])
    assert len(entries) == 2 * 2  # models x variants
    for key in ("tiny", "wider"):
        gap = next(g for g in own[key]["gaps"] if g["variant"] == "linear" and g["target"] == "shifted"
                   and g["iou_method"] == "aligned" and g["metric"] == "IoU50" and g["class"] == "mean")
        e = entries[f"{cfg.model_label(key)} / {cfg.label('linear')}"]
        assert (e["mean"], e["ci_low"], e["ci_high"]) == (gap["drop_mean"], gap["drop_ci_low"], gap["drop_ci_high"])
    assert "figures/shifted_drop_per_model.png" in md
    assert (cfg.out / "report.html").is_file() and "| tiny baseline | none |" in (cfg.out / "readme_table.md").read_text()
    # The two models trained with different widths, so their weights differ.
    assert weights_digest(cfg.out, "tiny") != weights_digest(cfg.out, "wider")


@pytest.mark.slow
@pytest.mark.integration
def test_ray_executor_trains_the_same_runs_as_local_processes(tmp_path, data, local_audit):
    pytest.importorskip("ray")
    # One run of the local audit (tiny, none, seed 0), alone in a study run by Ray; most of
    # this test is Ray's start-up, so the run is evaluated on one target, one IoU method and
    # one metric only (the weights, compared below, do not depend on what is evaluated).
    one = {"variants": {"none": {"augment": []}}, "seeds": [0], "models": {"tiny": {}},
           "targets": {"val": {"root": str(data["src"]), "split": "val"}}, "iou_methods": ["aligned"],
           "metrics": ["IoU50"]}
    ray_cfg = validate(models_audit(data, tmp_path / "ray", executor="ray", **one))
    execute_audit(ray_cfg, log=lambda m: None)
    # Same config and seed: the same weights, whichever executor.
    assert weights_digest(ray_cfg.out) == weights_digest(local_audit[0].out)
    # A rerun reuses the finished run instead of training it again.
    again = execute_audit(ray_cfg, log=lambda m: None)
    own = json.loads((ray_cfg.out / "models" / "tiny" / "results.json").read_text())
    assert [r["status"] for r in own["runs"]] == ["reused"] and again["models"]


def test_shipped_study_runs_keep_the_recipes_steps():
    """The recipes are given in steps: a study's dumped train block (with the default epochs) merged
    with them keeps the steps through to each run's training config."""
    from nocsforge_testing import REPO
    from studies.audit import plan_audit_runs
    from studies.config import load_audit_config

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cfg = load_audit_config(REPO / "configs" / "studies" / "estimators_default.yaml")
        full = load_audit_config(REPO / "configs" / "studies" / "estimators_full.yaml")
    assert list(cfg.models) == ["baseline", "query6dof"] and len(full.models) == 6
    for key in cfg.models:
        runs = plan_audit_runs(model_audit(cfg, key))
        assert len(runs) == 12 and {r.train_config.schedule.steps for r in runs} == {300}
    sgpa = plan_audit_runs(model_audit(full, "sgpa"))[0].train_config.schedule
    assert (sgpa.steps, sgpa.epoch_steps) == (1272, 106)  # its cpu recipe's own budget
