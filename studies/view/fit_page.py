"""The before / after page of a sensor fit (``nocsforge fit``), in the dataset browser's style:
every depth curve of the fit in one figure, the scene as given (left) and the fitted scene
(right) each against the target, with the distances and parameters beside. It reads only the
fit's own output, ``FIT_DIR/fit.json``, and writes ``FIT_DIR/curves.html`` (``curves.md``,
``figures/curves.png``) with :class:`nocsforge_core.report.Report`, so it can be rebuilt from any
finished fit folder (:func:`write_fit_curves`)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nocsforge_core.report import Report, png_bytes
from studies.gap.plots import _figure

# curve key of fit.json -> (x label, y label, x bins key of fit.json)
CURVES = {"noise_vs_distance": ("distance, m", "plane-fit residual std, mm", "bins_m"),
          "noise_vs_angle": ("incidence angle, deg", "plane-fit residual std, mm", "angle_bins_deg"),
          "hole_rate_vs_distance": ("distance, m", "hole rate", "bins_m"),
          "quantisation_step": ("distance, m", "smallest depth step, mm", "bins_m")}


def _values(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], float)


def curves_figure(doc: dict) -> bytes:
    """Rows: the curves of ``doc`` (a fit.json); columns: before | after, the target in black."""
    keys = [k for k in CURVES if k in doc.get("curves", {})]
    fig = _figure(10, 2.6 * max(len(keys), 1), suptitle=True)
    axes = np.atleast_2d(fig.subplots(max(len(keys), 1), 2, squeeze=False))
    for row, key in zip(axes, keys):
        xlabel, ylabel, bins = CURVES[key]
        edges = np.asarray(doc[bins], float)
        x = 0.5 * (edges[:-1] + edges[1:])
        c = doc["curves"][key]
        for ax, side, colour in zip(row, ("before", "after"), ("tab:blue", "tab:green")):
            ax.plot(x, _values(c["target"]), "o-", color="black", ms=3, label="target")
            ax.plot(x, _values(c[side]), "s-", color=colour, ms=3, label="scene" if side == "before" else "fitted")
            d = doc.get("distances", {}).get(key, {}).get(side)
            ax.set_title(f"{key.replace('_', ' ')}, {side}: distance {'n/a' if d is None else f'{d:.3g}'}",
                         fontsize="small")
            ax.set_xlabel(xlabel, fontsize="x-small")
            ax.set_ylabel(ylabel, fontsize="x-small")
            ax.grid(True, alpha=0.4)
            ax.tick_params(labelsize="x-small")
            ax.legend(fontsize="x-small", loc="upper left")
        lo = np.nanmin([np.nanmin(_values(c[s])) if np.isfinite(_values(c[s])).any() else np.nan
                        for s in ("target", "before", "after")] + [np.inf])
        hi = np.nanmax([np.nanmax(_values(c[s])) if np.isfinite(_values(c[s])).any() else np.nan
                        for s in ("target", "before", "after")] + [-np.inf])
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo:  # one y range a row: before and after compare by eye
            pad = 0.05 * (hi - lo)
            for ax in row:
                ax.set_ylim(lo - pad, hi + pad)
    fig.suptitle("Depth curves: the scene as given (left) and fitted (right), each against the target")
    return png_bytes(fig, dpi=80)


def fit_curves_report(doc: dict) -> Report:
    rep = Report(f"nocsforge fit: before / after, {doc.get('scene')} to {doc.get('target_spec')}")
    rep.text(f"Model `{doc.get('model')}`, {doc.get('evaluations')} evaluations; "
             + ("the fitted scene is closer to the target." if doc.get("improved") else
                "**no candidate was closer than the scene as given: the scene is kept.**")
             + " The full report with the search trace: [report.html](report.html).")
    fmt = lambda v: "n/a" if v is None else f"{v:.4g}"  # noqa: E731
    dist = doc.get("distances", {})
    rep.table(["statistic", "unit", "before", "after", "change"],
              [[k, d.get("unit") or "-", fmt(d.get("before")), fmt(d.get("after")),
                "-" if d.get("before") in (None, 0) or d.get("after") is None
                else f"{100 * (d['after'] - d['before']) / d['before']:+.0f} %"] for k, d in dist.items()],
              caption="distance of each statistic to the target, before and after the fit")
    rep.figure("curves", curves_figure(doc), alt="depth curves before and after the fit")
    start, fitted = doc.get("params_start", {}), doc.get("params_fitted", {})
    rep.table(["parameter", "scene", "fitted"], [[k, fmt(start.get(k)), fmt(fitted.get(k))] for k in fitted])
    sc = doc.get("scalars", {})
    if sc.get("target"):
        rep.table(["rate", "target", "before", "after"],
                  [[k, fmt(sc["target"].get(k)), fmt(sc.get("before", {}).get(k)), fmt(sc.get("after", {}).get(k))]
                   for k in sc["target"]])
    return rep


def write_fit_curves(fit_dir: str | Path) -> Path:
    """Write ``curves.html`` (and ``curves.md``, ``figures/curves.png``) of the fit in ``fit_dir``
    from its ``fit.json``; returns the page's path. A ValueError names a missing or foreign fit.json."""
    fit_dir = Path(fit_dir)
    try:
        doc = json.loads((fit_dir / "fit.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ValueError(f"{fit_dir / 'fit.json'}: unreadable ({err}); expected the folder of nocsforge fit") from None
    if not isinstance(doc, dict) or doc.get("format") != "nocsforge-fit":
        raise ValueError(f"{fit_dir / 'fit.json'}: not written by nocsforge fit (format {doc.get('format')!r})"
                         if isinstance(doc, dict) else f"{fit_dir / 'fit.json'}: not a JSON object")
    return fit_curves_report(doc).write(fit_dir, stem="curves", figure_dir="figures", embed=False)["html"]
