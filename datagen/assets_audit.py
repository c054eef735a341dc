"""``nocsforge assets SCENE_OR_FOLDER --out DIR``: what a mesh library will look like to a run.

Every mesh of the scene's ``objects.folders`` (or of one folder, read as its layout is
detected, ``up: auto`` for the plain layout) is prepared as a run would prepare it (same
cache) and shown on a card: front, side and top views of the NOCS-normalised mesh with its
NOCS axes (x red, y green, z blue, from the box centre) and its tight box drawn, and the facts
a user checks before a long run: category, source file, detected up / front and how (auto,
stable pose, folder, override), the unit guessed, faces before and after simplification,
texture size, handle found, split, and the skip reason of the skipped ones. The categories
are the scene's ``category_set`` (a folder: ``--categories NAME_OR_YAML``, default NOCS's six),
so a folder of ``teapot/`` and ``shoe/`` meshes is audited under a set that names them.

Writes ``DIR/contact_sheet.png`` (all cards), ``DIR/index.html`` (one card per mesh, the
images embedded: a self-contained page), ``DIR/index.md`` (the same cards, the images in
``DIR/cards/``; both written by :class:`nocsforge_core.report.Report`) and ``DIR/assets.json``
(the same facts, one record per mesh).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core.files import atomic_write_bytes, locked_output, refuse_foreign_outputs
from nocsforge_core.report import Card, Report, write_text
from nocsforge_core.skips import Skipped

VIEW_PX = 160
# What an audit writes into DIR (cards/ holds one PNG per mesh); a user's file of one of these
# names is never overwritten.
AUDIT_OUTPUTS = ("assets.json", "index.html", "index.md", "contact_sheet.png")
_AXIS_BGR = {"x": (0, 0, 230), "y": (0, 170, 0), "z": (230, 60, 0)}


def _draw(rgba: np.ndarray, P: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """The view on white with the tight NOCS box and the NOCS axes (BGR uint8)."""
    a = rgba[:, :, 3:4].astype(np.float32) / 255.0
    img = (rgba[:, :, :3].astype(np.float32) * a + 255.0 * (1 - a)).astype(np.uint8)[:, :, ::-1].copy()

    def px(X):
        h = P @ np.append(X, 1.0)
        return int(round(h[0] / h[2])), int(round(h[1] / h[2]))

    e = np.asarray(extents, np.float64) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * e
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(np.sign(corners[i]) - np.sign(corners[j]))) == 2:  # an edge
                cv2.line(img, px(corners[i]), px(corners[j]), (90, 90, 90), 1, cv2.LINE_AA)
    for k, name in enumerate("xyz"):
        end = np.zeros(3)
        end[k] = 0.4
        cv2.arrowedLine(img, px(np.zeros(3)), px(end), _AXIS_BGR[name], 2, cv2.LINE_AA, tipLength=0.15)
    return img


def _library(target: str, categories=None):
    """(the mesh folder configs, the category set) of a scene file or one folder."""
    from datagen.assets.mesh_folders import MeshFolderConfig
    from nocsforge_core.category_set import load_category_set

    path = Path(target)
    if path.is_dir():
        folders = [MeshFolderConfig(path=str(path))]
        cats = load_category_set(categories)
    else:
        from datagen.config import load_scene

        cfg = load_scene(target)
        if cfg.objects.source != "folders" or not cfg.objects.folders:
            raise ValueError(f"{target}: the scene uses the built-in meshes (objects.source: builtin); "
                             "nothing to audit. Pass a scene with objects.folders or a mesh folder")
        folders = list(cfg.objects.folders)
        cats = cfg.category_set if categories is None else load_category_set(categories)
    return folders, cats


def audit(target: str, out: Path, cache_dir=None, log=print, categories=None) -> list[dict]:
    """Write the audit of ``target`` (a scene file or a mesh folder) into ``out``; the records.
    ``categories``: a category set's name or file (None: the scene's, or NOCS for a folder).
    ``out`` is locked for the audit: a second writer into it is refused, naming the holder."""
    with locked_output(out, log=log):
        return _audit_locked(target, Path(out), cache_dir, log, categories)


def _audit_locked(target: str, out: Path, cache_dir, log, categories) -> list[dict]:
    from datagen.assets.cache import default_cache_dir
    from datagen.assets.mesh_folders import MeshLibrary
    from datagen.preflight import unused_mesh_folders, unused_mesh_folders_warning
    from datagen.render import Renderer, render_views

    refuse_foreign_outputs(out, list(AUDIT_OUTPUTS), "assets.json", {"summary": None, "meshes": None},
                           "nocsforge assets")
    folders, cats = _library(target, categories)
    unused = unused_mesh_folders_warning(unused_mesh_folders(folders, cats), cats)
    if unused:
        log(f"warning: {unused}")
    lib = MeshLibrary(folders, cache_dir=cache_dir if cache_dir is not None else default_cache_dir(),
                      categories=cats)
    from datagen.assets.mesh_folders import NoUsableMeshError

    try:  # the splits a run draws: seeded over the usable meshes
        lib.validate(sorted({e.category for e in lib.entries}))
    except NoUsableMeshError as err:
        log(f"warning: {err}")
    out = Path(out)
    renderer = Renderer(VIEW_PX, VIEW_PX)
    records, cards, pngs = [], [], {}
    try:
        for entry in lib.entries:
            rec = {"model_id": entry.model_id, "category": entry.category, "cls_id": entry.cls_id,
                   "category_set": cats.name, "source": str(entry.path),
                   "split": entry.split, "up_from": entry.how, "up_setting": entry.up, "front_setting": entry.front}
            try:
                model = lib.load(entry.model_id)
            except Skipped as err:
                rec.update(skipped=err.reason, detail=err.detail, split=None)
                records.append(rec)
                cards.append((rec, None))
                continue
            info = model.mesh.metadata
            how = "override" if entry.how == "override" else ("folder" if info.get("orientation") == "given"
                                                              else info.get("orientation"))
            rec.update(skipped=None, up=info.get("up"), front=info.get("front"), orientation=how,
                       orientation_detail=info.get("orientation_detail", ""),
                       unit_guess=(entry.override.unit if entry.override is not None and entry.override.unit
                                   else info.get("unit_guess")),
                       source_faces=info.get("source_faces"), faces=len(model.mesh.faces),
                       texture_size=info.get("texture_size"), handle_found=info.get("handle_found"),
                       nocs_extents=np.round(model.extents, 4).tolist(),
                       # the canonical-frame measures of a symmetric category (mesh_orient.frame_check)
                       **{k: info.get(k) for k in ("roundness", "xz_ratio", "axis_from_y_deg",
                                                   "long_axis_from_y_deg", "frame_check") if k in info})
            views = render_views(renderer, model, VIEW_PX)
            strip = np.hstack([_draw(rgba, P, model.extents) for rgba, P in views.values()])
            pngs[entry.model_id] = cv2.imencode(".png", strip)[1].tobytes()  # written by the report
            rec["image"] = f"cards/{entry.model_id}.png"
            records.append(rec)
            cards.append((rec, strip))
    finally:
        renderer.close()
    lib_report = lib.report.summary()
    write_text(out / "assets.json", json.dumps({"summary": lib_report, "meshes": records}, indent=1))
    _report(records, pngs, lib_report).write(out, stem="index", figure_dir="cards")
    atomic_write_bytes(out / "contact_sheet.png", _sheet(cards))
    log(f"{len(records)} meshes ({lib_report}); wrote {out / 'contact_sheet.png'}, {out / 'index.html'}, "
        f"{out / 'index.md'}, {out / 'assets.json'}")
    return records


def _lines(rec: dict) -> list[str]:
    if rec.get("skipped"):
        return [f"{rec['category']} {rec['model_id']}", f"SKIPPED: {rec['skipped']}", rec.get("detail", "")[:70]]
    tex = rec.get("texture_size")
    tex_s = "vertex colours" if not tex else f"texture {tex[0][0]}x{tex[0][1]} -> {tex[1][0]}x{tex[1][1]}"
    up = "[" + ", ".join(f"{x:+.2f}" for x in rec["up"]) + "]"
    lines = [f"{rec['category']} {rec['model_id']} ({rec['split']})",
             f"up {up} by {rec['orientation']}, unit {rec['unit_guess']}",
             f"faces {rec['source_faces']} -> {rec['faces']}, {tex_s}"
             + ("" if rec.get("handle_found") is None else f", handle {'found' if rec['handle_found'] else 'NOT found'}")]
    if rec.get("frame_check"):
        decided = rec["frame_check"].split(" (")[0]
        lines.append(f"round {rec['roundness']:.3f}, axis {rec['axis_from_y_deg']:.1f} deg from y; frame: {decided}")
    return lines


def _sheet(cards) -> bytes:
    w, text_h = 3 * VIEW_PX, 70  # four lines of text
    tiles = []
    for rec, strip in cards:
        tile = np.full((VIEW_PX + text_h, w, 3), 255, np.uint8)
        if strip is not None:
            tile[:VIEW_PX] = strip
        else:
            tile[:VIEW_PX] = (220, 220, 245)
        for i, line in enumerate(_lines(rec)):
            cv2.putText(tile, line[:80], (4, VIEW_PX + 14 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                        (0, 0, 160) if rec.get("skipped") else (20, 20, 20), 1, cv2.LINE_AA)
        tiles.append(cv2.copyMakeBorder(tile, 2, 2, 2, 2, cv2.BORDER_CONSTANT, value=(180, 180, 180)))
    if not tiles:
        tiles = [np.full((VIEW_PX, w, 3), 255, np.uint8)]
    cols = min(4, len(tiles))
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    return cv2.imencode(".png", np.vstack(rows))[1].tobytes()


def _report(records: list[dict], pngs: dict[str, bytes], summary: str) -> Report:
    """The cards page: one card per mesh (``pngs``: model id -> its front / side / top strip)."""
    rep = Report("nocsforge assets: mesh audit")
    rep.text(f"{summary}. Views: front, side (from +x), top; NOCS axes x red, y green, z blue; grey: the tight "
             "NOCS box.")
    rep.gallery([Card(rec["model_id"], pngs.get(rec["model_id"]), _lines(rec), note=rec["source"],
                      flagged=bool(rec.get("skipped")), alt="front, side, top") for rec in records])
    return rep


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", help="a scene YAML with objects.folders, or a mesh folder")
    p.add_argument("--out", required=True, help="folder for contact_sheet.png, index.html, index.md, assets.json")
    p.add_argument("--cache", default=None, help="asset cache folder (default: the user's, as nocsforge generate)")
    p.add_argument("--categories", default=None,
                   help="category set: a built-in name (nocs, housecat6d, boxes) or a YAML file (default: the "
                        "scene's category_set; nocs for a folder)")


def run(args: argparse.Namespace) -> int:
    from nocsforge_core.errors import ConfigError

    try:
        audit(args.target, Path(args.out), args.cache, categories=args.categories)
    except (ConfigError, ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
