"""The augmentation audit: config errors, the paired statistics on hand-made numbers, a tiny
audit end to end (2 variants x 2 seeds on fixture frames), resuming without retraining,
prediction equal to ``nocsforge predict``, and datagen-made data (the sensor-depth copy of a
training set differs from it in the depth only)."""
from __future__ import annotations

import csv
import json
import math
import pickle
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from nocsforge_testing import REPO, TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset
from training.config import ConfigError
from training.metrics import METRICS
from training.predict import predict_prepared
from studies.audit import execute_audit
from studies.config import (AuditConfig, AuditError, DataSpec, GenerateSpec, deep_merge, load_audit_config,
                                     validate_study)
from studies.data import ensure_data, generated_complete, prepare_target
from studies.statistics import paired_stats, spread


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    """Fixture frames: 6 train + 2 val of one set, and 2 'target' frames of other poses."""
    root = tmp_path_factory.mktemp("audit_data")
    frames = [render_frame(demo_objects(v)) for v in range(8)]
    src = write_nocsforge_dataset(root / "src", {"train": frames[:6], "val": frames[6:]})
    tgt = write_nocsforge_dataset(root / "tgt", {"val": [render_frame(demo_objects(v)) for v in (20, 21)]})
    return {"src": src, "tgt": tgt}


def tiny_audit(data: dict, out: Path, **over) -> dict:
    cfg = {
        "name": "tiny", "out": str(out),
        "sources": [{"root": str(data["src"]), "layout": "nocsforge", "split": "train"}],
        "targets": {"val": {"root": str(data["src"]), "split": "val"}, "shifted": {"root": str(data["tgt"]), "split": "val"}},
        "variants": {"none": {"augment": []},
                     "linear": {"label": "+linear shape", "augment": [{"name": "box_scale", "p": 0.5}]}},
        "gap_reference": "val",
        "seeds": [0, 1],
        "train": {"device": "cpu", "threads": 1, "data": {"n_points": 64, "n_model_points": 64, "batch_size": 6},
                  "model": {"name": "baseline", "params": TINY_MODEL}, "schedule": {"epochs": 1}},
        "predict": {"seed": 3},
    }
    cfg.update(over)
    return cfg


def validate(cfg: dict, source: str = "audit.yaml") -> AuditConfig:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return validate_study(AuditConfig, cfg, source)


# -- statistics ------------------------------------------------------------------------------
def test_paired_stats_hand_computed():
    # d = (0.05, 0.08, 0.04): mean 0.056667, std sqrt(((-.006667)^2 + .023333^2 + (-.016667)^2) / 2)
    # = 0.020817, sem 0.012019, t_{0.975, 2} = 4.302653 -> half width 0.051712.
    s = paired_stats([0.50, 0.60, 0.70], [0.55, 0.68, 0.74])
    assert s["n"] == 3
    assert s["mean"] == pytest.approx(0.0566667, abs=1e-6)
    assert s["std"] == pytest.approx(0.0208167, abs=1e-6)
    assert s["sem"] == pytest.approx(0.0120185, abs=1e-6)
    assert s["t_crit"] == pytest.approx(4.302653, abs=1e-6)
    assert s["ci_low"] == pytest.approx(0.0049546, abs=1e-6) and s["ci_high"] == pytest.approx(0.1083787, abs=1e-6)
    assert s["significant"] is True
    # d = (+0.02, -0.02, +0.03): mean 0.01, std 0.026458, interval [-0.0557, 0.0757] holds 0.
    s = paired_stats([0.5, 0.5, 0.5], [0.52, 0.48, 0.53])
    assert s["mean"] == pytest.approx(0.01) and s["std"] == pytest.approx(0.0264575, abs=1e-6)
    assert s["ci_low"] == pytest.approx(0.01 - 4.302653 * 0.0264575 / math.sqrt(3), abs=1e-6)
    assert s["ci_low"] < 0 < s["ci_high"] and s["significant"] is False
    # A 2-point gain seen on every seed with little spread is significant; the same mean
    # with a large spread is not: the point of paired seeds.
    assert paired_stats([0.40, 0.45, 0.50, 0.55], [0.42, 0.47, 0.52, 0.57])["significant"]
    assert not paired_stats([0.40, 0.45, 0.50, 0.55], [0.47, 0.40, 0.58, 0.53])["significant"]


def test_paired_stats_edge_cases():
    one = paired_stats([0.3], [0.5])
    assert one["n"] == 1 and one["mean"] == pytest.approx(0.2) and one["std"] is None and one["ci_low"] is None
    assert one["significant"] is False
    # A class missing for one seed (NaN AP) drops that pair only.
    s = paired_stats([0.1, float("nan"), 0.3, 0.2], [0.2, 0.9, 0.4, 0.3])
    assert s["n"] == 3 and s["mean"] == pytest.approx(0.1) and s["std"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="one value per seed"):
        paired_stats([0.1, 0.2], [0.1])
    assert spread([0.1, 0.3, None, float("nan")]) == {"n": 2, "mean": pytest.approx(0.2),
                                                       "std": pytest.approx(math.sqrt(0.02)), "min": 0.1, "max": 0.3}
    assert spread([])["mean"] is None


def test_deep_merge_replaces_leaves_and_lists():
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 1}
    assert deep_merge(base, {"a": {"c": [3]}, "e": 2}) == {"a": {"b": 1, "c": [3]}, "d": 1, "e": 2}
    assert base == {"a": {"b": 1, "c": [1, 2]}, "d": 1}


# -- config errors -----------------------------------------------------------------------------
@pytest.mark.parametrize("mutate, key", [
    (lambda c: c.update(colour="red"), "colour"),
    (lambda c: c["variants"]["linear"]["augment"].append({"name": "spin"}), "variants.linear.augment"),
    (lambda c: c["variants"]["linear"]["augment"].append({"name": "depth", "model": "structured_light"}),
     "variants.linear.augment"),
    (lambda c: c["train"].update(optim={"lrr": 1.0}), "train.optim.lrr"),
    (lambda c: c["train"]["data"].update(train=[]), "train.data"),
    (lambda c: c["train"]["schedule"].update(epochs=0), "train.schedule.epochs"),
    (lambda c: c.update(metrics=["IoU55"]), "metrics"),
    (lambda c: c.update(metrics=["oriented/IoU50"]), "oriented"),
    (lambda c: c.update(baseline="nothing"), "baseline"),
    (lambda c: c.update(gap_reference="mars"), "gap_reference"),
    (lambda c: c.update(seeds=[1, 1]), "seeds"),
    (lambda c: c["sources"][0].update(generate={"scene": "scenes/default.yaml", "out": "x", "frames": 2}), "sources.0"),
    (lambda c: c["targets"].update(bad={"generate": {"scene": "scenes/nope.yaml", "out": "x", "frames": 2}}),
     "targets.bad.generate"),
    (lambda c: c["targets"].update(bad={"generate": {"scene": "scenes/default.yaml", "out": "x", "frames": 2,
                                                     "overrides": {"lights": {"ambiant": [0, 1]}}}}),
     "ambiant"),
    (lambda c: c["targets"].update(**{"a b": c["targets"]["val"]}), "targets"),
    (lambda c: c["variants"]["linear"].update(sources=[{"root": "x", "split": "a/b"}]), "variants.linear.sources.0"),
])
def test_config_errors_name_the_file_and_key(tmp_path, data, mutate, key):
    cfg = tiny_audit(data, tmp_path / "out")
    mutate(cfg)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError) as err:
        load_audit_config(path)
    assert str(path) in str(err.value) and key in str(err.value), str(err.value)


def test_shape_steps_need_model_points_and_few_seeds_warn(tmp_path, data):
    cfg = tiny_audit(data, tmp_path / "out")
    cfg["train"]["data"]["n_model_points"] = 0
    with pytest.raises(ConfigError, match="n_model_points"):
        validate(cfg)
    path = tmp_path / "few.yaml"
    path.write_text(yaml.safe_dump(tiny_audit(data, tmp_path / "out")))
    with pytest.warns(UserWarning, match="fewer than 3 seeds"):
        load_audit_config(path)
    with pytest.raises(ConfigError, match="no such config file"):
        load_audit_config(tmp_path / "missing.yaml")


def test_generate_blocks_sharing_a_folder_must_agree(tmp_path, data):
    cfg = tiny_audit(data, tmp_path / "out")
    gen = {"scene": str(REPO / "scenes/default.yaml"), "out": str(tmp_path / "d"), "frames": 4, "seed": 0}
    cfg["targets"]["g1"] = {"generate": gen, "split": "val"}
    cfg["targets"]["g2"] = {"generate": {**gen, "seed": 1}, "split": "val"}
    with pytest.raises(ConfigError, match="targets.g2.generate writes .* like targets.g1.generate"):
        validate(cfg)
    cfg["targets"]["g2"] = {"generate": {**gen, "workers": 2}, "split": "train"}  # workers: not the data
    validate(cfg)


def test_shipped_study_configs_validate():
    paths = sorted((REPO / "configs" / "studies").glob("study_*.yaml"))
    assert REPO / "configs" / "studies" / "study_default.yaml" in paths
    for path in paths:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            cfg = load_audit_config(path)
        assert cfg.gap_reference in cfg.targets and cfg.baseline_name == "none", path
        # The depth-sensor copy repeats the source's train frames: same scene file and seed.
        src = cfg.sources[0].generate
        for v in ("sensor", "all"):
            g = cfg.variants[v].sources[0].generate
            assert (g.scene, g.seed, g.frames) == (src.scene, src.seed, src.frames - src.val_frames) and g.val_frames == 0, (path, v)
            assert deep_merge(src.scene_config().model_dump(), {"output": {"depth_sensor": g.overrides["output"]
                              ["depth_sensor"]}}) == g.scene_config().model_dump()


def test_a_study_reads_each_scene_once_and_validates_each_setup_once(tmp_path, data, monkeypatch):
    """Validated values travel: a scene file named by several generate blocks (with and
    without overrides) is read once per process, each training setup is validated once, and
    the runs are those setups at their seeds (equal to validating each run's config anew)."""
    import studies.config as study_config
    import studies.scenes as study_scenes
    from studies.audit import plan_audit_runs, select_variants
    from studies.config import train_config

    reads, checks = [], []
    read_yaml, parse_config = study_scenes.read_yaml, study_config.parse_config
    monkeypatch.setattr(study_scenes, "read_yaml", lambda p, what: reads.append(str(p)) or read_yaml(p, what))
    monkeypatch.setattr(study_config, "parse_config", lambda d, where: checks.append(where) or parse_config(d, where))
    scene = tmp_path / "scene.yaml"
    scene.write_text((REPO / "scenes" / "default.yaml").read_text())
    gen = {"scene": str(scene), "out": str(tmp_path / "clean"), "frames": 4, "val_frames": 1, "seed": 0}
    sensor = {**gen, "out": str(tmp_path / "sensor"), "val_frames": 0,
              "overrides": {"output": {"depth_sensor": [{"name": "depth", "model": "structured_light", "p": 1.0}]}}}
    raw = tiny_audit(data, tmp_path / "out")
    raw["targets"].update(g_val={"generate": gen, "split": "val"}, g_train={"generate": gen, "split": "train"})
    raw["variants"]["linear"]["sources"] = [{"generate": sensor, "split": "train"}]
    cfg = validate(raw)
    assert reads.count(str(scene)) == 1 and len(checks) == 2, (reads, checks)  # 2 variants
    g = cfg.targets["g_val"].generate
    assert g.scene_config() is cfg.targets["g_train"].generate.scene_config() is g.generated_scene()
    runs = plan_audit_runs(cfg.model_copy(update={"jobs": 3}))
    assert len(checks) == 2 and reads.count(str(scene)) == 1
    assert [(r.variant, r.seed) for r in runs] == [("none", 0), ("none", 1), ("linear", 0), ("linear", 1)]
    for r in runs:
        v = cfg.variants[r.variant]
        fresh = train_config(cfg, v.sources or cfg.sources, v.augment, r.seed, r.run_dir, "check")
        assert r.train_config.model_dump() == fresh.model_dump() and r.train_config.out_dir == r.run_dir
    assert len(plan_audit_runs(select_variants(cfg, ["none"]))) == 2 and len(checks) == 2 + 4  # + the fresh ones
    # Another config (a changed train block) validates its own setups.
    changed = cfg.model_copy(update={"train": cfg.train.model_copy(update={"optim": cfg.train.optim.model_copy(
        update={"lr": 0.5})})})
    assert all(r.train_config.optim.lr == 0.5 for r in plan_audit_runs(changed)) and len(checks) == 8
    # An edited scene file is read again.
    scene.write_text(scene.read_text() + "\n# edited\n")
    validate(raw)
    assert reads.count(str(scene)) == 2


# -- end to end --------------------------------------------------------------------------------
def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def audited(tmp_path_factory, data) -> dict:
    out = tmp_path_factory.mktemp("audit") / "out"
    # Three headline metrics, one of each kind (IoU, legacy IoU, pose), instead of the default
    # seven: the report's figures draw a panel per headline metric, and every stored number
    # (runs.csv, deltas, gaps) still covers all metrics.
    cfg = validate(tiny_audit(data, out, metrics=["IoU50", "legacy/IoU50", "5deg5cm"]))
    logs: list[str] = []
    results = execute_audit(cfg, log=logs.append)
    return {"cfg": cfg, "out": out, "results": results, "logs": logs}


@pytest.mark.slow
@pytest.mark.integration
def test_audit_runs_end_to_end(audited):
    out, results = audited["out"], audited["results"]
    runs = results["runs"]
    assert sorted((r["variant"], r["seed"]) for r in runs) == [("linear", 0), ("linear", 1), ("none", 0), ("none", 1)]
    assert all(r["status"] == "trained" and set(r["targets"]) == {"val", "shifted"} for r in runs)
    for name in ("report.md", "report.html", "runs.csv", "curves.csv", "summary.csv", "deltas.csv", "gaps.csv",
                 "results.json", "readme_table.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert figures == sorted(f"{t}_{k}.png" for t in ("val", "shifted")
                             for k in ("per_variant", "effects", "class_deltas", "ap_curves"))
    # The HTML page is self-contained: every figure embedded, nothing linked.
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(figures) and "figures/" not in page and "http" not in page
    md = (out / "report.md").read_text()
    assert all(f"figures/{f}" in md for f in figures) and "+linear shape" in md and "legacy/IoU50" in md
    # Every number of every run: 4 runs x 2 targets x 2 IoU methods x 8 metrics x 7 classes.
    rows = read_csv(out / "runs.csv")
    assert len(rows) == 4 * 2 * 2 * len(METRICS) * 7
    saved = json.loads((out / "results.json").read_text())
    assert len(saved["runs"]) == 4 and saved["baseline"] == "none"
    # Each variant against the trivial predictor on the source's val split (studies.floor).
    floor = json.loads((out / "floor" / "centroid" / "val" / "metrics.json").read_text())
    assert [r["variant"] for r in saved["learned"]] == ["none", "linear"] and len(read_csv(out / "learned.csv")) == 2
    for r in saved["learned"]:
        assert r["trivial"] == floor["methods"]["aligned"]["metrics"]["IoU50"]["mean"]
        assert r["learned"] == (r["mean"] > r["trivial"]) and ("vs trivial" in md)
    for r in saved["runs"]:
        metrics = json.loads((Path(r["run_dir"]) / "eval" / "shifted" / "metrics.json").read_text())
        assert r["targets"]["shifted"]["aligned"] == metrics["methods"]["aligned"]["metrics"]
        assert metrics["num_frames"] == 2
    # The paired deltas are the per-seed differences of the stored APs.
    ap = {(r["variant"], int(r["seed"]), r["target"], r["iou_method"], r["metric"], r["class"]):
          float(r["ap"]) if r["ap"] else np.nan for r in rows}
    checked = 0
    for d in saved["deltas"]:
        if d["target"] == "val" and d["iou_method"] == "aligned" and d["class"] == "mean":
            checked += 1
            diffs = [ap[("linear", s, "val", "aligned", d["metric"], "mean")] - ap[("none", s, "val", "aligned",
                                                                                   d["metric"], "mean")] for s in (0, 1)]
            assert d["n"] == 2 and d["mean"] == pytest.approx(np.mean(diffs), abs=1e-9)
            assert d["std"] == pytest.approx(np.std(diffs, ddof=1), abs=1e-9)
    assert checked == len(METRICS)  # linear against none, one row per metric
    checked = 0
    # Gaps: reference - target per variant, and the baseline's share closed is 0 by definition.
    for g in saved["gaps"]:
        if g["class"] == "mean" and g["metric"] == "IoU25" and g["iou_method"] == "aligned":
            checked += 1
            means = [ap[(g["variant"], s, "val", "aligned", "IoU25", "mean")] -
                     ap[(g["variant"], s, "shifted", "aligned", "IoU25", "mean")] for s in (0, 1)]
            assert g["drop_mean"] == pytest.approx(np.mean(means), abs=1e-9)
    assert checked == 2  # val - shifted for each variant
    assert len(read_csv(out / "curves.csv")) == 4 * 2 * 2 * 7 * (101 + 61 + 21)


@pytest.mark.slow
def test_second_run_resumes_without_training(audited, monkeypatch):
    out, cfg = audited["out"], audited["cfg"]
    ckpts = sorted(out.glob("runs/*/seed*/checkpoint.pt"))
    evals = sorted(out.glob("runs/*/seed*/eval/*/metrics.json"))
    assert len(ckpts) == 4 and len(evals) == 8
    before = {p: p.stat().st_mtime_ns for p in ckpts + evals}
    logs: list[str] = []
    loads: list[str] = []
    torch_load = torch.load
    monkeypatch.setattr(torch, "load", lambda f, *a, **k: loads.append(str(f)) or torch_load(f, *a, **k))
    results = execute_audit(cfg, log=logs.append)
    monkeypatch.undo()
    assert sorted(loads) == [str(p) for p in ckpts]  # each checkpoint loaded once (its model config: the stamp)
    assert [r["status"] for r in results["runs"]] == ["reused"] * 4
    assert {p: p.stat().st_mtime_ns for p in ckpts + evals} == before
    assert not any("training" in line or "evaluated" in line for line in logs)
    assert results["summary"] == audited["results"]["summary"] and results["deltas"] == audited["results"]["deltas"]
    # The same out dir with another training setting is refused, naming the difference.
    changed = cfg.model_copy(update={"train": cfg.train.model_copy(update={"optim": cfg.train.optim.model_copy(
        update={"lr": 0.5})})})
    with pytest.raises(AuditError, match="optim.lr"):
        execute_audit(changed, log=logs.append)


@pytest.mark.slow
def test_prepared_prediction_equals_nocsforge_predict(audited, data, tmp_path):
    from training.inference import load_checkpoint
    from training.predict import predict_split

    run = audited["out"] / "runs" / "linear" / "seed1"
    model = load_checkpoint(run / "checkpoint.pt").model
    spec = DataSpec(root=data["tgt"], split="val")
    prepared = prepare_target("shifted", spec, n_points=64, seed=3)
    mine = predict_prepared(model, prepared, batch_size=2)
    paths = predict_split(model, data["tgt"], tmp_path / "pred", split="val", n_points=64, seed=3, progress=False)
    stored = pickle.loads((run / "eval" / "shifted" / "results_shifted.pkl").read_bytes())
    assert len(mine) == len(paths) == len(stored) == 2
    for a, path, c in zip(mine, paths, stored):
        b = pickle.loads(path.read_bytes())
        assert set(a) == set(b) and a["image_path"] == b["image_path"]
        for k in b:
            if k == "image_path":
                continue
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-5, err_msg=k)
            np.testing.assert_allclose(c[k], b[k], rtol=0, atol=1e-5, err_msg=k)
        assert len(b["pred_class_ids"]) == 3  # three category objects per fixture frame


class NeedsEverything(torch.nn.Module):
    """A predictor that declares RGB, K and a prior (as SGPA, GSNet, FAP-Net do) and whose
    every output depends on all of them."""

    needs_rgb = needs_intrinsics = needs_prior = True

    def forward(self, b):
        t = (b["points"].mean(1) + 0.01 * b["rgb"].mean((1, 2, 3))[:, None] + 1e-4 * b["K"][:, 0, 0, None]
             + 0.1 * b["prior"].mean(1) + 1e-4 * b["crop_box"][:, :1] + 1e-6 * b["choose"].double().mean(1, True))
        size = 0.2 * b["prior"].abs().amax(1) + 0.01 + 0.01 * b["mask"].double().mean((1, 2))[:, None]
        return {"R": torch.eye(3).expand(len(t), 3, 3), "t": t.float(), "size": size.float()}


def test_prepared_targets_carry_what_the_model_declares(data, tmp_path):
    """A study evaluates an RGB + K + prior model on exactly the inputs nocsforge predict gives it
    (a KeyError before: the prepared targets held points only)."""
    from training.predict import model_inputs, predict_split

    model = NeedsEverything()
    prior = np.random.default_rng(0).uniform(-0.5, 0.5, (6, 16, 3)).astype(np.float32)
    inputs = model_inputs(model, 32, prior)
    spec = DataSpec(root=data["tgt"], split="val")
    prepared = prepare_target("shifted", spec, n_points=64, seed=3, with_rgb=True, crop_size=32, with_intrinsics=True)
    mine = predict_prepared(model, prepared, batch_size=2, prior=prior)
    paths = predict_split(model, data["tgt"], tmp_path / "pred", split="val", n_points=64, seed=3, progress=False,
                          inputs=inputs)
    assert len(mine) == len(paths) == 2
    for a, path in zip(mine, paths):
        b = pickle.loads(path.read_bytes())
        for k in b:
            if k != "image_path":
                np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-6, err_msg=k)
    with pytest.raises(KeyError):  # without the declared inputs the model cannot run
        predict_prepared(model, prepare_target("shifted", spec, n_points=64, seed=3), batch_size=2, prior=prior)


# -- datagen-made data -------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.integration
def test_generate_blocks_make_paired_data_and_skip_when_complete(tmp_path):
    scene = str(REPO / "scenes" / "default.yaml")
    # As in the default study: the clean set also has a val split, the sensor copy only the
    # train frames; frame (split, i) depends on (scene, seed, split, i) only. Both render at a
    # quarter of the default camera's size (the same for both): the pairing does not depend on it.
    small = {"camera": {"width": 160, "height": 120, "intrinsics": {"fx": 144.0, "fy": 144.0, "cx": 80.0, "cy": 60.0}}}
    clean = {"scene": scene, "out": str(tmp_path / "clean"), "frames": 3, "val_frames": 1, "seed": 5,
             "overrides": small}
    sensor = {**clean, "out": str(tmp_path / "sensor"), "frames": 2, "val_frames": 0,
              "overrides": {**small, "output": {"depth_sensor": [{"name": "depth", "model": "structured_light",
                                                                  "p": 1.0}]}}}
    cfg = validate({"name": "gen", "out": str(tmp_path / "study"), "seeds": [0],
                    "sources": [{"generate": clean}], "targets": {"t": {"generate": sensor, "split": "train"}},
                    "variants": {"none": {}}})
    logs: list[str] = []
    ensure_data(cfg, log=logs.append)
    assert generated_complete(GenerateSpec(**clean)) and generated_complete(GenerateSpec(**sensor))
    for i in range(2):
        a, b = (tmp_path / d / "train" / "00000" / f"{i:04d}" for d in ("clean", "sensor"))
        for suffix in ("_mask.png", "_coord.png", "_color.png", "_meta.txt", "_label.json"):
            assert Path(f"{a}{suffix}").read_bytes() == Path(f"{b}{suffix}").read_bytes(), suffix
        da, db = (cv2.imread(f"{p}_depth.png", cv2.IMREAD_UNCHANGED) for p in (a, b))
        on = cv2.imread(f"{a}_mask.png", cv2.IMREAD_UNCHANGED) != 255
        assert da.shape == (120, 160) and on.sum() > 100  # the small camera, objects in view
        # Sensor depth on the objects (and a 2-pixel band: edges), the background's depth elsewhere.
        far = cv2.dilate(on.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
        assert (da[on] != db[on]).mean() > 0.3 and np.array_equal(da[far], db[far])
    logs.clear()
    ensure_data(cfg, log=logs.append)  # complete: nothing is generated again
    assert not any("generating" in line for line in logs)


def test_cli(tmp_path, data, capsys):
    from studies.audit import main

    path = tmp_path / "audit.yaml"
    path.write_text(yaml.safe_dump(tiny_audit(data, tmp_path / "out")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        assert main(["--config", str(path), "--dry-run"]) == 0
        assert "run linear seed 1" in capsys.readouterr().out and not (tmp_path / "out").exists()
        bad = tiny_audit(data, tmp_path / "out", seeds=[])
        path.write_text(yaml.safe_dump(bad))
        assert main(["--config", str(path)]) == 2
    assert f"{path}" in capsys.readouterr().err


def test_cli_variants_runs_a_subset_with_the_baseline(tmp_path, data, capsys):
    from studies.audit import main

    variants = {"none": {"augment": []}, "linear": {"augment": [{"name": "box_scale", "p": 0.5}]},
                "jitter": {"augment": [{"name": "jitter", "p": 1.0}]}}
    path = tmp_path / "audit.yaml"
    path.write_text(yaml.safe_dump(tiny_audit(data, tmp_path / "out", variants=variants, baseline="none")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        assert main(["--config", str(path), "--dry-run", "--variants", "jitter"]) == 0
        out = capsys.readouterr().out
        assert "run none seed 0" in out and "run jitter seed 1" in out and "run linear" not in out
        assert main(["--config", str(path), "--dry-run", "--variants", "jitter,lineer"]) == 2
    err = capsys.readouterr().err
    assert "--variants: 'lineer'" in err and "'linear'" in err and "Traceback" not in err


def test_eval_stamp_names_the_model_config_so_a_new_setting_re_evaluates():
    """A stored evaluation is reused only for an equal stamp: the same checkpoint loaded with a
    setting that a later version added (GSNet's refine_iters) must not reuse the old metrics."""
    from training.models.gsnet import GSNet
    from studies.runs import eval_stamp

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cfg = load_audit_config(REPO / "configs" / "studies" / "study_default.yaml")
    small = {"n_prior": 16, "rgb_dim": 4, "cnn_base": 4, "psp_channels": 16, "gcn_dims": (4, 8), "supports": 1,
             "neighbours": 2, "sph_dim": 4, "sph_grid": (2, 4), "local_dim": 8, "global_dim": 8, "head_dims": (8, 8)}
    a = eval_stamp(cfg, GSNet(**small), "sha", "data", 256)
    assert a == eval_stamp(cfg, GSNet(**small), "sha", "data", 256)
    assert a != eval_stamp(cfg, GSNet(**small, refine_iters=0), "sha", "data", 256)
    assert a["model"]["refine_iters"] == 20
