"""The files of the gap report: the plots, ``report.md`` and ``report.html`` (one document
written by :class:`nocsforge_core.report.Report`: the same sections in both, plots next to the
Markdown and embedded in the HTML), and ``gap.json`` (every number)."""
from __future__ import annotations

from pathlib import Path

from studies.gap.compare import INSTANCE_NOTES, INSTANCE_SENTENCES
from studies.gap.features import FD_SPLITS
from studies.gap.images import IMAGE_KEYS
from studies.gap.measure import SetMeasures
from studies.gap.plots import plot_depth, plot_holes, plot_images, plot_instances
from nocsforge_core.report import Report, write_json


def _fmt(v, spec: str = ".3g") -> str:
    return "-" if v is None else format(v, spec) if isinstance(v, (int, float)) else str(v)


def _sections(res: dict) -> list[dict]:
    """The report as sections: title, sentence, notes, tables (header, rows), figures."""
    A, B = res["names"]["A"], res["names"]["B"]  # display names; numbers are keyed "A", "B"
    cfg = res["config"]
    secs = []
    edges = res["bins_m"]
    dn, ho = res["depth_noise"], res["holes"]
    rows = [[f"{edges[k]:g}-{edges[k + 1]:g}", _fmt(dn["A"]["median_residual_mm"][k], ".2f"),
             str(dn["A"]["windows"][k]), _fmt(dn["B"]["median_residual_mm"][k], ".2f"), str(dn["B"]["windows"][k])]
            for k in range(len(edges) - 1) if dn["A"]["windows"][k] or dn["B"]["windows"][k]]
    secs.append({"title": "Depth noise vs distance", "sentence": dn["sentence"],
                 "notes": [f"Least-squares planes in {cfg['window']}x{cfg['window']} px windows with "
                           + ("all pixels valid" if cfg["plane_min_valid"] >= 1 else
                              f"at least {100 * cfg['plane_min_valid']:g}% of the pixels valid")
                           + f" and no depth edge or mask border; median "
                           f"of the residual std per bin (bins with fewer than {cfg['min_windows_per_bin']} windows "
                           f"are left out). Windows: {A} {dn['A']['windows_total']}, {B} {dn['B']['windows_total']}."],
                 "tables": [(["distance m", f"{A} mm", f"{A} windows", f"{B} mm", f"{B} windows"], rows)],
                 "figures": ["depth_vs_distance.png"]})
    hrows = [[kd.replace("_", " "), _fmt(None if ho["A"][kd] is None else 100 * ho["A"][kd], ".2f"),
              _fmt(None if ho["B"][kd] is None else 100 * ho["B"][kd], ".2f")]
             for kd in ("overall", "near_edges", "away_from_edges", "band_fraction")]
    hrows.append(["windows without depth", f"{ho['A']['empty_windows']}/{ho['A']['windows_total']}",
                  f"{ho['B']['empty_windows']}/{ho['B']['windows_total']}"])
    secs.append({"title": "Depth holes", "sentence": ho["sentence"],
                 "notes": [f"Near edges: within {cfg['edge_band_px']} px of a depth jump "
                           f"(> {cfg['depth_edge_rel']:g} x depth) or an instance-mask border (band fraction = "
                           f"share of pixels in that band). "
                           f"Vs distance: {cfg['hole_window']} px windows at the median depth of their valid pixels "
                           f"(see the right plot of the depth section)."],
                 "tables": [(["hole rate %", A, B], hrows)], "figures": ["holes.png"]})
    for key, (title, *_rest) in INSTANCE_SENTENCES.items():
        per = res["instances"][key]
        rows = [[c, str(v["A"]["n"]), _fmt(v["A"]["mean"]), str(v["B"]["n"]), _fmt(v["B"]["mean"]), _fmt(v["w1"])]
                for c, v in per.items() if c != "sentence"]
        secs.append({"title": title, "sentence": per["sentence"], "notes": [INSTANCE_NOTES[key]],
                     "tables": [(["category", f"n {A}", f"mean {A}", f"n {B}", f"mean {B}", "W1"], rows)],
                     "figures": [f"instances_{key}.png"]})
        if key == "diagonal_m":
            ext = res["instances"]["mean_extents_m"]
            secs[-1]["tables"].append((["category", f"mean extents {A} m", f"mean extents {B} m"],
                                       [[c, *("-" if v[n] is None else " x ".join(f"{x:.3f}" for x in v[n])
                                              for n in "AB")] for c, v in ext.items()]))
    im = res["images"]
    rows = [[k, _fmt(im[k]["A"]["mean"]), _fmt(im[k]["B"]["mean"]), _fmt(im[k]["w1"])] for k in IMAGE_KEYS]
    secs.append({"title": "Image statistics", "sentence": im["brightness"]["sentence"],
                 "notes": [im[k]["sentence"] for k in ("saturation", "sharpness", "noise")] +
                          [im["chromaticity"]["sentence"]],
                 "tables": [(["statistic", f"mean {A}", f"mean {B}", "W1"], rows)], "figures": ["images.png"]})
    fe = res["features"]
    if "skipped" in fe:
        secs.append({"title": "Learned-feature distance", "sentence": fe["skipped"], "notes": [], "tables": [],
                     "figures": []})
    else:
        rows = [["all", _fmt(fe["fd"]), f"{fe['instances']['A']} / {fe['instances']['B']}"]]
        rows += [[c, _fmt(v["fd"]), f"{v['n'][0]} / {v['n'][1]}"] for c, v in fe["per_category"].items()]
        secs.append({"title": "Learned-feature distance", "sentence": fe["sentence"],
                     "notes": [f"Checkpoint {fe.get('checkpoint')}; features of dimension {fe['feature_dim']} "
                               f"projected on the top {fe['dims_used']} principal axes of both sets pooled "
                               f"(a lower bound of the full distance). Equal-size check ({fe['half_size']} "
                               f"instances a side, mean of {FD_SPLITS} random splits): half of {A} to {B} "
                               f"{_fmt(fe['half_fd_A_B'])}, half of {A} to the other half {_fmt(fe['half_fd_A_A'])}."],
                     "tables": [(["category", "Frechet distance", f"instances {A} / {B}"], rows)], "figures": []})
    return secs


def _header(res: dict) -> list[str]:
    return [f"{res['names'][n]}: {d['spec']} ({d['layout']}, split {d['split']}): {d['frames_measured']} of "
            f"{d['frames_listed']} frames measured, {d['instances']} instances" for n, d in res["datasets"].items()]


def build_report(res: dict, secs: list[dict], figures: dict[str, bytes]) -> Report:
    """The report document: the datasets, a summary of the sentences, then one section each
    with its sentence, notes, tables and plots (``figures``: file name -> PNG bytes)."""
    rep = Report("Domain-gap report")
    rep.bullets(_header(res))
    rep.heading("Summary")
    rep.bullets([s["sentence"] for s in secs])
    for s in secs:
        rep.heading(s["title"])
        rep.text(f"**{s['sentence']}**")
        if s["notes"]:
            rep.text("\n".join(s["notes"]))
        for head, rows in s["tables"]:
            rep.table(head, rows)
        for f in s["figures"]:
            rep.figure(f.removesuffix(".png"), figures[f], alt=s["title"])
    return rep


def write_report(A: SetMeasures, B: SetMeasures, res: dict, out: Path) -> dict[str, Path]:
    """Write the PNGs, ``report.md``, ``report.html`` and ``gap.json`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = {"depth_vs_distance.png": plot_depth(res), "holes.png": plot_holes(res)}
    for key, spec in INSTANCE_SENTENCES.items():
        figures[f"instances_{key}.png"] = plot_instances(A, B, key, spec[0])
    figures["images.png"] = plot_images(A, B)
    secs = _sections(res)
    res["sentences"] = [s["sentence"] for s in secs]
    written = build_report(res, secs, figures).write(out, figure_dir="")
    return {"md": written["markdown"], "html": written["html"], "json": write_json(out / "gap.json", res)}
