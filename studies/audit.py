"""``nocsforge audit --config FILE``: an augmentation audit — augmentation variants x seeds,
each trained, evaluated on every target domain, and compared with a baseline variant.

```yaml
name: my_audit
out: out/audits/my_audit          # runs/<variant>/seed<k>/, report.{md,html}, *.csv, results.json
cache_dir: null                   # extraction cache shared by every run (default OUT/cache)
sources:                          # training data: dataset folders or generate blocks
  - {generate: {scene: scenes/default.yaml, out: out/data/src, frames: 500, val_frames: 100, seed: 0}, split: train}
  # - {layout: nocsforge, root: out/quick, split: train, weight: 1}
targets:                          # name -> evaluation data
  source_val: {generate: {scene: scenes/default.yaml, out: out/data/src, frames: 500, val_frames: 100, seed: 0}, split: val}
  real: {layout: real275, root: data/REAL275, split: test}
variants:                         # name -> augment block (training.config), optional own training data
  none: {augment: []}
  linear: {label: "+linear shape", augment: [{name: box_scale, p: 0.3}]}
  sensor: {label: "+depth sensor", augment: [], sources: [...]}
baseline: none                    # default: the first variant
gap_reference: source_val         # optional: the target that is the source's own validation
seeds: [0, 1, 2]                  # >= 3 for an audit; 1-2 run with a warning (smoke runs)
jobs: 1                           # training processes at once (1 torch thread each is best on CPU)
train: {threads: 1, data: {n_points: 512, batch_size: 32}, model: {...}, optim: {...}, schedule: {epochs: 30}}
predict: {seed: 0, min_pixels: 32, pose_source: direct}
iou_methods: [aligned, legacy]    # the first one gates the pose metrics (aligned = corrected IoU)
metrics: [IoU50, IoU75, legacy/IoU50, legacy/IoU75, 5deg2cm, 5deg5cm, 10deg5cm]
confidence: 0.95
```

Every key is checked (``extra="forbid"``); an error names the file and the dotted key. Paths
are relative to the working directory (run from the repository root). A
``generate`` block makes its dataset with datagen (``nocsforge generate``: skipped when the
folder is complete, resumed when partial); ``overrides`` are merged into the scene file first,
so two datasets can differ in exactly one setting (e.g. ``output.depth_sensor``) with the same
seed, hence the same frames.

Runs: each (variant, seed) trains with training.loop (skipped when ``run.json`` says it
finished with the same config; an interrupted run resumes from its checkpoint), then predicts
every target with ground-truth detections (the oracle setting of training.predict: pose and
size are measured, not detection) and evaluates with training.evaluate (NOCS / SPD protocol).
The extraction cache is shared by all runs, targets are read and their points drawn once per
audit and reused by every run; evaluations are skipped when their stamp (checkpoint bytes,
data, prediction settings) matches.

Variants' augment blocks run in training.loop on point batches (after back-projection), so
only sample steps are accepted (shape: FS-Net box scaling, Chen et al. CVPR 2021; GPV-Pose box
cage, Di et al. CVPR 2022; RBP-Pose cubic warp, Zhang et al. ECCV 2022; pose, jitter, outliers,
dropout, canonicalize_symmetric). A depth-sensor variant is a variant with its own ``sources``:
the same scene and seed generated with ``output.depth_sensor``, so only the depth differs.

Statistics: for every metric and class, the spread over seeds and, for each variant, the
paired difference to the baseline over seeds (a seed fixes the initialisation and the
sampler and augmentation streams; every run sees the same target points): mean, std, and a
``confidence`` t interval (scipy.stats.t); "significant" only when the interval excludes 0.
Published gains from augmentation are about 2 points (Query6DoF, Wang et al., ICCV 2023,
REAL275 5deg2cm): that is why there are seeds.

The parts: :mod:`~studies.config` (the keys above), :mod:`~studies.data`
(generation, targets), :mod:`~studies.runs` (training, evaluation),
:mod:`~studies.statistics` and :mod:`~studies.tables`; the report is written
with :mod:`nocsforge_core.report`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Sequence

import numpy as np

from training.config import ConfigError
from nocsforge_core.report import (Report, curves_figure, forest_figure, heatmap_figure, mean_std, pct,
                             seed_points_figure, signed_interval, write_csv, write_json, write_text)
from studies.config import (AuditConfig, AuditError, Log, load_audit_config, log_stderr, model_audit,
                                     training_setups)
from studies.data import ensure_data
from studies.floor import DID_NOT_LEARN, floor_kind, floor_summary, learned_rows, verdict
from studies.progress import ProgressLog
from studies.runs import RunRecord, RunSpec, check_executor, describe_plan, evaluate_runs, train_runs
from studies.statistics import spread
from studies.tables import (Table, curve_panels, curve_rows, delta_rows, gap_rows, mean_curves,
                                     metric_rows, summary_rows)


def plan_audit_runs(cfg: AuditConfig) -> list[RunSpec]:
    """Every (variant, seed) run, from the variants' training setups validated with the config."""
    setups = training_setups(cfg)
    runs = []
    for name in cfg.variants:
        for seed in cfg.seeds:
            run_dir = cfg.out / "runs" / name / f"seed{seed}"
            runs.append(RunSpec(name, seed, run_dir, setups[f"variants.{name}"].run_config(seed, run_dir)))
    return runs


def execute_audit(cfg: AuditConfig, log: Log = log_stderr, config_path: str | None = None) -> dict:
    """Generate data, train every variant x seed, evaluate every target, write the report.
    Returns the content of ``results.json``. With ``models``, every model runs this audit
    (:mod:`studies.estimators`) and a models x variants report is added."""
    check_executor(cfg.executor, cfg.address)  # before any data is generated or extracted
    if cfg.models:
        from studies.estimators import execute_model_audits

        return execute_model_audits(cfg, execute_audit, log, config_path)
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_json(cfg.out / "audit_config.json", cfg.model_dump(mode="json"))
    ensure_data(cfg, log)
    runs = plan_audit_runs(cfg)
    status = train_runs(runs, cfg.jobs, log, cfg.executor, cfg.address)
    records = evaluate_runs(cfg, runs, cfg.targets, status, log)
    ref = floor_reference(cfg)
    floor = floor_summary(cfg, ref, cfg.targets[ref], cfg.train.model.name, log)
    results = write_audit_outputs(cfg, records, time.perf_counter() - t0, config_path, floor=floor)
    log(f"[audit] wrote {cfg.out / 'report.md'} and {cfg.out / 'report.html'}")
    return results


def floor_reference(cfg: AuditConfig) -> str:
    """The target a model's learning is judged on: ``gap_reference`` (the source's own val
    split), else the first target."""
    return cfg.gap_reference or next(iter(cfg.targets))


def write_audit_outputs(cfg: AuditConfig, records: Sequence[RunRecord], wall_s: float,
                        config_path: str | None = None, floor: dict | None = None) -> dict:
    """Every table, the report and ``results.json``. ``floor``: the trivial predictor's
    evaluation summary on :func:`floor_reference` (studies.floor); with it every variant is
    judged learned or not (``learned.csv``) and one that did not learn is reported so."""
    variants, targets, methods, seeds = list(cfg.variants), list(cfg.targets), list(cfg.iou_methods), list(cfg.seeds)
    rows = metric_rows(records)
    table = Table(rows)
    summary = summary_rows(table, variants, targets, methods, seeds)
    deltas = delta_rows(table, cfg.baseline_name, variants, targets, methods, seeds, cfg.confidence)
    gaps = (gap_rows(table, cfg.gap_reference, cfg.baseline_name, variants, targets, methods, seeds, cfg.confidence)
            if cfg.gap_reference else [])
    write_csv(cfg.out / "runs.csv", rows)
    write_csv(cfg.out / "curves.csv", curve_rows(records))
    write_csv(cfg.out / "summary.csv", summary)
    write_csv(cfg.out / "deltas.csv", deltas)
    if gaps:
        write_csv(cfg.out / "gaps.csv", gaps)
    learned = []
    if floor is not None:
        method, metric = cfg.floor()
        learned = learned_rows(table, floor, variants, floor_reference(cfg), method, metric, seeds)
        write_csv(cfg.out / "learned.csv", learned)
    results = {
        "name": cfg.name, "config": cfg.model_dump(mode="json"), "config_file": config_path, "wall_s": wall_s,
        "baseline": cfg.baseline_name, "units": "AP in [0, 1]",
        "runs": [{"variant": r.variant, "seed": r.seed, "run_dir": str(r.run_dir), "status": r.status,
                  "train": {k: v for k, v in r.train_summary.items() if k != "weights_sha256"},
                  "targets": {t: {m: s["methods"][m]["metrics"] for m in s["iou_methods"]} for t, s in r.evals.items()}}
                 for r in records],
        "summary": summary, "deltas": deltas, "gaps": gaps, "learned": learned,
        "floor": None if floor is None else {"reference": floor_reference(cfg), "kind": floor_kind(cfg.train.model.name),
                                             "metrics": {m: floor["methods"][m]["metrics"] for m in floor["iou_methods"]}},
    }
    write_json(cfg.out / "results.json", results)
    report = audit_report(cfg, records, table, deltas, gaps, wall_s, config_path, learned)
    report.write(cfg.out)
    write_text(cfg.out / "readme_table.md", readme_table(cfg, table, deltas, gaps, learned))
    return results


def _cell_delta(deltas_by: dict, v, tg, method, metric, cls="mean") -> str:
    return signed_interval(deltas_by.get((v, tg, method, metric, cls), {}))


def _not_learned(learned: Sequence[dict]) -> set:
    return {r["variant"] for r in learned if not r["learned"]}


def audit_report(cfg: AuditConfig, records, table: Table, deltas, gaps, wall_s: float, config_path,
                 learned: Sequence[dict] = ()) -> Report:
    variants, seeds, base = list(cfg.variants), list(cfg.seeds), cfg.baseline_name
    idle = _not_learned(learned)
    head = cfg.headline()
    dby = {(d["variant"], d["target"], d["iou_method"], d["metric"], d["class"]): d for d in deltas}
    rep = Report(f"Augmentation audit: {cfg.name}")
    n_trained = sum(r.status == "trained" for r in records)
    train_s = sum(float(r.train_summary.get("wall_s", 0.0)) for r in records)
    rep.text(f"{len(variants)} variants x {len(seeds)} seeds ({seeds}) = {len(records)} runs "
             f"({n_trained} trained now, {len(records) - n_trained} reused), evaluated on {len(cfg.targets)} targets. "
             f"Baseline: **{cfg.label(base)}**. Training time of all runs {train_s / 60:.1f} min, this invocation "
             f"{wall_s / 60:.1f} min" + (f"; config `{config_path}`." if config_path else "."))
    if len(seeds) < 3:
        rep.text(f"**Only {len(seeds)} seed(s): the spreads and intervals below are missing or too wide to tell "
                 "effects from noise. A smoke run, not a result.**")
    rep.heading("Setup")
    t = cfg.train
    rep.table(["variant", "augment (training.train, per batch)", "training data", "note"],
              [[cfg.label(v), ", ".join(f"`{s['name']}` p={s.get('p', 'default')}" for s in cfg.variants[v].augment)
                or "none", "; ".join(s.describe() for s in (cfg.variants[v].sources or cfg.sources)),
                cfg.variants[v].description] for v in variants])
    rep.table(["target", "data"], [[n, s.describe()] for n, s in cfg.targets.items()])
    length = f"{t.schedule.steps} steps" if t.schedule.steps else f"{t.schedule.epochs} epochs"
    rep.text(f"Training per run: model `{t.model.name}` {json.dumps(t.model.params)}, {length} "
             f"({t.schedule.kind}), lr {t.optim.lr}, data {json.dumps(t.data)}. Predictions: ground-truth masks as "
             f"detections (score 1), points drawn with seed {cfg.predict.seed}, pose source {cfg.predict.pose_source}.")
    if learned:
        rep.heading("Did it learn?")
        rep.table(["variant", f"{floor_reference(cfg)} against the trivial predictor"],
                  [[cfg.label(r["variant"]), verdict(r)] for r in learned],
                  f"mean over seeds of the class-mean AP, %, on {floor_reference(cfg)} (the source's val split); a "
                  f"variant at or below the trivial predictor there {DID_NOT_LEARN}: its effects below are not "
                  "reported (a difference between untrained models is noise)")
    for tg in cfg.targets:
        rep.heading(f"Target: {tg}")
        rows = []
        for v in variants:
            cells = []
            for label, method, metric in head:
                s = spread(table.values(v, tg, method, metric, "mean", seeds))
                cells.append(mean_std(s["mean"], s["std"]))
            rows.append([cfg.label(v)] + cells)
        rep.table(["variant"] + [h[0] for h in head], rows,
                  f"mAP (mean over classes), %, mean ± std over {len(seeds)} seeds")
        if len(variants) > 1:
            rep.table(["variant"] + [h[0] for h in head],
                      [[cfg.label(v)] + [DID_NOT_LEARN if {v, base} & idle else _cell_delta(dby, v, tg, m, metric)
                                         for _, m, metric in head]
                       for v in variants if v != base],
                      f"paired difference to {cfg.label(base)} over seeds, points: mean ± std "
                      f"[{100 * cfg.confidence:.0f} % t interval], * = interval excludes 0")
            forest = {label: [(cfg.label(v), dby.get((v, tg, m, metric, "mean"), {})) for v in variants if v != base]
                      for label, m, metric in head}
            rep.figure(f"{tg}_effects", forest_figure(forest, f"{tg}: effect of each variant vs {cfg.label(base)}"),
                       f"{tg}: paired difference to {cfg.label(base)} (dot: mean over seeds; bar: "
                       f"{100 * cfg.confidence:.0f} % t interval; filled: the interval excludes 0)")
        panels = {label: {cfg.label(v): table.values(v, tg, m, metric, "mean", seeds) for v in variants}
                  for label, m, metric in head}
        rep.figure(f"{tg}_per_variant", seed_points_figure(panels, f"{tg}: mAP per variant (points: seeds)"),
                   f"{tg}: mAP per variant; small points are seeds, the bar is mean ± 1 std")
        if len(variants) > 1:
            others = [v for v in variants if v != base]
            mats = {label: np.array([[np.nan if dby.get((v, tg, m, metric, c), {}).get("mean") is None
                                      else dby[(v, tg, m, metric, c)]["mean"] for c in table.classes] for v in others])
                    for label, m, metric in head}
            rep.figure(f"{tg}_class_deltas", heatmap_figure(mats, [cfg.label(v) for v in others], table.classes,
                                                            f"{tg}: per-class AP difference to {cfg.label(base)}"),
                       f"{tg}: per-class paired difference to {cfg.label(base)} (mean over seeds, points)")
        curves = mean_curves(records, lambda r: cfg.label(r.variant), tg, cfg.primary_iou)
        panels_c, lims = curve_panels(curves, cfg.primary_iou)
        rep.figure(f"{tg}_ap_curves", curves_figure(panels_c, f"{tg}: AP versus threshold, mean ± std over seeds", lims),
                   f"{tg}: mean AP over classes against the IoU, rotation and translation thresholds")
    if gaps:
        gby = {(g["variant"], g["target"], g["iou_method"], g["metric"], g["class"]): g for g in gaps}
        for tg in cfg.targets:
            if tg == cfg.gap_reference:
                continue
            rep.heading(f"Domain gap: {cfg.gap_reference} -> {tg}")
            rows = []
            for v in variants:
                cells = []
                for _, m, metric in head:
                    g = gby[(v, tg, m, metric, "mean")]
                    drop = {k[5:]: x for k, x in g.items() if k.startswith("drop_")}
                    closed = "" if g["gap_closed"] is None or v == base or base in idle else \
                        f"; closes {100 * g['gap_closed']:+.0f} %"
                    cells.append(DID_NOT_LEARN if v in idle else signed_interval(drop) + closed)
                rows.append([cfg.label(v)] + cells)
            rep.table(["variant"] + [h[0] for h in head], rows,
                      f"drop {cfg.gap_reference} - {tg} (points, paired over seeds) and the share of "
                      f"{cfg.label(base)}'s drop closed by the variant's gain on {tg}")
    rep.heading("Notes")
    rep.bullets([
        "AP: NOCS / SPD protocol (training.evaluate), VOC all-point, mean over the classes present. "
        f"`IoU50` / `IoU75` use the {cfg.primary_iou} IoU; `legacy/...` is NOCS's `compute_3d_iou_new` with its "
        "axis bug, the one of the published tables (inflated; compare it with papers only). Pose metrics are "
        f"gated by {cfg.primary_iou} IoU > 0.1.",
        "Detections are the ground-truth masks (oracle setting): the numbers measure pose and size, not detection.",
        "Differences are paired by seed (a seed fixes the initialisation and the sampler and augmentation "
        "streams; all runs see the same target points); the "
        "interval is a t interval over seeds (scipy.stats.t). It covers training noise, not the choice of the "
        "target frames.",
        "Every number: runs.csv (per run, target, IoU method, metric, class), curves.csv, summary.csv, "
        "deltas.csv" + (", gaps.csv" if gaps else "") + ", results.json; per run: runs/<variant>/seed<k>/eval/"
        "<target>/metrics.json and the NOCS results pickle (nocsforge evaluate reads it).",
    ])
    return rep


def readme_table(cfg: AuditConfig, table: Table, deltas, gaps, learned: Sequence[dict] = ()) -> str:
    """A compact Markdown table per non-reference target for the README: mean ± std per
    variant, the paired difference to the baseline, (with a reference) the gap closed, and
    (with ``learned``) the source-val result against the trivial predictor; a variant that did
    not learn shows its numbers under that verdict, without effects."""
    seeds, base, head = list(cfg.seeds), cfg.baseline_name, cfg.headline()
    idle, by_variant = _not_learned(learned), {r["variant"]: r for r in learned}
    dby = {(d["variant"], d["target"], d["iou_method"], d["metric"], d["class"]): d for d in deltas}
    gby = {(g["variant"], g["target"], g["iou_method"], g["metric"], g["class"]): g for g in gaps}
    lines = []
    for tg in cfg.targets:
        if tg == cfg.gap_reference:
            continue
        lines += [f"mAP on `{tg}`, %, mean ± std over {len(seeds)} seeds; in brackets the paired difference to "
                  f"{cfg.label(base)} (* = {100 * cfg.confidence:.0f} % interval excludes 0)"
                  + (f"; last columns: share of the baseline's {cfg.gap_reference} -> {tg} drop closed" if gaps else ""),
                  ""]
        closed_at = ("IoU50", "5deg5cm")
        header = ["variant"] + [h[0] for h in head] + ([f"gap closed, {m}" for m in closed_at] if gaps else []) + \
            ([f"{floor_reference(cfg)} vs trivial"] if learned else [])
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for v in cfg.variants:
            cells = []
            for _, m, metric in head:
                s = spread(table.values(v, tg, m, metric, "mean", seeds))
                d = dby.get((v, tg, m, metric, "mean"))
                extra = ""
                if d and d["mean"] is not None and not {v, base} & idle:
                    extra = f" ({100 * d['mean']:+.1f}{' *' if d['significant'] else ''})"
                cells.append(pct(s["mean"]) + (f" ± {pct(s['std'])}" if s["std"] is not None else "") + extra)
            for m in (closed_at if gaps else ()):
                g = gby.get((v, tg, cfg.primary_iou, m, "mean"))
                cells.append("-" if v == base or {v, base} & idle or not g or g["gap_closed"] is None
                             else f"{100 * g['gap_closed']:+.0f} %")
            if learned:
                cells.append(verdict(by_variant[v]) if v in by_variant else "-")
            lines.append(f"| {cfg.label(v)} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


# ============================================================================ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="audit config YAML (see studies/audit.py)")
    parser.add_argument("--jobs", type=int, default=None, help="override jobs: training processes at once")
    parser.add_argument("--dry-run", action="store_true", help="validate, print the plan and exit")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bars (the phases: generating, training runs, evaluating)")
    parser.add_argument("--executor", choices=["local", "ray"], default=None,
                        help="override executor: local processes (default) or one Ray task per training")
    parser.add_argument("--address", default=None, help="Ray cluster address (with --executor ray; e.g. auto)")
    parser.add_argument("--variants", default=None,
                        help="comma list: run and report only these variants (the baseline is always kept); "
                             "a later full run reuses their finished runs")


def select_variants(cfg: AuditConfig, names: list[str]) -> AuditConfig:
    """``cfg`` with only the variants ``names`` and its baseline, in the config's order."""
    names = [n.strip() for n in names if n.strip()]
    unknown = [n for n in names if n not in cfg.variants]
    if unknown:
        raise ConfigError(f"--variants: {unknown[0]!r} is not a variant of {cfg.name}; "
                          f"expected some of {list(cfg.variants)}")
    keep = set(names) | {cfg.baseline_name}
    return cfg.model_copy(update={"variants": {k: v for k, v in cfg.variants.items() if k in keep}})


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_audit_config(args.config)
        if args.jobs is not None:
            cfg = cfg.model_copy(update={"jobs": max(1, args.jobs)})
        if getattr(args, "executor", None) is not None:
            cfg = cfg.model_copy(update={"executor": args.executor, "address": args.address})
        if getattr(args, "variants", None):
            cfg = select_variants(cfg, args.variants.split(","))
        if args.dry_run:
            subs = [model_audit(cfg, k) for k in cfg.models] or [cfg]
            print("\n".join(describe_plan(c, plan_audit_runs(c)) for c in subs))
            return 0
        log = log_stderr if getattr(args, "no_progress", False) else ProgressLog()  # bars per phase, as generate
        execute_audit(cfg, log, config_path=args.config)
    except (ConfigError, AuditError) as err:
        print(f"nocsforge audit: {err}", file=sys.stderr)
        return 2
    print(f"nocsforge audit: report in {cfg.out / 'report.html'} and {cfg.out / 'report.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge audit", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
