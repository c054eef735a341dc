"""The files of a fit: ``fit.json`` (every number, deterministic) and ``report.html`` / ``report.md``
(written with :class:`nocsforge_core.report.Report`): per statistic the distance before and after, and
the before / after plots side by side (scene vs target on the left, fitted vs target on the right)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from studies.fit.measures import ANGLE_EDGES_DEG, STATISTICS, FitStats, curves, scalars
from studies.gap.measure import GapConfig
from nocsforge_core.report import Report, png_bytes

_CURVES = {"noise_vs_distance": ("distance (m)", "plane-fit residual std (mm)"),
           "noise_vs_angle": ("incidence angle (deg)", "plane-fit residual std (mm)"),
           "hole_rate_vs_distance": ("distance (m)", "hole rate"),
           "quantisation_step": ("distance (m)", "smallest depth step (mm)")}


def _num(v):
    return None if v is None or not np.isfinite(v) else float(v)


def fit_json(res, target: FitStats, gap_cfg: GapConfig, **meta) -> dict:
    cb, ca, ct = curves(res.stats_before, gap_cfg), curves(res.stats_after, gap_cfg), curves(target, gap_cfg)
    return {
        "format": "nocsforge-fit", "version": 1, **{k: str(v) if isinstance(v, Path) else v for k, v in meta.items()},
        "model": res.model, "optimiser": "scipy.optimize.differential_evolution",
        "searched": [{"name": p.name, "low": p.lo, "high": p.hi, "log": p.log, "integer": p.integer}
                     for p in res.params],
        "params_start": res.start, "params_fitted": res.fitted,
        "distances": {k: {"unit": STATISTICS[k][0], "before": res.before[k], "after": res.after[k]} for k in STATISTICS},
        "curves": {k: {"target": [_num(v) for v in ct[k]], "before": [_num(v) for v in cb[k]],
                       "after": [_num(v) for v in ca[k]]} for k in ct},
        "scalars": {"target": scalars(target), "before": scalars(res.stats_before), "after": scalars(res.stats_after)},
        "bins_m": gap_cfg.bin_edges().tolist(), "angle_bins_deg": ANGLE_EDGES_DEG.tolist(),
        "frames": {"target": target.frames, "source": res.stats_before.frames},
        "improved": res.improved, "evaluations": res.evaluations, "trace": res.trace,
    }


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
    obj = np.array([t["objective"] for t in doc["trace"]])
    fig = Figure(figsize=(5.0, 3.0))
    ax = fig.subplots()
    ax.plot(obj, ".", color="tab:gray", label="candidate")
    ax.plot(np.minimum.accumulate(obj), "-", color="tab:green", label="best so far")
    ax.set(xlabel="evaluation", ylabel="objective (sum of distances / before)")
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize="x-small")
    return png_bytes(fig)


def write_fit_report(out: Path, res, target: FitStats, gap_cfg: GapConfig, doc: dict) -> None:
    rep = Report(f"nocsforge fit: {doc.get('scene')} to {doc.get('target_spec')}")
    rep.text(f"Model `{res.model}`, {doc['frames']['source']} scene frames re-composed per candidate, "
             f"{doc['frames']['target']} target frames measured, {res.evaluations} evaluations of "
             f"`scipy.optimize.differential_evolution` (seed {doc.get('seed')}).")
    if not res.improved:
        rep.text("**No candidate matched the target better than the scene as given; the scene is kept "
                 "unchanged** (raise `--budget` or `--frames`).")
    rep.heading("Parameters")
    rep.table(["parameter", "scene", "fitted"],
              [[p.name, f"{res.start[p.name]:.4g}", f"{res.fitted[p.name]:.4g}"] for p in res.params])
    rep.heading("Distances to the target")
    fmt = lambda v: "n/a" if v is None else f"{v:.4g}"  # noqa: E731
    rep.table(["statistic", "unit", "before", "after"],
              [[k, d["unit"] or "-", fmt(d["before"]), fmt(d["after"])] for k, d in doc["distances"].items()],
              caption="curves: mean |difference| over the bins both sets fill; rates: |difference|; "
                      "image statistics: Wasserstein-1 over frames")
    rep.heading("Before / after")
    for key in _CURVES:
        rep.figure(key, _pair_figure(key, doc), caption=f"{key}: left the scene as given, right the fitted scene")
    rep.table(["rate", "target", "before", "after"],
              [[k, fmt(doc["scalars"]["target"][k]), fmt(doc["scalars"]["before"][k]), fmt(doc["scalars"]["after"][k])]
               for k in doc["scalars"]["target"]])
    rep.heading("Search trace")
    rep.figure("trace", _trace_figure(doc), caption="objective per evaluation")
    rep.write(out)
    from studies.view.fit_page import write_fit_curves  # every curve before / after on one page: curves.html

    write_fit_curves(out)
