"""The browser page of one dataset or of several side by side: a :class:`nocsforge_core.report.Report`
(the one report writer) written as ``index.html`` (the PNGs linked from ``figures/`` beside it:
a folder that opens offline, fetching nothing), ``index.md`` and ``view.json`` (every count the
page shows, and each frame's status and skips)."""
from __future__ import annotations

import json
import os
import re
from collections import Counter
from pathlib import Path
from typing import Sequence

from nocsforge_core.categories import BY_ID
from nocsforge_core.report import Report, Tile, write_json
from studies.view.collect import OCCLUDED_BELOW, DatasetView, FrameView
from studies.view.pictures import detail_png, thumb_png
from studies.view.plots import QUANTITIES, plot_handles, plot_objects_per_frame, plot_quantity, plot_single

OUTPUTS = ("index.html", "index.md", "view.json", "figures", "gap")  # what a view writes into --out
MAX_SKIP_LINES = 60  # per dataset, in the skips section (view.json has them all)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "-", text).strip("-") or "x"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v) or "-"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) or "-"
    return "-" if v is None or v == "" else str(v)


def manifest_rows(m: dict | None) -> dict[str, str]:
    """The facts of a nocsforge manifest a reviewer asks about (key -> text); {} without one."""
    if not isinstance(m, dict):
        return {}
    scene = m.get("scene") if isinstance(m.get("scene"), dict) else {}
    objects = scene.get("objects") if isinstance(scene.get("objects"), dict) else {}
    bgs = scene.get("backgrounds") if isinstance(scene.get("backgrounds"), dict) else {}
    out = scene.get("output") if isinstance(scene.get("output"), dict) else {}
    folders = lambda d: [f.get("path", f) if isinstance(f, dict) else f for f in d.get("folders") or []]  # noqa: E731
    splits = m.get("splits") if isinstance(m.get("splits"), dict) else {}
    rows = {
        "status": m.get("status"), "layout": m.get("layout"), "seed": m.get("seed"),
        "frames written / planned": ", ".join(f"{s} {d.get('frames')}/{d.get('frames_requested')}"
                                              for s, d in splits.items() if isinstance(d, dict)),
        "scene": " - ".join(str(x) for x in (scene.get("name"), scene.get("description")) if x),
        "objects": f"{objects.get('source')} {_fmt(folders(objects)) if folders(objects) else ''}".strip(),
        "category weights": _fmt(objects.get("categories")),
        "objects per frame": _fmt(objects.get("count")), "distractors": _fmt(objects.get("distractors")),
        "backgrounds": f"{bgs.get('source')} {_fmt(folders(bgs)) if folders(bgs) else ''}".strip(),
        "depth sensor": _fmt([d.get("model", d) if isinstance(d, dict) else d for d in out.get("depth_sensor") or []]),
        "assets digest": str(m.get("assets_digest", ""))[:16],
        "asset skips": _fmt(m.get("asset_skips")), "frame skips": _fmt(m.get("skipped")),
        "versions": _fmt(m.get("versions")),
    }
    return {k: _fmt(v) if not isinstance(v, str) else (v or "-") for k, v in rows.items()}


def _instance_line(i: dict) -> str:
    vis = f"visible {i['visible_fraction']:.2f}" + (" (box)" if i.get("visible_from") == "box" else "")
    hv = "" if i["handle"] < 0 else (", handle visible" if i["handle"] else ", handle hidden")
    return (f"{i['inst_id']} {BY_ID[i['cls_id']].name} {i['model_id']}: {i['distance_m']:.2f} m, elev "
            f"{i['elevation_deg']:.0f} deg, {vis}, {int(i['pixels'])} px{hv}")


def _tile(f: FrameView, view: DatasetView, compare: bool, cards: dict[str, str], pictures: bool) -> Tile:
    thumb = detail = None
    if pictures and f.status == "ok":
        fr = view.indexes[f.split].read(f.position)
        thumb, detail = thumb_png(fr), detail_png(fr)
    tags = {"category": f.categories, "split": [f.split], "skips": ["yes" if f.has_skips else "no"],
            "occlusion": ["occluded" if f.occluded else "none"]}
    if compare:
        tags["dataset"] = [view.name]
    models = sorted({i["model_id"] for i in f.instances})
    links = [(f"asset card: {m}", cards[m]) for m in models if m in cards]
    title = f"{view.name}: {f.frame_id}" if compare else f.frame_id
    return Tile(_slug(f"{view.name}-{f.frame_id}"), thumb, detail, title,
                [_instance_line(i) for i in f.instances] + f.skip_lines(), tags, links, flagged=f.has_skips)


def asset_cards(dirs: Sequence[Path], out: Path) -> dict[str, str]:
    """model id -> relative link to its card (``index.html#<model_id>``) in the folders written
    by ``nocsforge assets`` (read from their ``assets.json``); a ValueError names a bad folder."""
    links = {}
    for d in dirs:
        d = Path(d)
        try:
            doc = json.loads((d / "assets.json").read_text(encoding="utf-8"))
            meshes = doc["meshes"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{d / 'assets.json'}: not an assets.json of nocsforge assets ({type(err).__name__}: "
                             f"{err}); pass the --out folder of nocsforge assets") from None
        rel = Path(os.path.relpath(d / "index.html", out)).as_posix()
        for rec in meshes if isinstance(meshes, list) else []:
            if isinstance(rec, dict) and isinstance(rec.get("model_id"), str):
                links.setdefault(rec["model_id"], f"{rel}#{rec['model_id']}")
    return links


def pick_tiles(view: DatasetView, n: int) -> list[FrameView]:
    """Up to ``n`` frames read (spread evenly over those read, in order) plus every frame with
    skips among them first, then up to ``n`` missing ones."""
    read = view.measured
    flagged = [f for f in read if f.has_skips][:n]
    rest = [f for f in read if not f.has_skips]
    k = min(max(n - len(flagged), 0), len(rest))
    chosen = flagged + [rest[int(j * len(rest) / k)] for j in range(k)]  # distinct: the step is >= 1
    chosen.sort(key=lambda f: (f.split, f.position))
    return chosen + [f for f in view.frames if f.status == "missing"][:n]


def build_page(views: Sequence[DatasetView], out: Path, *, thumbnails: int = 48, assets: Sequence[Path] = (),
               gap: dict | None = None, progress: bool = False) -> tuple[Report, dict]:
    """The report and the ``view.json`` document of ``views`` (one dataset, or several compared).
    ``gap``: the result of ``nocsforge gap`` between the first two (its plots are shown)."""
    compare = len(views) > 1
    names = [v.name for v in views]
    rep = Report("nocsforge view: " + " vs ".join(names))
    doc: dict = {"format": "nocsforge-view", "version": 1, "names": names, "datasets": {}, "plots": {}}
    rep.text("Dataset browser: what was skipped, the frames (pick a category, split, skips or occlusion to filter; "
             "click a frame for its colour, NOCS map, depth and masks with each label's projected 3D box and axes, "
             "x red, y green, z blue), the distributions, then the run's manifest.")
    rows = []
    for v in views:
        tab = v.instance_table()
        per_cat = Counter(BY_ID[int(c)].name for c in tab["cls_id"])
        counts = Counter(f.status for f in v.frames)
        rows.append([v.name, str(v.root), v.layout, ", ".join(f"{s} {n}" for s, n in v.splits.items()),
                     str(counts["ok"]), str(counts["missing"]), str(counts["unreadable"]), str(len(tab["cls_id"])),
                     ", ".join(f"{c} {n}" for c, n in sorted(per_cat.items()))])
        doc["datasets"][v.name] = {
            "root": str(v.root), "layout": v.layout, "splits": v.splits, "frames_read": counts["ok"],
            "frames_missing": counts["missing"], "frames_unreadable": counts["unreadable"],
            "instances": len(tab["cls_id"]), "instances_per_category": dict(sorted(per_cat.items())),
            "skips": dict(sorted(v.skip_counts().items())),
            "frames": [{"split": f.split, "frame_id": f.frame_id, "status": f.status, "skips": f.skip_lines(),
                        "instances": len(f.instances), "occluded": f.occluded} for f in v.frames]}
    rep.heading("Summary")
    rep.table(["dataset", "folder", "layout", "frames listed", "read", "missing", "unreadable", "instances",
               "per category"], rows)
    rep.heading("Skips")
    reasons = sorted({r for v in views for r in v.skip_counts()})
    if reasons:
        rep.table(["reason", *names], [[r, *(str(v.skip_counts().get(r, 0)) for v in views)] for r in reasons])
        for v in views:
            lines = [f"{f.split}/{f.frame_id}: " + "; ".join(f.skip_lines()) for f in v.frames if f.has_skips]
            if lines:
                more = len(lines) - MAX_SKIP_LINES
                rep.text(f"**{v.name}**: the frames with skips" + (f" (first {MAX_SKIP_LINES}; all in view.json)"
                                                                    if more > 0 else ""))
                rep.bullets(lines[:MAX_SKIP_LINES])
    else:
        rep.text("None: every listed frame was read and every labelled instance kept by the field's filters.")
    for v in views:
        files = v.manifest.get("asset_skip_files") if isinstance(v.manifest, dict) else None
        if isinstance(files, dict) and files:
            rep.text(f"**{v.name}**: the asset files the run skipped (from its manifest)")
            rep.bullets([f"{kind}: {e.get('path')}: {e.get('reason')}" + (f" ({e['detail']})" if e.get("detail") else "")
                         for kind, entries in files.items() if isinstance(entries, list)
                         for e in entries[:MAX_SKIP_LINES] if isinstance(e, dict)])
    cards = asset_cards(assets, out)
    tiles = []
    todo = [(v, f) for v in views for f in pick_tiles(v, thumbnails)]
    if progress:
        from tqdm import tqdm

        todo = tqdm(todo, desc="view: drawing frames", unit="frame")
    for v, f in todo:
        tiles.append(_tile(f, v, compare, cards, pictures=True))
    rep.heading("Frames")
    rep.text(f"{sum(t.thumb is not None for t in tiles)} frames drawn"
             + (f"; {sum(t.thumb is None for t in tiles)} missing or unreadable ones listed (red)" if
                any(t.thumb is None for t in tiles) else "")
             + "; frames with skips are red." + (" Asset cards link to `nocsforge assets`' pages." if cards else ""))
    rep.browser(tiles, ["dataset", "category", "split", "skips", "occlusion"] if compare else
                ["category", "split", "skips", "occlusion"])
    rep.heading("Distributions")
    rep.text(f"Per instance with mask pixels, per category. Visible fraction: mask pixels over the projected model's "
             f"hull (a frame with one under {OCCLUDED_BELOW:g} counts as occluded)."
             + (" Densities, so that sets of different sizes compare." if compare else ""))
    if compare:
        for key, (title, *_r) in QUANTITIES.items():
            png, counts = plot_quantity(views, key)
            rep.figure(f"hist_{key}", png, alt=title)
            doc["plots"][key] = counts
        png, counts = plot_objects_per_frame(views)
        rep.figure("hist_objects_per_frame", png, alt="objects per frame")
        doc["plots"]["objects_per_frame"] = counts
        png, counts = plot_handles(views)
        rep.figure("hist_handle_visibility", png, alt="mug handle visibility")
        doc["plots"]["handle_visibility"] = counts
    else:
        png, doc["plots"] = plot_single(views[0])
        rep.figure("distributions", png, alt="per-instance distributions, stacked by category")
    manifests = [manifest_rows(v.manifest) for v in views]
    if any(manifests):
        rep.heading("The run's manifest")
        keys = list(dict.fromkeys(k for m in manifests for k in m))
        rep.table(["", *names], [[k, *(m.get(k, "-") for m in manifests)] for k in keys])
    if gap is not None:
        rep.heading("Domain gap (nocsforge gap)")
        rep.text("The measurements and plots of `nocsforge gap` between the first two datasets (its own split "
                 "defaults: val, test for REAL275); the full report with every table: [gap/report.html](gap/report.html).")
        rep.bullets(gap["sentences"])
        for name in ("depth_vs_distance", "holes", "images"):
            rep.figure(f"gap_{name}", (out / "gap" / f"{name}.png").read_bytes(), alt=f"gap: {name}")
    doc["thumbnails"] = sum(t.thumb is not None for t in tiles)
    doc["tiles"] = len(tiles)
    doc["figures"] = sum(1 for b in rep.blocks if b[0] == "figure")
    return rep, doc


def write_page(views: Sequence[DatasetView], out: Path, **kw) -> tuple[dict[str, Path], dict]:
    """Write ``index.html``, ``index.md``, ``figures/`` and ``view.json`` into ``out``; their
    paths and view.json's document."""
    out = Path(out)
    rep, doc = build_page(views, out, **kw)
    paths = rep.write(out, stem="index", figure_dir="figures", embed=False)
    paths["json"] = write_json(out / "view.json", doc)
    return paths, doc
