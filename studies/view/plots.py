"""The browser's histograms (matplotlib's object API on the Agg canvas, as
:mod:`studies.gap.plots`): one figure per quantity, a panel for all instances and one per
category, one outline per dataset labelled with its own name. One dataset: counts (instances,
or frames for objects per frame); several: densities, so that sets of different sizes compare.
Every function returns the PNG bytes and the counts drawn (panel -> dataset name -> n), which
``view.json`` records and the tests check against the datasets."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from nocsforge_core.categories import BY_ID
from nocsforge_core.report import png_bytes
from studies.gap.plots import COLOURS, _figure
from studies.view.collect import DatasetView

PALETTE = COLOURS + ("tab:green", "tab:red", "tab:purple")

# quantity -> (title, x label, bins kind)
QUANTITIES = {
    "distance_m": ("Distance to the camera", "||t||, m", "linear"),
    "elevation_deg": ("Viewing elevation", "deg (90 = from above)", "linear"),
    "inplane_deg": ("In-plane rotation of the up axis", "deg (0 = up in the image)", "linear"),
    "visible_fraction": ("Visible fraction", "mask px / projected model hull", "unit"),
    "diagonal_m": ("Metric size", "box diagonal s, m", "linear"),
    "pixels": ("Mask pixels", "pixels (log scale)", "log"),
}


def _edges(pooled: np.ndarray, kind: str, bins: int = 30) -> np.ndarray:
    if kind == "unit":
        return np.linspace(0.0, 1.0, 21)
    if kind == "int":
        hi = int(pooled.max()) if len(pooled) else 1
        return np.arange(-0.5, hi + 1.5, 1.0)
    lo, hi = (float(pooled.min()), float(pooled.max())) if len(pooled) else (0.0, 1.0)
    if kind == "log":
        lo, hi = max(lo, 1.0), max(hi, 1.0)
        return np.geomspace(lo, hi * 1.0001 if hi > lo else lo * 1.5, bins + 1)
    return np.linspace(lo, hi if hi > lo else lo + 1e-6, bins + 1)


def _panels(views: Sequence[DatasetView]) -> list[tuple[str, int | None]]:
    cats = sorted({int(c) for v in views for c in v.instance_table()["cls_id"]})
    return [("all", None)] + [(BY_ID[c].name, c) for c in cats]


def _grid(n: int):
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig = _figure(3.2 * cols, 2.6 * rows, suptitle=True)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes


def _pooled(arrays) -> np.ndarray:
    x = np.concatenate([np.asarray(a, np.float64) for a in arrays]) if arrays else np.zeros(0)
    return x[np.isfinite(x)]


def _draw(ax, series: list[tuple[str, np.ndarray]], kind: str, density: bool, edges: np.ndarray) -> dict[str, int]:
    """One panel; the same ``edges`` in every panel of a figure, so the categories compare."""
    finite = [(name, x[np.isfinite(x)]) for name, x in series]
    counts = {name: int(len(x)) for name, x in finite}
    if not any(len(x) for _, x in finite):
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return counts
    for k, (name, x) in enumerate(finite):
        if not len(x):
            continue
        col = PALETTE[k % len(PALETTE)]
        h, _ = np.histogram(np.clip(x, edges[0], edges[-1]), edges, density=density and len(x) > 0)
        ax.stairs(h, edges, fill=True, alpha=0.3, color=col)
        ax.stairs(h, edges, color=col, label=f"{name} (n={len(x)})")
    if kind == "log":
        from matplotlib.ticker import NullFormatter

        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlim(edges[0], edges[-1])
    ax.legend(fontsize="x-small", loc="upper right")
    return counts


def plot_quantity(views: Sequence[DatasetView], key: str) -> tuple[bytes, dict]:
    """Per-category histograms of one per-instance quantity of :data:`QUANTITIES`."""
    title, xlabel, kind = QUANTITIES[key]
    panels = _panels(views)
    fig, axes = _grid(len(panels))
    density = len(views) > 1
    counts = {}
    tables = [v.instance_table() for v in views]
    edges = _edges(_pooled([t[key] for t in tables]), kind)
    for ax, (cname, cid) in zip(axes, panels):
        series = [(v.name, t[key] if cid is None else t[key][t["cls_id"] == cid]) for v, t in zip(views, tables)]
        counts[cname] = _draw(ax, series, kind, density, edges)
        ax.set_title(cname, fontsize="small")
        ax.set_xlabel(xlabel, fontsize="x-small")
        ax.set_ylabel("density" if density else "instances", fontsize="x-small")
    fig.suptitle(title)
    return png_bytes(fig, dpi=80), counts


def plot_objects_per_frame(views: Sequence[DatasetView]) -> tuple[bytes, dict]:
    """Instances per frame (all categories, then per category, zeros included): counts are frames."""
    panels = _panels(views)
    fig, axes = _grid(len(panels))
    density = len(views) > 1
    counts = {}
    edges = _edges(_pooled([v.objects_per_frame() for v in views]), "int")
    for ax, (cname, cid) in zip(axes, panels):
        series = [(v.name, v.objects_per_frame(cid).astype(np.float64)) for v in views]
        counts[cname] = _draw(ax, series, "int", density, edges)
        ax.set_title(cname, fontsize="small")
        ax.set_xlabel("instances in the frame", fontsize="x-small")
        ax.set_ylabel("share of frames" if density else "frames", fontsize="x-small")
    fig.suptitle("Objects per frame")
    return png_bytes(fig, dpi=80), counts


def plot_handles(views: Sequence[DatasetView]) -> tuple[bytes, dict]:
    """Mugs with the handle visible / hidden, per dataset (share of its mugs when several)."""
    fig = _figure(4.5, 3.0)
    ax = fig.subplots()
    counts = {}
    x = np.arange(2)
    width = 0.8 / max(len(views), 1)
    for k, v in enumerate(views):
        h = v.instance_table()["handle"]
        h = h[h >= 0]
        n = np.array([(h == 1).sum(), (h == 0).sum()], float)
        counts[v.name] = {"visible": int(n[0]), "hidden": int(n[1])}
        y = n / max(n.sum(), 1) if len(views) > 1 else n
        ax.bar(x + (k - (len(views) - 1) / 2) * width, y, width, color=PALETTE[k % len(PALETTE)],
               label=f"{v.name} (n={int(n.sum())})")
    ax.set_xticks(x, ["handle visible", "handle hidden"])
    ax.set_ylabel("share of mugs" if len(views) > 1 else "mugs")
    ax.set_title("Mug handle visibility", fontsize="medium")
    ax.legend(fontsize="x-small", loc="upper right")
    return png_bytes(fig, dpi=80), {"mug": counts}
