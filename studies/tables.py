"""The tables of a study, from the evaluation summaries of its runs: every AP (runs.csv) and
curve point (curves.csv), the spread per setting (summary.csv), paired differences to the
baseline (deltas.csv) and domain gaps (gaps.csv), and the mean curves of the plots."""
from __future__ import annotations

import warnings
from typing import Callable, Sequence

import numpy as np

from nocsforge_core.categories import CATEGORY_NAMES
from training.metrics import METRICS
from studies.runs import RunRecord
from studies.statistics import paired_stats, spread

CLASSES = tuple(CATEGORY_NAMES) + ("mean",)  # of the NOCS set; a study of another set: Table.classes


def summary_classes(summ: dict) -> tuple[str, ...]:
    """The class rows of one evaluation summary: its category set's names (NOCS's before sets
    were written into summaries), then "mean"."""
    return tuple(summ.get("categories", CATEGORY_NAMES)) + ("mean",)
MIN_GAP = 0.01  # a baseline drop below 1 AP point has no "share closed"


def metric_rows(records: Sequence[RunRecord]) -> list[dict]:
    """Every AP of every run: variant, seed, target, iou_method, metric, class, ap."""
    rows = []
    for rec in records:
        for target, summ in rec.evals.items():
            for method in summ["iou_methods"]:
                for metric, per_class in summ["methods"][method]["metrics"].items():
                    for cls in summary_classes(summ):
                        rows.append({"variant": rec.variant, "seed": rec.seed, "target": target, "iou_method": method,
                                     "metric": metric, "class": cls, "ap": per_class.get(cls)})
    return rows


def curve_rows(records: Sequence[RunRecord]) -> list[dict]:
    """Every AP-versus-threshold point: variant, seed, target, iou_method, curve, threshold, class, ap."""
    rows = []
    for rec in records:
        for target, summ in rec.evals.items():
            for method in summ["iou_methods"]:
                for curve, c in summ["methods"][method]["curves"].items():
                    for cls in summary_classes(summ):
                        for x, ap in zip(c["thresholds"], c["ap"][cls]):
                            rows.append({"variant": rec.variant, "seed": rec.seed, "target": target,
                                         "iou_method": method, "curve": curve, "threshold": x, "class": cls, "ap": ap})
    return rows


class Table:
    """AP lookup: ``table.values(variant, target, method, metric, cls, seeds)`` -> list (NaN where missing)."""

    def __init__(self, rows: Sequence[dict]):
        # the class rows in first-seen order (the runs' category set, then "mean")
        self.classes = tuple(dict.fromkeys(r["class"] for r in rows)) or CLASSES
        self.ap = {(r["variant"], r["target"], r["iou_method"], r["metric"], r["class"], r["seed"]):
                   (np.nan if r["ap"] is None else float(r["ap"])) for r in rows}

    def values(self, variant, target, method, metric, cls, seeds) -> list[float]:
        return [self.ap.get((variant, target, method, metric, cls, s), np.nan) for s in seeds]


def summary_rows(table: Table, variants, targets, methods, seeds) -> list[dict]:
    rows = []
    for v in variants:
        for tg in targets:
            for m in methods:
                for metric in METRICS:
                    for cls in table.classes:
                        rows.append({"variant": v, "target": tg, "iou_method": m, "metric": metric, "class": cls,
                                     **spread(table.values(v, tg, m, metric, cls, seeds))})
    return rows


def delta_rows(table: Table, baseline: str, variants, targets, methods, seeds, confidence: float) -> list[dict]:
    rows = []
    for v in variants:
        if v == baseline:
            continue
        for tg in targets:
            for m in methods:
                for metric in METRICS:
                    for cls in table.classes:
                        b = table.values(baseline, tg, m, metric, cls, seeds)
                        x = table.values(v, tg, m, metric, cls, seeds)
                        rows.append({"variant": v, "baseline": baseline, "target": tg, "iou_method": m, "metric": metric,
                                     "class": cls, "baseline_mean": spread(b)["mean"], "variant_mean": spread(x)["mean"],
                                     **paired_stats(b, x, confidence)})
    return rows


def gap_rows(table: Table, reference: str, baseline: str, variants, targets, methods, seeds,
             confidence: float) -> list[dict]:
    """Per variant and target other than ``reference``: the drop reference - target (paired
    over seeds) and the share of the baseline's drop that the variant's target gain closes."""
    rows = []
    for tg in targets:
        if tg == reference:
            continue
        for m in methods:
            for metric in METRICS:
                for cls in table.classes:
                    ref_b = spread(table.values(baseline, reference, m, metric, cls, seeds))["mean"]
                    tgt_b = spread(table.values(baseline, tg, m, metric, cls, seeds))["mean"]
                    base_gap = None if ref_b is None or tgt_b is None else ref_b - tgt_b
                    for v in variants:
                        ref = table.values(v, reference, m, metric, cls, seeds)
                        tgt = table.values(v, tg, m, metric, cls, seeds)
                        drop = paired_stats(tgt, ref, confidence)
                        tgt_v = spread(tgt)["mean"]
                        # A share of a gap below MIN_GAP (1 AP point) would be noise over noise.
                        closed = (None if base_gap is None or tgt_v is None or base_gap < MIN_GAP
                                  else (tgt_v - tgt_b) / base_gap)
                        rows.append({"variant": v, "reference": reference, "target": tg, "iou_method": m,
                                     "metric": metric, "class": cls, "reference_mean": spread(ref)["mean"],
                                     "target_mean": tgt_v, "baseline_gap": base_gap, "gap_closed": closed,
                                     **{f"drop_{k}": x for k, x in drop.items()}})
    return rows


def mean_curves(records: Sequence[RunRecord], group: Callable[[RunRecord], str], target: str, method: str):
    """{curve: (thresholds, {group: (mean over runs, std over runs) of the class-mean AP})}."""
    out: dict[str, tuple[np.ndarray, dict]] = {}
    for curve in ("iou", "degrees", "cm"):
        by: dict[str, list] = {}
        x = None
        for rec in records:
            if target not in rec.evals:
                continue
            c = rec.evals[target]["methods"][method]["curves"][curve]
            x = np.asarray(c["thresholds"], float)
            by.setdefault(group(rec), []).append(np.asarray([np.nan if a is None else a for a in c["ap"]["mean"]], float))
        if x is None:
            continue
        lines = {}
        for g, arrs in by.items():
            a = np.stack(arrs)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                lines[g] = (np.nanmean(a, 0), np.nanstd(a, 0, ddof=1) if len(a) > 1 else np.full(a.shape[1], np.nan))
        out[curve] = (x, lines)
    return out


def curve_panels(curves: dict, method: str) -> tuple[list, list]:
    labels = {"iou": f"3D IoU ({method}), %", "degrees": "rotation error, degrees (no translation limit)",
              "cm": "translation error, cm (no rotation limit)"}
    panels, lims = [], []
    for curve, lim in (("iou", (0, 100)), ("degrees", (0, 60)), ("cm", (0, 10))):
        if curve in curves:
            x, lines = curves[curve]
            panels.append((labels[curve], 100 * x if curve == "iou" else x, lines))
            lims.append(lim)
    return panels, lims

