"""Transfer studies: train on a source, evaluate on its validation split and on targets, and
report the gap per metric and class. A target identical to the source's validation split has
no gap; a target whose depth is 15 cm off (every point pushed back) loses the IoU metrics."""
from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import pytest
import yaml

from nocsforge_testing import TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import ConfigError
from training.metrics import METRICS
from studies.config import AuditError
from studies.transfer import execute_transfer, load_transfer_config, main


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("transfer_data")
    frames = [render_frame(demo_objects(v)) for v in range(8)]
    src = write_nocsforge_dataset(root / "src", {"train": frames[:6], "val": frames[6:]})
    far = [render_frame(demo_objects(v)) for v in (6, 7)]  # the val frames, measured 15 cm too far
    for f in far:
        f.depth_m = f.depth_m + 0.15
    return {"src": src, "far": write_nocsforge_dataset(root / "far", {"val": far})}


def transfer_cfg(data: dict, out: Path, **over) -> dict:
    cfg = {
        "name": "tiny_transfer", "out": str(out),
        "sources": [{"root": str(data["src"]), "split": "train"}],
        "source_val": {"root": str(data["src"]), "split": "val"},
        "targets": {"same": {"root": str(data["src"]), "split": "val"}, "far": {"root": str(data["far"]), "split": "val"}},
        "augment": [{"name": "jitter", "p": 1.0}],
        "seeds": [0, 1],
        "train": {"device": "cpu", "threads": 1, "data": {"n_points": 64, "n_model_points": 0, "batch_size": 6},
                  "model": {"name": "baseline", "params": TINY_MODEL}, "schedule": {"epochs": 3},
                  "optim": {"lr": 3e-3}},
    }
    cfg.update(over)
    return cfg


def load(cfg: dict, path: Path):
    path.write_text(yaml.safe_dump(cfg))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return load_transfer_config(path)


@pytest.fixture(scope="module")
def transferred(tmp_path_factory, data) -> dict:
    tmp = tmp_path_factory.mktemp("transfer")
    # Three headline metrics (one of each kind) instead of the default seven keep the report's
    # figures small; the gaps and results still cover every metric.
    cfg = load(transfer_cfg(data, tmp / "out", metrics=["IoU50", "legacy/IoU50", "5deg5cm"]), tmp / "transfer.yaml")
    return {"cfg": cfg, "path": tmp / "transfer.yaml", "results": execute_transfer(cfg, log=lambda m: None)}


def gap(results: dict, target: str, metric: str, cls: str = "mean", method: str = "aligned") -> dict:
    (row,) = [g for g in results["gaps"] if (g["target"], g["metric"], g["class"], g["iou_method"]) ==
              (target, metric, cls, method)]
    return row


@pytest.mark.slow
@pytest.mark.integration
def test_transfer_reports_the_gap(transferred):
    results, out = transferred["results"], transferred["cfg"].out
    assert [r["status"] for r in results["runs"]] == ["trained", "trained"]
    assert all(set(r["targets"]) == {"source_val", "same", "far"} for r in results["runs"])
    # One row per target x IoU method x metric x class, none for the source itself.
    assert len(results["gaps"]) == 2 * 2 * len(METRICS) * 7
    with open(out / "gaps.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == len(results["gaps"])
    # The same data: the same predictions, so no gap at all, and nothing "significant".
    assert sum(g["target"] == "same" for g in results["gaps"]) == 2 * len(METRICS) * 7
    for g in results["gaps"]:
        if g["target"] == "same":
            assert g["drop_mean"] in (0.0, None) and not g["drop_significant"], g
            assert g["source_mean"] == g["target_mean"]
    # 15 cm of depth error moves every box by about its own size: IoU25 collapses (a few
    # optimiser steps of a tiny model get about 20 % on the source's validation frames).
    g = gap(results, "far", "IoU25")
    assert g["target_mean"] < 0.02 and g["source_mean"] > 0.1
    assert g["drop_mean"] == pytest.approx(g["source_mean"] - g["target_mean"], abs=1e-9)
    assert g["relative_drop"] == pytest.approx(g["drop_mean"] / g["source_mean"])
    # The drop is paired over the two models: its mean is the mean of the per-model drops.
    per_model = [r["targets"]["source_val"]["aligned"]["IoU25"]["mean"] - r["targets"]["far"]["aligned"]["IoU25"]["mean"]
                 for r in results["runs"]]
    assert gap(results, "far", "IoU25")["drop_n"] == 2
    assert gap(results, "far", "IoU25")["drop_mean"] == pytest.approx(sum(per_model) / 2, abs=1e-9)
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    assert "## Gap: source_val -> far" in md and "relative drop" in md
    assert page.count("data:image/png;base64,") == 3 and "figures/" not in page
    assert json.loads((out / "results.json").read_text())["gaps"] == results["gaps"]


@pytest.mark.slow
def test_checkpoints_are_evaluated_without_training(transferred, data, tmp_path):
    first = transferred["cfg"].out / "runs" / "seed0" / "checkpoint.pt"
    # One target besides the source's validation split ('same' holds those frames again).
    far = {"far": {"root": str(data["far"]), "split": "val"}}
    cfg = load(transfer_cfg(data, tmp_path / "out", checkpoints=[str(first)], targets=far), tmp_path / "given.yaml")
    results = execute_transfer(cfg, log=lambda m: None)
    assert [r["status"] for r in results["runs"]] == ["given"]
    assert not (tmp_path / "out" / "runs" / "checkpoint0" / "run.json").exists()
    # The same model on the same target inputs gives the same numbers as in the trained study.
    trained = transferred["results"]["runs"][0]["targets"]
    assert set(results["runs"][0]["targets"]) == {"source_val", "far"}
    assert results["runs"][0]["targets"] == {k: trained[k] for k in ("source_val", "far")}
    missing = load(transfer_cfg(data, tmp_path / "out2", checkpoints=[str(tmp_path / "nope.pt")]), tmp_path / "m.yaml")
    with pytest.raises(AuditError, match="nope.pt does not exist"):
        execute_transfer(missing, log=lambda m: None)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.slow
def test_cli_resumes_and_prints_the_gap(transferred, capsys):
    assert main(["--config", str(transferred["path"])]) == 0
    out = capsys.readouterr().out
    assert "far: IoU50 drop" in out and "same: 5deg5cm drop +0.0 points" in out
    runs = json.loads((transferred["cfg"].out / "results.json").read_text())["runs"]
    assert [r["status"] for r in runs] == ["reused", "reused"]


@pytest.mark.parametrize("mutate, key", [
    (lambda c: c["targets"].update(source_val=c["source_val"]), "source_val"),
    (lambda c: c.pop("source_val"), "source_val"),
    (lambda c: c.update(augment=[{"name": "depth", "model": "tof"}]), "augment"),
    (lambda c: c.update(targets={}), "targets"),
    (lambda c: c.update(checkpoints=[]), "checkpoints"),
    (lambda c: c["train"].update(epochs=3), "train.epochs"),
])
def test_config_errors_name_the_key(tmp_path, data, mutate, key):
    cfg = transfer_cfg(data, tmp_path / "out")
    mutate(cfg)
    path = tmp_path / "bad.yaml"
    with pytest.raises(ConfigError) as err:
        load(cfg, path)
    assert str(path) in str(err.value) and key in str(err.value), str(err.value)
    assert main(["--config", str(path)]) == 2


def test_shipped_transfer_configs_validate():
    """The default transfer report evaluates the default audit's baseline models and reads
    the same data (so it is generated once)."""
    from studies.config import load_audit_config

    repo = Path(__file__).resolve().parents[2] / "configs" / "studies"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        audit = load_audit_config(repo / "study_default.yaml")
        paths = sorted(repo.glob("transfer_*.yaml"))
        assert paths, f"no transfer_*.yaml in {repo}"
        for path in paths:
            cfg = load_transfer_config(path)
            assert cfg.source_val == audit.targets["source_val"] and cfg.sources == audit.sources, path
            if path.name == "transfer_default.yaml":
                assert cfg.targets["target"] == audit.targets["target"], path
            else:  # a real-data target (transfer_ycbv.yaml: YCB-V in the BOP layout)
                assert set(cfg.targets) and all(t.layout == "bop" for t in cfg.targets.values()), path
            assert cfg.checkpoints == [audit.out / "runs" / "none" / f"seed{s}" / "checkpoint.pt" for s in audit.seeds]
