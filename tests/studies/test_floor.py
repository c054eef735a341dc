"""Studies that say when a model did not learn (studies.floor): the floor is exactly
``nocsforge predict --model trivial`` (its RGB-only form for a model that sees no depth), and a
variant at or below it on the source's val split is reported as "did not learn in this budget"
with its numbers, never with effects or shares of a gap."""
from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from nocsforge_testing import TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from studies.audit import readme_table
from studies.config import AuditConfig, validate_study
from studies.estimators import comparison_rows
from studies.estimators import readme_table as models_table
from studies.floor import DID_NOT_LEARN, floor_kind, floor_summary, learned_rows
from studies.tables import Table


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("floor_data")
    frames = [render_frame(demo_objects(v)) for v in range(6)]
    return {"src": write_nocsforge_dataset(root / "src", {"train": frames[:4], "val": frames[4:]})}


def study(data: dict, out: Path, models: dict | None = None) -> AuditConfig:
    raw = {"name": "tiny", "out": str(out),
           "sources": [{"root": str(data["src"]), "layout": "nocsforge", "split": "train"}],
           "targets": {"val": {"root": str(data["src"]), "split": "val"}},
           "variants": {"none": {"augment": []}, "linear": {"augment": [{"name": "box_scale", "p": 0.5}]}},
           "gap_reference": "val", "seeds": [0, 1, 2], "metrics": ["IoU50", "5deg5cm"],
           "train": {"device": "cpu", "threads": 1, "data": {"n_points": 64, "n_model_points": 64, "batch_size": 4},
                     "model": {"name": "baseline", "params": TINY_MODEL}, "schedule": {"epochs": 1}},
           "predict": {"seed": 3}}
    if models:
        raw["models"] = models
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return validate_study(AuditConfig, raw, "study.yaml")


def test_the_floor_is_nocsforge_predict_trivial(tmp_path, data, monkeypatch):
    import nocsforge
    import training.evaluate
    from nocsforge.cli import main

    monkeypatch.setattr(training.evaluate, "plot_ap_curves", lambda *a, **k: None)  # the figure: 3 s a call

    cfg = study(data, tmp_path / "out")
    assert floor_kind("baseline") == "centroid" and floor_kind("fapnet") == "box"
    for model, translation in (("baseline", "centroid"), ("fapnet", "box")):
        logs: list[str] = []
        floor = floor_summary(cfg, "val", cfg.targets["val"], model, logs.append)
        pred = tmp_path / f"pred_{translation}"
        assert main(["predict", "--data", str(data["src"]), "--split", "val", "--model", "trivial",
                     "--trivial-translation", translation, "--n-points", "64", "--seed", "3", "--min-pixels", "32",
                     "--cache-dir", str(cfg.cache), "--no-progress", "--out", str(pred)]) == 0
        want = nocsforge.evaluate(pred)
        assert floor["methods"]["aligned"]["metrics"] == want["methods"]["aligned"]["metrics"], model
        assert floor["methods"]["aligned"]["metrics"]["IoU25"]["mean"] is not None
        again: list[str] = []
        assert floor_summary(cfg, "val", cfg.targets["val"], model, again.append) == floor and not again  # reused


def _rows(aps: dict) -> Table:
    """A table of class-mean APs: {(variant, target, metric): [ap per seed]} (aligned IoU)."""
    return Table([{"variant": v, "seed": s, "target": tg, "iou_method": "aligned", "metric": m, "class": "mean",
                   "ap": ap} for (v, tg, m), seeds in aps.items() for s, ap in enumerate(seeds)])


FLOOR = {"iou_methods": ["aligned"], "methods": {"aligned": {"metrics": {"IoU50": {"mean": 0.38}}}}}


def test_a_variant_below_the_floor_is_reported_as_not_learned(tmp_path, data):
    cfg = study(data, tmp_path / "out")
    table = _rows({("none", "val", "IoU50"): [0.0, 0.0, 0.0], ("linear", "val", "IoU50"): [0.5, 0.6, 0.7],
                   ("none", "val", "5deg5cm"): [0.01, 0.0, 0.02], ("linear", "val", "5deg5cm"): [0.1, 0.1, 0.1]})
    learned = learned_rows(table, FLOOR, ["none", "linear"], "val", "aligned", "IoU50", [0, 1, 2])
    assert [(r["variant"], r["learned"], r["trivial"]) for r in learned] == [("none", False, 0.38), ("linear", True, 0.38)]
    assert learned[1]["mean"] == pytest.approx(0.6)
    deltas = [{"variant": "linear", "target": "val", "iou_method": "aligned", "metric": m, "class": "mean",
               "mean": 0.5, "std": 0.1, "significant": True} for m in ("IoU50", "5deg5cm")]
    cfg = cfg.model_copy(update={"gap_reference": None})  # a table of the reference target itself
    md = readme_table(cfg, table, deltas, [], learned)
    none = next(line for line in md.splitlines() if line.startswith("| none |"))
    linear = next(line for line in md.splitlines() if line.startswith("| linear |"))
    assert f"{DID_NOT_LEARN} (IoU50 0.0 ± 0.0 vs trivial 38.0)" in none and "0.0 ± 0.0" in none
    # Its numbers stay; its effect against an untrained baseline is not printed.
    assert "60.0 ± 10.0" in linear and "(+50.0" not in linear and "IoU50 60.0 ± 10.0 vs trivial 38.0" in linear
    assert "(+50.0 *)" in readme_table(cfg, table, deltas, [], [dict(r, learned=True) for r in learned])


def test_models_table_marks_each_model_that_did_not_learn(tmp_path, data):
    cfg = study(data, tmp_path / "out", models={"a": {"train": {"model": {"name": "baseline", "params": TINY_MODEL}}},
                                                 "b": {"train": {"model": {"name": "baseline", "params": TINY_MODEL}}}})
    cfg = cfg.model_copy(update={"targets": {**cfg.targets, "target": cfg.targets["val"]}})

    def result(val_ap: float) -> dict:
        summary = [{"variant": v, "target": tg, "iou_method": "aligned", "metric": m, "class": "mean",
                    "mean": val_ap if tg == "val" else val_ap / 2, "std": 0.0}
                   for v in ("none", "linear") for tg in ("val", "target") for m in ("IoU50", "5deg5cm")]
        deltas = [{"variant": "linear", "target": tg, "iou_method": "aligned", "metric": m, "class": "mean",
                   "mean": 0.1, "std": 0.0, "ci_low": 0.05, "ci_high": 0.15, "significant": True}
                  for tg in ("val", "target") for m in ("IoU50", "5deg5cm")]
        gaps = [{"variant": v, "target": "target", "iou_method": "aligned", "metric": m, "class": "mean",
                 "gap_closed": 0.25, "baseline_gap": 0.2} for v in ("none", "linear") for m in ("IoU50", "5deg5cm")]
        learned = [{"variant": v, "reference": "val", "iou_method": "aligned", "metric": "IoU50", "mean": val_ap,
                    "std": 0.0, "trivial": 0.38, "learned": val_ap > 0.38} for v in ("none", "linear")]
        return {"summary": summary, "deltas": deltas, "gaps": gaps, "learned": learned}

    rows = comparison_rows(cfg, {"a": result(0.9), "b": result(0.0)})
    md = models_table(cfg, rows)
    a = [line for line in md.splitlines() if line.startswith("| a |")]
    b = [line for line in md.splitlines() if line.startswith("| b |")]
    assert len(a) == len(b) == 2  # two variants, on the one non-reference target
    assert all(DID_NOT_LEARN not in line for line in a) and any("+25 %" in line for line in a)
    assert any("(+10.0 *)" in line for line in a)
    assert all(DID_NOT_LEARN in line and "+25 %" not in line and "(+10.0" not in line for line in b)
    assert all("vs trivial 38.0" in line for line in a + b)


@pytest.mark.parametrize("bad", ["IoU51", "oriented/IoU50"])
def test_floor_metric_is_validated(tmp_path, data, bad):
    from training.config import ConfigError

    cfg = study(data, tmp_path / "out").model_dump(mode="json")
    cfg.update(floor_metric=bad)
    with pytest.raises(ConfigError, match="floor_metric"):
        validate_study(AuditConfig, cfg, "study.yaml")
