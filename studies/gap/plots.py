"""The plots of the gap report, as PNG bytes (:func:`nocsforge_core.report.png_bytes`)."""
from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg  # object API: no pyplot global state
from matplotlib.figure import Figure

from studies.gap.images import IMAGE_KEYS
from studies.gap.measure import SetMeasures, class_name
from nocsforge_core.report import png_bytes

COLOURS = ("tab:blue", "tab:orange")  # set A, set B in every plot


def _figure(w: float, h: float, suptitle: bool = False):
    # Fixed margins rather than constrained layout, and legends at a fixed corner: both
    # automatic placements cost more than the measurements of a whole set.
    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.7 / w, right=1 - 0.2 / w, bottom=0.55 / h, top=1 - (0.75 if suptitle else 0.4) / h,
                        wspace=0.35, hspace=0.6)
    return fig


def _hist(ax, a: np.ndarray, b: np.ndarray, names: tuple[str, str], bins: int = 30) -> None:
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    pooled = np.concatenate([a, b])
    if len(pooled) == 0:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    lo, hi = float(pooled.min()), float(pooled.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1e-6, bins + 1)
    for x, name, col in zip((a, b), names, COLOURS):
        if len(x):
            dens, _ = np.histogram(x, edges, density=True)
            ax.stairs(dens, edges, fill=True, alpha=0.35, color=col, label=f"{name} (n={len(x)})")
            ax.stairs(dens, edges, color=col)
    ax.legend(fontsize="x-small", loc="upper right")


def plot_depth(res: dict) -> bytes:
    fig = _figure(10, 3.6)
    ax1, ax2 = fig.subplots(1, 2)
    edges = np.array(res["bins_m"])
    centres = (edges[:-1] + edges[1:]) / 2
    for role, col in zip("AB", COLOURS):
        name = res["names"][role]
        med = np.array([np.nan if v is None else v for v in res["depth_noise"][role]["median_residual_mm"]])
        ax1.plot(centres, med, "o-", color=col, label=name)
        rate = np.array([np.nan if v is None else v for v in res["holes"][role]["rate_vs_distance"]])
        ax2.plot(centres, 100 * rate, "o-", color=col, label=name)
    ax1.set(xlabel="distance (window mean depth), m", ylabel="median plane-fit residual std, mm",
            title="depth noise vs distance")
    ax2.set(xlabel="distance (window median depth), m", ylabel="hole rate, %", title="holes vs distance")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize="small", loc="upper left")
    return png_bytes(fig, dpi=90)


def plot_holes(res: dict) -> bytes:
    fig = _figure(5.5, 3.4)
    ax = fig.subplots()
    kinds = ("overall", "near_edges", "away_from_edges")
    x = np.arange(len(kinds))
    for k, (role, col) in enumerate(zip("AB", COLOURS)):
        vals = [100 * (res["holes"][role][kd] or 0.0) for kd in kinds]
        ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, color=col, label=res["names"][role])
    ax.set_xticks(x, ["overall", "near edges", "away from edges"])
    ax.set(ylabel="hole rate, %", title="depth holes")
    ax.legend(fontsize="small", loc="upper left")
    return png_bytes(fig, dpi=90)


def plot_instances(A: SetMeasures, B: SetMeasures, key: str, title: str) -> bytes:
    cats = sorted(set(A.instances["cls_id"]) | set(B.instances["cls_id"]))
    panels = [("all", None)] + [(class_name(c, A, B), c) for c in cats]
    cols = min(len(panels), 4)
    rows = int(np.ceil(len(panels) / cols))
    fig = _figure(3.2 * cols, 2.6 * rows, suptitle=True)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, (cname, cid) in zip(axes, panels):
        xa, xb = (S.instances[key][S.instances["cls_id"] == cid] if cid else S.instances[key] for S in (A, B))
        _hist(ax, xa, xb, (A.name, B.name))
        ax.set_title(cname, fontsize="small")
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(title)
    return png_bytes(fig, dpi=80)


def plot_images(A: SetMeasures, B: SetMeasures) -> bytes:
    fig = _figure(12, 5)
    axes = fig.subplots(2, 4).ravel()
    for ax, key in zip(axes, IMAGE_KEYS):
        _hist(ax, A.images[key], B.images[key], (A.name, B.name), bins=20)
        ax.set_title(key, fontsize="small")
    axes[-1].set_visible(False)
    return png_bytes(fig, dpi=80)
