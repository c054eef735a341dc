"""``nocsforge transfer --config FILE``: train on source domain(s), evaluate on the source's
own validation split and on target domain(s), and report the gap (metric drop) per metric
and class — the synthetic-to-real question of CAMERA25 -> REAL275 (Wang et al., CVPR 2019).

```yaml
name: camera_to_real
out: out/transfer/camera_to_real
sources: [{generate: {scene: scenes/default.yaml, out: out/data/src, frames: 500, val_frames: 100}, split: train}]
source_val: {generate: {scene: scenes/default.yaml, out: out/data/src, frames: 500, val_frames: 100}, split: val}
targets:
  real275: {layout: real275, root: data/REAL275, split: test}
augment: []                  # the training augment block (training.config)
seeds: [0, 1, 2]             # one model per seed; the gap is paired over seeds
checkpoints: null            # or [run/checkpoint.pt, ...]: evaluate these, train nothing
train: {...}; predict: {...}; iou_methods: [aligned, legacy]; metrics: [...]; confidence: 0.95
```

The keys shared with ``nocsforge audit`` (data and generate blocks, ``train``, ``predict``,
metrics, resume rules, prediction with ground-truth masks) behave as documented in
studies.audit. Outputs in ``out``: ``report.md``, ``report.html`` (self-contained),
``gaps.csv`` (per target, IoU method, metric, class: source mean, target mean, the paired
drop with its interval), ``runs.csv``, ``curves.csv``, ``summary.csv``, ``results.json``.
The models' source-val result is read against the trivial predictor (:mod:`studies.floor`,
``floor_metric``): below it, the report says the model did not learn in this budget and gives
its numbers without drops (a gap of an untrained model says nothing about the domains).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np
from pydantic import Field, field_validator, model_validator

from augment.pipeline import AugmentBlock
from training.config import ConfigError
from training.metrics import METRICS
from nocsforge_core.report import (Report, curves_figure, heatmap_figure, mean_std, seed_points_figure, signed_interval,
                             write_csv, write_json)
from studies.config import (NAME_PATTERN, AuditError, DataSpec, Log, StudyConfig, VariantConfig, log_stderr,
                                     read_study_yaml, training_setups, validate_study)
from studies.data import ensure_data
from studies.floor import DID_NOT_LEARN, floor_kind, floor_summary, learned_rows, verdict
from studies.progress import ProgressLog
from studies.runs import RunRecord, RunSpec, describe_plan, evaluate_runs, train_runs
from studies.statistics import paired_stats, spread
from studies.tables import Table, curve_panels, curve_rows, mean_curves, metric_rows, summary_rows

SOURCE_VAL = "source_val"
MODEL = "model"  # the one "variant" of a transfer study


class TransferConfig(StudyConfig):
    source_val: DataSpec
    targets: dict[str, DataSpec] = Field(min_length=1)
    augment: AugmentBlock = Field(default_factory=AugmentBlock)
    checkpoints: list[Path] | None = Field(None, min_length=1)

    @field_validator("augment")
    @classmethod
    def _trainable(cls, block):
        return VariantConfig(augment=block).augment  # the audit's check: sample steps only

    @model_validator(mode="after")
    def _target_names(self) -> "TransferConfig":
        for n in self.targets:
            if n == SOURCE_VAL or not NAME_PATTERN.match(n):
                raise ValueError(f"targets: name {n!r} is a folder name (letters, digits, _ . + -) and not "
                                 f"{SOURCE_VAL!r} (the source's validation split)")
        return self

    def eval_targets(self) -> dict[str, DataSpec]:
        return {SOURCE_VAL: self.source_val, **self.targets}


def load_transfer_config(path: str | Path) -> TransferConfig:
    """Read and validate a transfer YAML (see the module docstring)."""
    return validate_study(TransferConfig, read_study_yaml(path), str(path))


def plan_transfer_runs(cfg: TransferConfig) -> list[RunSpec]:
    if cfg.checkpoints:
        return [RunSpec(MODEL, k, cfg.out / "runs" / f"checkpoint{k}", None, Path(p))
                for k, p in enumerate(cfg.checkpoints)]
    setup = training_setups(cfg)["training"]  # validated with the config
    return [RunSpec(MODEL, s, cfg.out / "runs" / f"seed{s}", setup.run_config(s, cfg.out / "runs" / f"seed{s}"))
            for s in cfg.seeds]


def transfer_gap_rows(table: Table, targets: Sequence[str], methods: Sequence[str], seeds: Sequence[int],
                      confidence: float) -> list[dict]:
    """Per target (other than the source's validation), IoU method, metric and class: the
    drop source_val - target, paired over seeds, and the relative drop."""
    rows = []
    for tg in targets:
        if tg == SOURCE_VAL:
            continue
        for m in methods:
            for metric in METRICS:
                for cls in table.classes:
                    src = table.values(MODEL, SOURCE_VAL, m, metric, cls, seeds)
                    tgt = table.values(MODEL, tg, m, metric, cls, seeds)
                    drop = paired_stats(tgt, src, confidence)  # source - target: > 0 is a loss
                    s_mean, t_mean = spread(src)["mean"], spread(tgt)["mean"]
                    rel = None if drop["mean"] is None or not s_mean else drop["mean"] / s_mean
                    rows.append({"target": tg, "iou_method": m, "metric": metric, "class": cls,
                                 "source_mean": s_mean, "source_std": spread(src)["std"], "target_mean": t_mean,
                                 "target_std": spread(tgt)["std"], "relative_drop": rel,
                                 **{f"drop_{k}": v for k, v in drop.items()}})
    return rows


def _drop(row: dict) -> dict:
    return {k[5:]: v for k, v in row.items() if k.startswith("drop_")}


def transfer_report(cfg: TransferConfig, records: Sequence[RunRecord], table: Table, gaps: list[dict],
                    wall_s: float, config_path: str | None, learned: Sequence[dict] = ()) -> Report:
    seeds = [r.seed for r in records]
    idle = any(not r["learned"] for r in learned)
    head = cfg.headline()
    gby = {(g["target"], g["iou_method"], g["metric"], g["class"]): g for g in gaps}
    rep = Report(f"Transfer study: {cfg.name}")
    how = (f"{len(records)} given checkpoints" if cfg.checkpoints else
           f"{len(records)} models (seeds {seeds}; {sum(r.status == 'trained' for r in records)} trained now)")
    rep.text(f"{how}, each evaluated on the source's validation split and {len(cfg.targets)} target(s). "
             f"This invocation took {wall_s / 60:.1f} min" + (f"; config `{config_path}`." if config_path else "."))
    if len(records) < 3:
        rep.text(f"**Only {len(records)} model(s): the drops' intervals are missing or wide.**")
    rep.heading("Setup")
    rep.table(["role", "data"], [["training", "; ".join(s.describe() for s in cfg.sources)],
                                 [SOURCE_VAL, cfg.source_val.describe()]]
              + [[f"target {n}", s.describe()] for n, s in cfg.targets.items()])
    rep.text("Augmentation: " + (", ".join(f"`{s['name']}`" for s in cfg.augment) or "none")
             + f". Model `{cfg.train.model.name}`, "
             + (f"{cfg.train.schedule.steps} steps" if cfg.train.schedule.steps else f"{cfg.train.schedule.epochs} epochs")
             + ". Ground-truth masks as detections.")
    for r in learned:
        rep.text(f"**{SOURCE_VAL} against the trivial predictor: {verdict(r)}.**"
                 + (" The drops below are not reported: an untrained model's gap says nothing about the domains."
                    if not r["learned"] else ""))
    for tg in cfg.targets:
        rep.heading(f"Gap: {SOURCE_VAL} -> {tg}")
        rows = []
        for label, m, metric in head:
            g = gby[(tg, m, metric, "mean")]
            rel = "-" if g["relative_drop"] is None else f"{100 * g['relative_drop']:.0f} %"
            rows.append([label, mean_std(g["source_mean"], g["source_std"]), mean_std(g["target_mean"], g["target_std"]),
                         DID_NOT_LEARN if idle else signed_interval(_drop(g)), "-" if idle else rel])
        rep.table(["metric", f"{SOURCE_VAL}, %", f"{tg}, %", "drop, points", "relative drop"], rows,
                  f"mAP, mean ± std over models; drop = {SOURCE_VAL} - {tg} paired over models "
                  f"[{100 * cfg.confidence:.0f} % t interval], * = excludes 0")
        rep.table(["class"] + [h[0] for h in head],
                  [[c] + [DID_NOT_LEARN if idle else signed_interval(_drop(gby[(tg, m, metric, c)]))
                          for _, m, metric in head] for c in table.classes],
                  f"drop per class, points ({SOURCE_VAL} - {tg})")
    domains = list(cfg.eval_targets())
    panels = {label: {d: table.values(MODEL, d, m, metric, "mean", seeds) for d in domains} for label, m, metric in head}
    rep.figure("per_domain", seed_points_figure(panels, "mAP per domain (points: models)"),
               "mAP on the source's validation split and on each target; points are models, bars mean ± 1 std")
    mats = {tg: np.array([[np.nan if gby[(tg, m, metric, c)]["drop_mean"] is None else gby[(tg, m, metric, c)]["drop_mean"]
                           for c in table.classes] for _, m, metric in head]) for tg in cfg.targets}
    rep.figure("class_drops", heatmap_figure(mats, [h[0] for h in head], table.classes, "drop per class and metric",
                                             cbar_label="drop, points"), f"per-class drop {SOURCE_VAL} - target")
    curves: dict[str, tuple] = {}
    for d in domains:
        for curve, (x, lines) in mean_curves(records, lambda r: d, d, cfg.primary_iou).items():
            curves.setdefault(curve, (x, {}))[1].update(lines)
    panels_c, lims = curve_panels(curves, cfg.primary_iou)
    rep.figure("ap_curves", curves_figure(panels_c, "AP versus threshold per domain, mean ± std over models", lims),
               "mean AP over classes against the IoU, rotation and translation thresholds, per domain")
    rep.heading("Notes")
    rep.bullets([
        "AP: NOCS / SPD protocol (training.evaluate); `legacy/...` metrics use NOCS's buggy IoU of the published "
        f"tables, the others the {cfg.primary_iou} IoU.",
        "The drop is paired by model: each model is evaluated on both domains with the same points per frame seed.",
        "Every number: gaps.csv, runs.csv, curves.csv, summary.csv, results.json; per model "
        "runs/<run>/eval/<domain>/metrics.json.",
    ])
    return rep


def execute_transfer(cfg: TransferConfig, log: Log = log_stderr, config_path: str | None = None) -> dict:
    """Generate data, train (or take the checkpoints), evaluate, write the report; returns
    the content of ``results.json``."""
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_json(cfg.out / "transfer_config.json", cfg.model_dump(mode="json"))
    ensure_data(cfg, log)
    runs = plan_transfer_runs(cfg)
    status = train_runs(runs, cfg.jobs, log)
    records = evaluate_runs(cfg, runs, cfg.eval_targets(), status, log)
    rows = metric_rows(records)
    table = Table(rows)
    seeds = [r.seed for r in runs]
    gaps = transfer_gap_rows(table, list(cfg.eval_targets()), cfg.iou_methods, seeds, cfg.confidence)
    write_csv(cfg.out / "runs.csv", rows)
    write_csv(cfg.out / "curves.csv", curve_rows(records))
    write_csv(cfg.out / "summary.csv", summary_rows(table, [MODEL], list(cfg.eval_targets()), cfg.iou_methods, seeds))
    write_csv(cfg.out / "gaps.csv", gaps)
    model_name = cfg.train.model.name
    if cfg.checkpoints:  # the checkpoints name their model
        from training.inference import read_checkpoint

        model_name = read_checkpoint(Path(cfg.checkpoints[0])).get("model_name", model_name)
    floor = floor_summary(cfg, SOURCE_VAL, cfg.source_val, model_name, log)
    method, metric = cfg.floor()
    learned = learned_rows(table, floor, [MODEL], SOURCE_VAL, method, metric, seeds)
    wall = time.perf_counter() - t0
    results = {
        "name": cfg.name, "config": cfg.model_dump(mode="json"), "config_file": config_path, "wall_s": wall,
        "units": "AP in [0, 1]; drop = source_val - target",
        "runs": [{"seed": r.seed, "run_dir": str(r.run_dir), "status": r.status,
                  "targets": {t: {m: s["methods"][m]["metrics"] for m in s["iou_methods"]} for t, s in r.evals.items()}}
                 for r in records],
        "gaps": gaps, "learned": learned,
        "floor": {"reference": SOURCE_VAL, "kind": floor_kind(model_name),
                  "metrics": {m: floor["methods"][m]["metrics"] for m in floor["iou_methods"]}},
    }
    write_json(cfg.out / "results.json", results)
    transfer_report(cfg, records, table, gaps, wall, config_path, learned).write(cfg.out)
    log(f"[transfer] wrote {cfg.out / 'report.md'} and {cfg.out / 'report.html'}")
    return results


# ----------------------------------------------------------------------------- CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="transfer config YAML (see studies/transfer.py)")
    parser.add_argument("--jobs", type=int, default=None, help="override jobs: training processes at once")
    parser.add_argument("--dry-run", action="store_true", help="validate, print the plan and exit")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bars (the phases: generating, training runs, evaluating)")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_transfer_config(args.config)
        if args.jobs is not None:
            cfg = cfg.model_copy(update={"jobs": max(1, args.jobs)})
        if args.dry_run:
            print(describe_plan(cfg, plan_transfer_runs(cfg)))
            return 0
        log = log_stderr if getattr(args, "no_progress", False) else ProgressLog()  # bars per phase, as generate
        results = execute_transfer(cfg, log, config_path=args.config)
    except (ConfigError, AuditError) as err:
        print(f"nocsforge transfer: {err}", file=sys.stderr)
        return 2
    for g in results["gaps"]:
        if g["class"] == "mean" and g["iou_method"] == cfg.primary_iou and g["metric"] in ("IoU50", "5deg5cm"):
            print(f"{g['target']}: {g['metric']} drop {100 * (g['drop_mean'] or 0):+.1f} points "
                  f"({100 * (g['source_mean'] or 0):.1f} -> {100 * (g['target_mean'] or 0):.1f})")
    print(f"nocsforge transfer: report in {cfg.out / 'report.html'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge transfer", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
