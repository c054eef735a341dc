"""The browser's histograms (matplotlib's object API on the Agg canvas, as
:mod:`studies.gap.plots`): one figure per quantity, a panel for all instances and one per
category, one outline per dataset labelled with its own name, densities so that sets of
different sizes compare (:func:`plot_quantity`, :func:`plot_objects_per_frame`,
:func:`plot_handles`). One dataset alone: a single figure (:func:`plot_single`) of eight
panels, each quantity's instances stacked by category (the stack's top is all instances), the
instances per frame and the mug handles, in counts; one figure, because matplotlib's cost is
per panel, and stacked categories read as well as a panel each. Every function returns the PNG bytes and the counts drawn (panel -> dataset name -> n), which
``view.json`` records and the tests check against the datasets."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from nocsforge_core.categories import BY_ID
from nocsforge_core.report import png_bytes
from studies.gap.plots import COLOURS, _figure
from studies.view.collect import DatasetView

PALETTE = COLOURS + ("tab:green", "tab:red", "tab:purple")
CATEGORY_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
                    "tab:gray", "tab:olive", "tab:cyan")

# quantity -> (title, x label, bins kind)
QUANTITIES = {
    "distance_m": ("Distance to the camera", "||t||, m", "linear"),
    "elevation_deg": ("Viewing elevation", "deg (90 = from above)", "linear"),
    "inplane_deg": ("In-plane rotation of the up axis", "deg (0 = up in the image)", "linear"),
    "visible_fraction": ("Visible fraction", "mask px / projected model hull", "unit"),
    "diagonal_m": ("Metric size", "box diagonal s, m", "linear"),
    "pixels": ("Mask pixels", "pixels (log scale)", "log"),
}


def _edges(pooled: np.ndarray, kind: str) -> np.ndarray:
    bins = int(np.clip(2 * np.sqrt(len(pooled)), 8, 30))  # a few dozen instances should not look like a comb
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
        ax.stairs(h, edges, color=col, label=name)
    if kind == "log":
        from matplotlib.ticker import NullFormatter

        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlim(edges[0], edges[-1])
    _few_ticks(ax)
    return counts


def _few_ticks(ax) -> None:
    """Four ticks a side at most: ticks are most of a small panel's drawing time."""
    from matplotlib.ticker import MaxNLocator

    if ax.get_xscale() != "log":
        ax.xaxis.set_major_locator(MaxNLocator(4))
    ax.yaxis.set_major_locator(MaxNLocator(4))
    ax.tick_params(labelsize="x-small")


def _label(ax, cname: str, counts: dict[str, int], first: bool) -> None:
    """Panel title with each set's n; the legend (the sets' names) on the first panel only:
    legends cost more to draw than the histograms."""
    ns = ", ".join(str(n) for n in counts.values())
    ax.set_title(f"{cname} (n={ns})", fontsize="small")
    if first and len(counts) > 1:
        ax.legend(fontsize="x-small", loc="upper right")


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
        _label(ax, cname, counts[cname], cid is None)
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
        _label(ax, cname, counts[cname], cid is None)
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


def plot_single(view: DatasetView) -> tuple[bytes, dict]:
    """One dataset: the six quantities as histograms stacked by category, instances per frame,
    and mug handle visibility, in one figure of 2 x 4 panels (counts)."""
    tab = view.instance_table()
    cats = sorted({int(c) for c in tab["cls_id"]})
    fig = _figure(16, 6.4, suptitle=True)
    axes = fig.subplots(2, 4).ravel()
    counts: dict = {}
    for ax, (key, (title, xlabel, kind)) in zip(axes, QUANTITIES.items()):
        x_all = tab[key]
        fin = np.isfinite(x_all)
        edges = _edges(x_all[fin], kind)
        bottom = np.zeros(len(edges) - 1)
        counts[key] = {"all": {view.name: int(fin.sum())}}
        for c in cats:
            x = x_all[fin & (tab["cls_id"] == c)]
            counts[key][BY_ID[c].name] = {view.name: int(len(x))}
            h, _ = np.histogram(np.clip(x, edges[0], edges[-1]), edges)
            ax.stairs(bottom + h, edges, baseline=bottom, fill=True, alpha=0.8,
                      color=CATEGORY_COLOURS[(c - 1) % len(CATEGORY_COLOURS)], label=f"{BY_ID[c].name} ({len(x)})")
            bottom = bottom + h
        if kind == "log":
            from matplotlib.ticker import NullFormatter

            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        if len(edges) > 1:
            ax.set_xlim(edges[0], edges[-1])
        ax.set_title(f"{title} (n={int(fin.sum())})", fontsize="small")
        ax.set_xlabel(xlabel, fontsize="x-small")
        ax.set_ylabel("instances", fontsize="x-small")
        ax.tick_params(labelsize="x-small")
    if cats:
        axes[0].legend(fontsize="x-small", loc="upper right")
    per = view.objects_per_frame()
    edges = _edges(per.astype(np.float64), "int")
    h, _ = np.histogram(per, edges)
    axes[6].stairs(h, edges, fill=True, alpha=0.8, color="tab:gray")
    axes[6].set_title(f"Objects per frame (n={len(per)} frames)", fontsize="small")
    axes[6].set_xlabel("category instances in the frame", fontsize="x-small")
    axes[6].set_ylabel("frames", fontsize="x-small")
    axes[6].tick_params(labelsize="x-small")
    counts["objects_per_frame"] = {"all": {view.name: int(len(per))}}
    counts["objects_per_frame"].update({BY_ID[c].name: {view.name: int(len(per))} for c in cats})
    h = tab["handle"][tab["handle"] >= 0]
    n = [int((h == 1).sum()), int((h == 0).sum())]
    axes[7].bar([0, 1], n, color=["tab:green", "tab:red"])
    axes[7].set_xticks([0, 1], ["handle visible", "handle hidden"], fontsize="x-small")
    axes[7].set_title(f"Mug handle visibility (n={sum(n)} mugs)", fontsize="small")
    axes[7].tick_params(labelsize="x-small")
    counts["handle_visibility"] = {"mug": {view.name: {"visible": n[0], "hidden": n[1]}}}
    fig.suptitle(f"{view.name}: per-instance distributions, stacked by category")
    return png_bytes(fig, dpi=80), counts
