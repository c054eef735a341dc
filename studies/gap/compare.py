"""The comparison of two measured sets: every number of ``gap.json`` and the sentence that
says which way each gap points (distributions by Wasserstein-1 distance and means)."""
from __future__ import annotations

from dataclasses import asdict

import numpy as np
from scipy import stats

from studies.gap.images import IMAGE_KEYS
from studies.gap.depth import binned
from studies.gap.measure import GapConfig, SetMeasures, class_name

REL_SAME = 0.05  # two statistics within 5 % of the larger one are "about the same"


def describe(x: np.ndarray) -> dict:
    """n, mean, std, median, p5, p95 of the finite values (None when there are none)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"n": 0, "mean": None, "std": None, "median": None, "p5": None, "p95": None}
    p5, med, p95 = np.percentile(x, [5, 50, 95])
    return {"n": int(len(x)), "mean": float(x.mean()), "std": float(x.std()), "median": float(med),
            "p5": float(p5), "p95": float(p95)}


def compare_values(a: np.ndarray, b: np.ndarray) -> dict:
    """``{"A": describe(a), "B": describe(b), "w1": Wasserstein-1 (same unit) or None}``."""
    fa, fb = np.asarray(a, float), np.asarray(b, float)
    fa, fb = fa[np.isfinite(fa)], fb[np.isfinite(fb)]
    w1 = float(stats.wasserstein_distance(fa, fb)) if len(fa) and len(fb) else None
    return {"A": describe(fa), "B": describe(fb), "w1": w1}


def gap_sentence(names: tuple[str, str], a: float | None, b: float | None, *, stat: str, unit: str, fmt: str,
                 more: str, less: str, same: str, abs_tol: float, extra: str = "") -> str:
    """One sentence saying which way the gap points. ``more`` / ``less`` / ``same`` are
    templates with ``{A}`` and ``{B}`` (e.g. "{B}'s objects are farther than {A}'s")."""
    A, B = names
    if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)):
        return f"{stat}: not enough data in {A} or {B} to compare."
    diff = b - a
    if abs(diff) <= max(abs_tol, REL_SAME * max(abs(a), abs(b))):
        head = same
    else:
        head = more if diff > 0 else less
    return f"{head.format(A=A, B=B)}: {stat} {b:{fmt}}{unit} vs {a:{fmt}}{unit}{extra}."


# Per-instance quantity: (title, statistic, unit, fmt, more, less, same, abs_tol, value used)
INSTANCE_SENTENCES = {
    "distance_m": ("Object distance ||t||", "mean distance", " m", ".3f", "{B}'s objects are farther away than {A}'s",
                   "{B}'s objects are closer than {A}'s", "{A} and {B} place objects at about the same distance",
                   0.005, "mean"),
    "elevation_deg": ("Viewing elevation", "mean elevation", " deg", ".1f",
                      "{B} sees objects from higher above than {A}", "{B} sees objects from lower down than {A}",
                      "{A} and {B} see objects from about the same elevation",
                      1.0, "mean"),
    "inplane_deg": ("In-plane rotation", "mean |in-plane angle|", " deg", ".1f",
                    "{B}'s objects are tilted more in the image plane than {A}'s",
                    "{B}'s objects stand more upright in the image than {A}'s",
                    "{A} and {B} tilt objects in the image plane about equally", 1.0, "mean_abs"),
    "diagonal_m": ("Metric size (box diagonal s)", "mean diagonal", " m", ".3f", "{B}'s objects are larger than {A}'s",
                   "{B}'s objects are smaller than {A}'s", "{A} and {B} have objects of about the same size",
                   0.002, "mean"),
    "visible_fraction": ("Visible fraction (mask / projected 3D box)", "mean visible fraction", "", ".3f",
                         "{B}'s objects are less occluded or truncated than {A}'s",
                         "{B}'s objects are more occluded or truncated than {A}'s",
                         "{A} and {B} show about the same visible fraction", 0.01, "mean"),
}
INSTANCE_NOTES = {
    "distance_m": "||t||: metres from the camera centre to the NOCS box centre.",
    "elevation_deg": "90 deg - angle(-ray, object up axis R[:, 1]): 90 = seen from straight above, 0 = from the "
                     "side, negative = from below.",
    "inplane_deg": "Angle of the projected up axis in the image (0 = up the image, clockwise positive); the plot "
                   "shows the signed angle, the table and W1 its absolute value.",
    "diagonal_m": "s, the metric diagonal of the tight box; the extents s * nocs_extents below.",
    "visible_fraction": "Mask pixels / area of the convex hull of the projected 3D box (the files hold no full "
                        "silhouette): exact for boxes, below 1 for rounder shapes even when unoccluded; truncation "
                        "by the image border counts as not visible.",
}
IMAGE_SENTENCES = {
    "brightness": ("mean grey level", "", ".1f", "{B}'s images are brighter than {A}'s",
                   "{B}'s images are darker than {A}'s", "{A} and {B} are about equally bright", 1.0),
    "saturation": ("mean HSV saturation", "", ".3f", "{B}'s images are more saturated than {A}'s",
                   "{B}'s images are less saturated than {A}'s", "{A} and {B} are about equally saturated", 0.01),
    "sharpness": ("mean variance of the Laplacian", "", ".1f", "{B}'s images are sharper than {A}'s",
                  "{B}'s images are blurrier than {A}'s", "{A} and {B} are about equally sharp", 1.0),
    "noise": ("mean Immerkaer noise sigma", " grey levels", ".2f", "{B}'s images are noisier than {A}'s",
              "{B}'s images are cleaner than {A}'s", "{A} and {B} have about the same image noise", 0.02),
}


def _mm(x):
    return None if x is None or not np.isfinite(x) else float(x) * 1000.0


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if len(x) else None


def compare_sets(A: SetMeasures, B: SetMeasures, cfg: GapConfig) -> dict:
    """Every number of the report (``gap.json``) and its sentences, from two measured sets."""
    names = (A.name, B.name)
    edges = cfg.bin_edges()
    lo, hi = edges[0], edges[-1]
    # Numbers are keyed by role ("A", "B"), so gap.json reads the same whatever the names.
    roles = (("A", A), ("B", B))
    res: dict = {"format": "nocsforge-gap", "version": 1, "config": asdict(cfg), "names": {"A": A.name, "B": B.name},
                 "datasets": {}, "bins_m": edges.tolist()}
    for role, S in roles:
        res["datasets"][role] = {"spec": S.spec, "layout": S.layout, "split": S.split,
                                   "frames_listed": S.frames_listed, "frames_measured": len(S.frame_ids),
                                   "instances": int(len(S.instances["cls_id"]))}

    # depth noise vs distance
    dn = {}
    for role, S in roles:
        d, r = S.plane["distance_m"], S.plane["residual_m"]
        med, cnt = binned(d, r, edges, np.median, cfg.min_windows_per_bin)
        inside = (d >= lo) & (d < hi)
        dn[role] = {"median_residual_mm": [_mm(v) for v in med], "windows": cnt.tolist(),
                      "windows_total": int(len(r)), "overall_median_mm": _mm(_median(r[inside]))}
    a_bins, b_bins = (np.array([np.nan if v is None else v for v in dn[r]["median_residual_mm"]]) for r in "AB")
    both = np.isfinite(a_bins) & np.isfinite(b_bins)
    extra = f" (no distance bin with {cfg.min_windows_per_bin}+ windows in both sets)"
    if both.any():
        k = int(np.nanargmax(np.where(both, np.abs(b_bins - a_bins), np.nan)))
        extra = (f"; in {int((both & (b_bins > a_bins)).sum())} of {int(both.sum())} shared distance bins {B.name} is "
                 f"the noisier; largest gap at {edges[k]:g}-{edges[k + 1]:g} m: {b_bins[k]:.2f} vs {a_bins[k]:.2f} mm")
    dn["sentence"] = gap_sentence(names, dn["A"]["overall_median_mm"], dn["B"]["overall_median_mm"],
                                  stat="median plane-fit residual", unit=" mm", fmt=".2f",
                                  more="{B}'s depth is noisier than {A}'s", less="{B}'s depth is cleaner than {A}'s",
                                  same="{A} and {B} have about equally noisy depth", abs_tol=0.1, extra=extra)
    res["depth_noise"] = dn

    # holes
    ho = {}
    for role, S in roles:
        h = S.holes
        rate_bins, cnt = binned(h["distance_m"], h["rate"], edges, np.mean, 1)
        away = h["pixels"] - h["band_pixels"]
        ho[role] = {"overall": h["holes"] / max(h["pixels"], 1),
                      "near_edges": h["band_holes"] / h["band_pixels"] if h["band_pixels"] else None,
                      "away_from_edges": (h["holes"] - h["band_holes"]) / away if away else None,
                      "band_fraction": h["band_pixels"] / max(h["pixels"], 1), "pixels": h["pixels"],
                      "rate_vs_distance": [None if not np.isfinite(v) else float(v) for v in rate_bins],
                      "windows": cnt.tolist(), "empty_windows": h["empty_windows"],
                      "windows_total": int(len(h["rate"]) + h["empty_windows"])}
    pct = lambda v: "n/a" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    ho["sentence"] = gap_sentence(
        names, 100 * ho["A"]["overall"], 100 * ho["B"]["overall"], stat="hole rate overall", unit="%",
        fmt=".1f", more="{B}'s depth has more holes than {A}'s", less="{B}'s depth has fewer holes than {A}'s",
        same="{A} and {B} have about the same hole rate", abs_tol=0.2,
        extra=f"; within {cfg.edge_band_px} px of edges {pct(ho['B']['near_edges'])} vs "
              f"{pct(ho['A']['near_edges'])}, away from them {pct(ho['B']['away_from_edges'])} vs "
              f"{pct(ho['A']['away_from_edges'])}")
    res["holes"] = ho

    # per-instance distributions
    inst = {}
    for key, (title, stat, unit, fmt, more, less, same, tol, value) in INSTANCE_SENTENCES.items():
        per = {}
        for cname, cid in [("all", None)] + [(class_name(c, A, B), c) for c in sorted(set(A.instances["cls_id"]) |
                                                                                   set(B.instances["cls_id"]))]:
            xa, xb = (S.instances[key][S.instances["cls_id"] == cid] if cid else S.instances[key] for S in (A, B))
            if value == "mean_abs":
                xa, xb = np.abs(xa), np.abs(xb)
            per[cname] = compare_values(xa, xb)
        w1 = per["all"]["w1"]
        per["sentence"] = gap_sentence(names, per["all"]["A"]["mean"], per["all"]["B"]["mean"], stat=stat, unit=unit,
                                       fmt=fmt, more=more, less=less, same=same, abs_tol=tol,
                                       extra="" if w1 is None else f" (W1 {w1:{fmt}}{unit})")
        inst[key] = per
    ext = {}
    for cid in sorted(set(A.instances["cls_id"]) | set(B.instances["cls_id"])):
        ext[class_name(cid, A, B)] = {role: (S.instances["extents_m"][S.instances["cls_id"] == cid].mean(0).tolist()
                                         if (S.instances["cls_id"] == cid).any() else None) for role, S in roles}
    inst["mean_extents_m"] = ext
    res["instances"] = inst

    # image statistics
    im = {k: compare_values(A.images[k], B.images[k]) for k in IMAGE_KEYS}
    for key, (stat, unit, fmt, more, less, same, tol) in IMAGE_SENTENCES.items():
        c = im[key]
        w1 = c["w1"]
        c["sentence"] = gap_sentence(names, c["A"]["mean"], c["B"]["mean"], stat=stat, unit=unit, fmt=fmt, more=more,
                                     less=less, same=same, abs_tol=tol,
                                     extra="" if w1 is None else f" (W1 {w1:{fmt}})")
    chroma = {}
    for role, S in roles:
        rgb = np.array([[S.images[k].mean() if len(S.images[k]) else np.nan for k in ("red", "green", "blue")]])
        chroma[role] = (rgb / rgb.sum()).ravel()
    d = chroma["B"] - chroma["A"]
    im["chromaticity"] = {r: [float(v) for v in chroma[r]] for r in "AB"}
    if not np.all(np.isfinite(d)):
        im["chromaticity"]["sentence"] = f"colour: not enough images in {A.name} or {B.name} to compare."
    else:
        c = int(np.argmax(np.abs(d)))
        ch = ("red", "green", "blue")[c]
        fmt3 = lambda v: "/".join(f"{x:.3f}" for x in v)  # noqa: E731
        head = (f"{A.name} and {B.name} have about the same colour balance" if abs(d[c]) < 0.005 else
                f"{B.name}'s colour leans {'towards' if d[c] > 0 else 'away from'} {ch} compared with {A.name}")
        im["chromaticity"]["sentence"] = (f"{head}: chromaticity r/g/b {fmt3(chroma['B'])} vs "
                                          f"{fmt3(chroma['A'])}.")
    res["images"] = im
    return res
