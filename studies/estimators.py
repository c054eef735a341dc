"""Comparing estimators: ``nocsforge audit`` with a ``models:`` block — models x variants x
seeds in one study.

```yaml
models:                      # key -> estimator entry (studies.config.ModelEntry)
  baseline: {recipe: configs/models/baseline.yaml}           # its CPU recipe (the `cpu:` block)
  query6dof: {recipe: configs/models/query6dof.yaml, label: Query6DoF}
  small: {train: {model: {name: baseline, params: {width: 32}}}}   # or inline train keys
executor: local              # or ray: one Ray task per training (--executor ray --address auto)
```

Each model runs the ordinary single-model audit (:mod:`studies.audit`) of the same
data, targets, variants and seeds, with its own train block (the study's ``train``, then the
recipe's ``cpu`` block, then the entry's ``train``), into ``OUT/models/<key>/`` (its own
runs, tables and report, sharing the study's data and extraction cache). On top, this module
writes ``OUT/report.{md,html}``, ``OUT/models.csv``, ``OUT/results.json`` and
``OUT/readme_table.md``: for every model, the effect of each variant (the paired difference
to that model's baseline variant over seeds, with its t interval) and the models x variants
table of the share of the domain gap closed, so "does this augmentation help *my*
architecture?" is read off one table. Every (model, variant) carries its source-val result
against the trivial predictor (:mod:`studies.floor`); one that does not clear it is reported
as "did not learn in this budget" with its numbers, without effects or gap shares.
"""
from __future__ import annotations

import json
import time
from typing import Callable

from nocsforge_core.report import Report, forest_figure, pct, signed_interval, write_csv, write_json, write_text
from studies.config import AuditConfig, Log, model_audit
from studies.data import ensure_data
from studies.floor import DID_NOT_LEARN, verdict

GAP_METRICS = ("IoU50", "5deg5cm", "10deg5cm")


def execute_model_audits(cfg: AuditConfig, run_one: Callable[..., dict], log: Log,
                         config_path: str | None = None) -> dict:
    """Run ``run_one`` (the single-model audit) for every model of ``cfg`` and write the
    comparison; returns the content of ``OUT/results.json``."""
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_json(cfg.out / "audit_config.json", cfg.model_dump(mode="json"))
    ensure_data(cfg, log)  # once for all models; each model's audit then finds it complete
    per_model: dict[str, dict] = {}
    for key in cfg.models:
        sub = model_audit(cfg, key)
        log(f"[audit] model {key} ({sub.train.model.name}): {len(cfg.variants)} variants x {len(cfg.seeds)} seeds "
            f"-> {sub.out}")
        per_model[key] = run_one(sub, log, config_path)
    rows = comparison_rows(cfg, per_model)
    wall_s = time.perf_counter() - t0
    results = {"name": cfg.name, "config": cfg.model_dump(mode="json"), "config_file": config_path, "wall_s": wall_s,
               "models": {k: {"model": model_audit(cfg, k).train.model.model_dump(mode="json"),
                              "results": str(cfg.out / "models" / k / "results.json")} for k in cfg.models},
               "comparison": rows, "units": "AP in [0, 1]"}
    write_json(cfg.out / "results.json", results)
    write_csv(cfg.out / "models.csv", rows)
    models_report(cfg, rows, per_model, wall_s, config_path).write(cfg.out)
    write_text(cfg.out / "readme_table.md", readme_table(cfg, rows))
    log(f"[audit] wrote {cfg.out / 'report.md'} and {cfg.out / 'report.html'} ({len(cfg.models)} models)")
    return results


def comparison_rows(cfg: AuditConfig, per_model: dict[str, dict]) -> list[dict]:
    """One row per model, variant, target, headline metric (mean over classes, primary IoU
    method for the metrics that have none): the model's mean AP, the paired difference to its
    baseline variant (``delta_*``) and, with a gap reference, the share of the gap closed."""
    rows = []
    for key, res in per_model.items():
        learned = {r["variant"]: r for r in res.get("learned", [])}
        summ = {(r["variant"], r["target"], r["iou_method"], r["metric"]): r for r in res["summary"]
                if r["class"] == "mean"}
        deltas = {(r["variant"], r["target"], r["iou_method"], r["metric"]): r for r in res["deltas"]
                  if r["class"] == "mean"}
        gaps = {(r["variant"], r["target"], r["iou_method"], r["metric"]): r for r in res["gaps"]
                if r["class"] == "mean"}
        for v in cfg.variants:
            for tg in cfg.targets:
                for label, method, metric in cfg.headline():
                    k = (v, tg, method, metric)
                    s, d, g = summ.get(k, {}), deltas.get(k, {}), gaps.get(k, {})
                    rows.append({"model": key, "variant": v, "target": tg, "iou_method": method, "metric": metric,
                                 "label": label, "mean": s.get("mean"), "std": s.get("std"),
                                 **{f"delta_{x}": d.get(x) for x in ("mean", "std", "ci_low", "ci_high", "significant")},
                                 "gap_closed": g.get("gap_closed"), "baseline_gap": g.get("baseline_gap"),
                                 **_learned_fields(learned.get(v), learned.get(cfg.baseline_name))})
    return rows


def _learned_fields(own: dict | None, base: dict | None) -> dict:
    """The row's source-val result against the trivial predictor (studies.floor) and whether its
    effects mean anything: both the variant and the model's baseline variant learned."""
    if own is None:
        return {"learned": None, "floor_metric": None, "source_val_mean": None, "trivial": None, "verdict": None}
    return {"learned": own["learned"] and (base is None or base["learned"]), "floor_metric": own["metric"],
            "source_val_mean": own["mean"], "trivial": own["trivial"], "verdict": verdict(own),
            "own_learned": own["learned"]}


def _idle(r: dict | None) -> bool:
    return bool(r) and r.get("learned") is False


def _idle_text(r: dict) -> str:
    return DID_NOT_LEARN if not r.get("own_learned") else f"- (its baseline variant {DID_NOT_LEARN})"


def _index(rows: list[dict]) -> dict:
    return {(r["model"], r["variant"], r["target"], r["label"]): r for r in rows}


def _delta_cell(r: dict | None) -> str:
    if _idle(r):
        return _idle_text(r)
    if not r or r.get("delta_mean") is None:
        return "-"
    return signed_interval({k[6:]: v for k, v in r.items() if k.startswith("delta_")})


def _closed_cell(r: dict | None) -> str:
    if _idle(r):
        return _idle_text(r)
    return "-" if not r or r.get("gap_closed") is None else f"{100 * r['gap_closed']:+.0f} %"


def _targets(cfg: AuditConfig) -> list[str]:
    return [t for t in cfg.targets if t != cfg.gap_reference] or list(cfg.targets)


def models_report(cfg: AuditConfig, rows: list[dict], per_model: dict[str, dict], wall_s: float,
                  config_path: str | None) -> Report:
    idx = _index(rows)
    base = cfg.baseline_name
    others = [v for v in cfg.variants if v != base]
    rep = Report(f"Estimators x variants: {cfg.name}")
    n_runs = sum(len(r["runs"]) for r in per_model.values())
    rep.text(f"{len(cfg.models)} models x {len(cfg.variants)} variants x {len(cfg.seeds)} seeds ({list(cfg.seeds)}) "
             f"= {n_runs} runs, evaluated on {len(cfg.targets)} targets; baseline variant **{cfg.label(base)}**; "
             f"this invocation {wall_s / 60:.1f} min" + (f"; config `{config_path}`." if config_path else ".")
             + " Each model's own report: `models/<model>/report.html`.")
    rep.heading("Models")
    rep.table(["model", "estimator", "params (model.params)", "length", "optimiser"],
              [[cfg.model_label(k), (m := model_audit(cfg, k).train).model.name, json.dumps(m.model.params),
                f"{m.schedule.steps} steps" if m.schedule.steps else f"{m.schedule.epochs} epochs",
                f"{getattr(m.optim, 'kind', 'adam')} lr {m.optim.lr}"] for k in cfg.models])
    tg0 = next(iter(cfg.targets))
    if any(r.get("verdict") for r in rows):
        rep.heading("Did it learn?")
        rep.table(["model"] + [cfg.label(v) for v in cfg.variants],
                  [[cfg.model_label(k)] + [(idx.get((k, v, tg0, cfg.headline()[0][0])) or {}).get("verdict") or "-"
                                           for v in cfg.variants] for k in cfg.models],
                  f"each model's source-val result against the trivial predictor (the RGB-only one for a model "
                  f"that sees no depth); below it, the model {DID_NOT_LEARN} and its effects are not reported")
    for tg in _targets(cfg):
        rep.heading(f"Target: {tg}")
        for label, _, _ in cfg.headline():
            rep.table(["model"] + [cfg.label(v) for v in cfg.variants],
                      [[cfg.model_label(k)] + [mean_cell(idx.get((k, v, tg, label))) for v in cfg.variants]
                       for k in cfg.models], f"{label} on {tg}: mAP %, mean ± std over seeds")
            if others:
                rep.table(["model"] + [cfg.label(v) for v in others],
                          [[cfg.model_label(k)] + [_delta_cell(idx.get((k, v, tg, label))) for v in others]
                           for k in cfg.models],
                          f"{label} on {tg}: effect of each variant for each model — paired difference to "
                          f"{cfg.label(base)} over seeds, points [{100 * cfg.confidence:.0f} % t interval], "
                          "* = interval excludes 0")
        if cfg.gap_reference and tg != cfg.gap_reference:
            drops = drop_panels(cfg, per_model, tg)
            if drops:
                rep.figure(f"{tg}_drop_per_model", forest_figure(drops, f"{cfg.gap_reference} -> {tg}: drop per model",
                                                                 "drop, AP points (reference - target)"),
                           f"{cfg.gap_reference} -> {tg}: each model's drop per variant (dot: mean over seeds, bar: "
                           f"{100 * cfg.confidence:.0f} % t interval of the paired drop; filled: excludes 0)")
            for label in [h[0] for h in cfg.headline() if h[2] in GAP_METRICS]:
                rep.table(["model"] + [cfg.label(v) for v in others],
                          [[cfg.model_label(k)] + [_closed_cell(idx.get((k, v, tg, label))) for v in others]
                           for k in cfg.models],
                          f"{label}: share of each model's own {cfg.gap_reference} -> {tg} drop (with "
                          f"{cfg.label(base)}) that the variant closes")
    rep.heading("Notes")
    rep.bullets([
        "Each model is trained with its own recipe on the same data and seeds; a variant's effect is measured "
        "against the same model's baseline variant, so effects compare across architectures, absolute numbers "
        "across models compare only as far as their recipes do.",
        "Every number: models.csv, results.json, and per model models/<model>/{runs,summary,deltas,gaps}.csv.",
    ])
    return rep


def drop_panels(cfg: AuditConfig, per_model: dict[str, dict], tg: str) -> dict[str, list]:
    """Per headline metric: one (``model / variant``, paired drop stats) row per model and
    variant, from each model's ``gaps`` rows (class mean), for :func:`forest_figure`."""
    panels = {}
    for label, method, metric in cfg.headline():
        if metric not in GAP_METRICS:
            continue
        entries = []
        for k, res in per_model.items():
            by = {(g["variant"], g["iou_method"], g["metric"]): g for g in res["gaps"]
                  if g["class"] == "mean" and g["target"] == tg}
            for v in cfg.variants:
                g = by.get((v, method, metric))
                if g is not None:
                    entries.append((f"{cfg.model_label(k)} / {cfg.label(v)}",
                                    {x: g.get(f"drop_{x}") for x in ("mean", "ci_low", "ci_high", "significant")}))
        if entries:
            panels[label] = entries
    return panels


def mean_cell(r: dict | None) -> str:
    if not r or r.get("mean") is None:
        return "-"
    return pct(r["mean"]) + (f" ± {pct(r['std'])}" if r.get("std") is not None else "")


def readme_table(cfg: AuditConfig, rows: list[dict]) -> str:
    """Markdown for the README: per non-reference target, models x variants of the headline
    metrics (mean, and the paired difference to the baseline variant) and of the gap closed."""
    idx = _index(rows)
    base = cfg.baseline_name
    lines = []
    for tg in _targets(cfg):
        labels = [h[0] for h in cfg.headline() if h[2] in GAP_METRICS] or [cfg.headline()[0][0]]
        lines += [f"`{tg}`: mAP %, mean ± std over {len(cfg.seeds)} seeds (paired difference to {cfg.label(base)}; "
                  f"* = {100 * cfg.confidence:.0f} % interval excludes 0)"
                  + (f"; gap closed: share of the model's own {cfg.gap_reference} -> {tg} drop" if cfg.gap_reference
                     and tg != cfg.gap_reference else ""), ""]
        header = ["model", "variant"] + labels
        closed = cfg.gap_reference and tg != cfg.gap_reference
        if closed:
            header += [f"gap closed, {x}" for x in labels]
        judged = any(r.get("verdict") for r in rows)
        if judged:
            header += ["source val vs trivial"]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for k in cfg.models:
            for v in cfg.variants:
                cells = []
                for label in labels:
                    r = idx.get((k, v, tg, label))
                    extra = ""
                    if r and r.get("delta_mean") is not None and not _idle(r):
                        extra = f" ({100 * r['delta_mean']:+.1f}{' *' if r['delta_significant'] else ''})"
                    cells.append(mean_cell(r) + extra)
                if closed:
                    cells += ["-" if v == base and not _idle(idx.get((k, v, tg, x))) else
                              _closed_cell(idx.get((k, v, tg, x))) for x in labels]
                if judged:
                    cells.append((idx.get((k, v, tg, labels[0])) or {}).get("verdict") or "-")
                lines.append(f"| {cfg.model_label(k)} | {cfg.label(v)} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
