"""The files of a fit: ``fit.json`` (every number, deterministic) and ``report.html`` / ``report.md``
(written with :class:`nocsforge_core.report.Report`): first what was kept and any statistic it makes
worse, the candidate table (model, scope, fitted parameters, objective, every distance with its
interval), the objective's weighing, and the before / after plots side by side (scene vs target on
the left, fitted vs target on the right; :func:`_pair_figure` and :func:`_trace_figure` take a
``fit.json`` dict alone)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from studies.fit.measures import ANGLE_EDGES_DEG, STATISTICS, curves, scalars
from studies.fit.uncertainty import CONFIDENCE, POOR_SPREADS
from studies.gap.measure import GapConfig
from nocsforge_core.report import Report, png_bytes

_CURVES = {"noise_vs_distance": ("distance (m)", "plane-fit residual std (mm)"),
           "noise_vs_angle": ("incidence angle (deg)", "plane-fit residual std (mm)"),
           "hole_rate_vs_distance": ("distance (m)", "hole rate"),
           "quantisation_step": ("distance (m)", "smallest depth step (mm)")}


def _num(v):
    return None if v is None or not np.isfinite(v) else float(v)


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def _iv(iv) -> str:
    return "" if iv is None else f" [{iv[0]:.4g}, {iv[1]:.4g}]"


SCOPE_WORDS = {"frame": "the whole frame", "objects": "the objects only"}


def _candidate(c) -> dict:
    u = c.uncertain
    return {"model": c.model, "scope": c.scope, "params_fitted": c.fitted, "objective": u.objective,
            "objective_interval": u.objective_interval, "best_objective_worsening": c.best_objective,
            "improved": c.improved, "worsened": c.worsened, "evaluations": c.evaluations,
            "distances": {k: {"value": u.distances[k], "interval": u.intervals[k]} for k in STATISTICS},
            "trace_objective": [t["objective"] for t in c.trace]}


def _target_words(sel, doc: dict) -> str:
    t = doc["target"]
    listed = f" of {t['frames_listed']}" if t["frames_listed"] else ""
    words = f"Target: {t['frames_measured']}{listed} frames measured"
    by = t["scope_objectives"]
    if len(by) == 2:
        obj, frm = by["objects"], by["frame"]
        if obj < frm:
            words += (f"; its depth noise differs between objects and background: the sensor fits best on the "
                      f"objects only (objective {obj:.3g} vs {frm:.3g} on the whole frame), the target's background "
                      f"depth is like the scene's backgrounds' own")
        else:
            words += (f"; its depth noise is alike on objects and background: the sensor fits best on the whole "
                      f"frame (objective {frm:.3g} vs {obj:.3g} on the objects only)")
    else:
        words += f"; the sensor was fitted on {SCOPE_WORDS[next(iter(by))]} only (the other scope was not tried)"
    return words + "."


def fit_json(sel, gap_cfg: GapConfig, **meta) -> dict:
    """Every number of a fit (:class:`studies.fit.select.Selection`), deterministic for its inputs and seed."""
    base, res = sel.base, sel.result
    target, w = base.target, base.weighing
    stats_after = base.stats_before if res is None else res.stats_after
    after = base.before if res is None else res.uncertain
    cb, ca, ct = curves(base.stats_before, gap_cfg), curves(stats_after, gap_cfg), curves(target, gap_cfg)
    worse = [] if res is None else res.worsened
    by_scope: dict[str, float] = {}
    for c in sel.candidates:
        by_scope[c.scope] = min(by_scope.get(c.scope, float("inf")), c.uncertain.objective)
    doc = {
        "format": "nocsforge-fit", "version": 2, **{k: str(v) if isinstance(v, Path) else v for k, v in meta.items()},
        "model": None if res is None else res.model, "scope": None if res is None else res.scope,
        "chosen": {"model": None if res is None else res.model, "scope": None if res is None else res.scope,
                   "reason": sel.reason},
        "worsened": worse,
        "fit_quality": {"poor": bool(sel.poor), "statistics_far": sel.poor, "limit_spreads": POOR_SPREADS},
        "target": {"frames_measured": target.frames, "frames_listed": target.listed,
                   "scope_objectives": dict(sorted(by_scope.items()))},
        "objective": {"weights": w.weights, "statistics": list(w.keys), "spreads": w.scale,
                      "confidence": CONFIDENCE, "bootstrap": len(base.boot.target_idx),
                      "before": base.before.objective, "before_interval": base.before.objective_interval,
                      "after": after.objective, "after_interval": after.objective_interval},
        "candidates": [_candidate(c) for c in sel.candidates],
        "optimiser": "scipy.optimize.differential_evolution",
        "searched": [] if res is None else [{"name": p.name, "low": p.lo, "high": p.hi, "log": p.log,
                                             "integer": p.integer} for p in res.params],
        "params_start": {} if res is None else res.start, "params_fitted": {} if res is None else res.fitted,
        "distances": {k: {"unit": STATISTICS[k][0], "before": base.before.distances[k],
                          "before_interval": base.before.intervals[k], "after": after.distances[k],
                          "after_interval": after.intervals[k], "spread": w.scale[k], "worsened": k in worse}
                      for k in STATISTICS},
        "curves": {k: {"target": [_num(v) for v in ct[k]], "before": [_num(v) for v in cb[k]],
                       "after": [_num(v) for v in ca[k]]} for k in ct},
        "scalars": {"target": scalars(target), "before": scalars(base.stats_before), "after": scalars(stats_after)},
        "bins_m": gap_cfg.bin_edges().tolist(), "angle_bins_deg": ANGLE_EDGES_DEG.tolist(),
        "frames": {"target": target.frames, "source": base.stats_before.frames},
        "improved": res is not None, "evaluations": sum(c.evaluations for c in sel.candidates),
        "trace": [] if res is None else res.trace,
    }
    doc["summary"] = summary_lines(sel, doc)
    return doc


def summary_lines(sel, doc: dict) -> list[str]:
    """The report's first lines: what was kept, what it worsens, whether the fit is poor, what the target is."""
    res = sel.result
    lines = []
    if res is None:
        lines.append(f"The scene is kept unchanged: {sel.reason} (raise --budget or --frames).")
    else:
        lines.append(f"Kept: {res.model} on {SCOPE_WORDS[res.scope]} ({sel.reason}); objective "
                     f"{doc['objective']['before']:.4g} -> {res.uncertain.objective:.4g}"
                     f"{_iv(res.uncertain.objective_interval)}.")
    if doc["worsened"]:
        d = doc["distances"]
        lines.append("WARNING: the kept fit makes these statistics worse than the scene as given by more than "
                     "their uncertainty: " + "; ".join(f"{k} {_fmt(d[k]['before'])} -> {_fmt(d[k]['after'])}"
                                                       f"{_iv(d[k]['after_interval'])}" for k in doc["worsened"])
                     + ".")
    if sel.poor:
        lines.append("The fit is poor: after it, " + ", ".join(f"{k} is {v:.3g}" for k, v in sel.poor.items())
                     + f" spreads from the target (limit {POOR_SPREADS:g}): no model of nocsforge explains the "
                     "target's depth well (or the scene's frames differ from the target's).")
    lines.append(_target_words(sel, doc))
    return lines


def _pair_figure(key: str, doc: dict) -> bytes:
    xlabel, ylabel = _CURVES[key]
    edges = np.array(doc["angle_bins_deg"] if key == "noise_vs_angle" else doc["bins_m"])
    x = 0.5 * (edges[:-1] + edges[1:])
    c = doc["curves"][key]
    fig = Figure(figsize=(8.0, 3.0))
    axes = fig.subplots(1, 2, sharey=True)
    nan = lambda v: np.array([np.nan if t is None else t for t in v], float)  # noqa: E731
    for ax, side, label in zip(axes, ("before", "after"), ("scene (before)", "fitted (after)")):
        ax.plot(x, nan(c["target"]), "o-", color="black", label="target", ms=3)
        ax.plot(x, nan(c[side]), "s-", color="tab:blue" if side == "before" else "tab:green", label=label, ms=3)
        d = doc["distances"][key][side]
        ax.set(xlabel=xlabel, title=f"{side}: distance {'n/a' if d is None else f'{d:.4g}'}")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize="x-small")
    axes[0].set_ylabel(ylabel)
    fig.suptitle(key.replace("_", " "))
    return png_bytes(fig)


def _trace_figure(doc: dict) -> bytes:
    fig = Figure(figsize=(5.0, 3.0))
    ax = fig.subplots()
    for c in doc["candidates"]:
        obj = np.array(c["trace_objective"])
        line, = ax.plot(np.minimum.accumulate(obj), "-", label=f"{c['model']} / {c['scope']}: best so far")
        ax.plot(obj, ".", color=line.get_color(), alpha=0.3, ms=3)
    ax.set(xlabel="evaluation", ylabel="objective (distances / spreads)", yscale="log")
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize="x-small")
    return png_bytes(fig)


def write_fit_report(out: Path, doc: dict) -> None:
    """``report.md`` / ``report.html`` of a ``fit.json`` dict (:func:`fit_json`)."""
    rep = Report(f"nocsforge fit: {doc.get('scene')} to {doc.get('target_spec')}")
    rep.bullets(doc["summary"])
    rep.text(f"{doc['frames']['source']} scene frames re-composed per candidate, {doc['frames']['target']} target "
             f"frames measured, {doc['evaluations']} evaluations of `scipy.optimize.differential_evolution` in all "
             f"(budget {doc.get('budget')} per candidate, seed {doc.get('seed')}).")
    o = doc["objective"]
    rep.heading("Candidates")
    keys = o["statistics"]
    rep.table(["model", "scope", "fitted parameters", "objective", "worsened", *keys],
              [[c["model"], c["scope"], ", ".join(f"{k} {v:.4g}" for k, v in c["params_fitted"].items()),
                f"{c['objective']:.4g}{_iv(c['objective_interval'])}", ", ".join(c["worsened"]) or "-",
                *[f"{_fmt(c['distances'][k]['value'])}{_iv(c['distances'][k]['interval'])}" for k in keys]]
               for c in doc["candidates"]]
              + [["scene as given", "-", "-", f"{o['before']:.4g}{_iv(o['before_interval'])}", "-",
                  *[f"{_fmt(doc['distances'][k]['before'])}{_iv(doc['distances'][k]['before_interval'])}"
                    for k in keys]]],
              caption=f"distances to the target with their {o['confidence']:.0%} bootstrap intervals over target and "
                      f"scene frames ({o['bootstrap']} resamples)")
    rep.heading("Objective")
    rep.text(f"Each distance divided by its spread (the distance frame sampling alone gives: bootstrap over the "
             f"target's and the scene's frames), averaged within the depth and within the image statistics; "
             f"weights depth {o['weights']['depth']:g}, image {o['weights']['image']:g} (`--image-weight`).")
    rep.table(["statistic", "unit", "spread", "before", "after", "worsened"],
              [[k, d["unit"] or "-", _fmt(d["spread"]), f"{_fmt(d['before'])}{_iv(d['before_interval'])}",
                f"{_fmt(d['after'])}{_iv(d['after_interval'])}", "yes" if d["worsened"] else "-"]
               for k, d in doc["distances"].items()],
              caption="curves: mean |difference| over the bins both sets fill; rates: |difference|; "
                      "image statistics: Wasserstein-1 over frames")
    if doc["searched"]:
        rep.heading("Parameters")
        rep.table(["parameter", "scene", "fitted"],
                  [[p["name"], _fmt(doc["params_start"][p["name"]]), _fmt(doc["params_fitted"][p["name"]])]
                   for p in doc["searched"]])
    rep.heading("Before / after")
    for key in _CURVES:
        rep.figure(key, _pair_figure(key, doc), caption=f"{key}: left the scene as given, right the fitted scene")
    rep.table(["rate", "target", "before", "after"],
              [[k, _fmt(doc["scalars"]["target"][k]), _fmt(doc["scalars"]["before"][k]),
                _fmt(doc["scalars"]["after"][k])] for k in doc["scalars"]["target"]])
    rep.heading("Search trace")
    rep.figure("trace", _trace_figure(doc), caption="objective per evaluation, per candidate")
    rep.write(out)
    from studies.view.fit_page import write_fit_curves  # every curve before / after on one page: curves.html

    write_fit_curves(out)
