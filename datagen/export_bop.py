"""``nocsforge export --format bop SRC OUT``: a dataset (any layout nocsforge reads) written in the
BOP-scenewise format (bop_toolkit ``docs/bop_datasets_format.md``), so that bop_toolkit and
BlenderProc users can use it, and read back by the ``bop`` layout to the same instances.

Written (``OUT``):
- ``models/obj_%06d.ply`` (binary PLY, mm, with vertex normals) and ``models/models_info.json``
  (``diameter``, ``min_*`` / ``size_*``, and ``symmetries_continuous`` about model z for the
  categories symmetric about NOCS y: bottle, bowl, can). BOP models are instances of a fixed
  metric size while a nocsforge instance has its own scale, so each (model, scale) pair is one
  BOP object. Model frame: BOP's convention, z up (NOCS +y), origin at the box centre, front
  (NOCS -z) along +y.
- ``<split>/%06d/`` scenes of up to 1000 images: ``rgb/%06d.png``, ``depth/%06d.png`` (uint16 mm,
  ``depth_scale`` 1), ``mask_visib/`` and ``mask/`` (the full silhouette, rasterised from the
  model) ``%06d_%06d.png``, ``scene_camera.json``, ``scene_gt.json`` (``cam_R_m2c``, ``cam_t_m2c``
  mm; plus a ``nocsforge`` entry with the instance id and handle visibility, which other tools
  ignore), ``scene_gt_info.json``; for a split named ``test*``, ``test_targets_bop19.json``
  (instances at least 10 % visible, as BOP's).
- ``camera.json`` (the first frame's), ``nocsforge_bop.yaml`` (the category map: each object's
  category and its axes, ``up: +z``, ``front: +y``), ``nocsforge_export.json`` (what was written).

Only category instances are written as annotations: a nocsforge frame has no pose for its
distractors (their pixels stay in the images, with no mask). The pose: with ``Q`` taking NOCS
axes to the model's (``y -> z``) and the model ``1000 s Q X_nocs`` mm, ``R_m2c = R Q^T``,
``t_m2c = 1000 t``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core.camera25 import mask_bbox
from nocsforge_core.categories import BY_ID, is_symmetric
from nocsforge_core.files import atomic_write_bytes, atomic_write_text, lock_output, refuse_foreign_outputs
from nocsforge_readers import open_dataset
from nocsforge_readers.bop_format import MAP_NAME
from nocsforge_readers.bop_models import diameter

Q = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # NOCS axes -> BOP model axes
IMAGES_PER_SCENE = 1000  # as BlenderProc's write_bop
MARKER = "nocsforge_export.json"
MIN_VISIB_TARGET = 0.1  # BOP'19 test targets: instances at least 10 % visible


def _png(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"{path}: could not encode the image")
    atomic_write_bytes(path, buf.tobytes())


def silhouette(vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool full silhouette of a mesh (camera frame, metres): every triangle in front of
    the camera projected and filled (OpenCV rasterisation, pixel centres at integers)."""
    mask = np.zeros(shape, np.uint8)
    tri = vertices_cam[faces]
    front = (tri[:, :, 2] > 1e-6).all(1)
    uv = tri[front] @ K.T
    uv = uv[:, :, :2] / uv[:, :, 2:3]
    pts = np.round(uv * 16).astype(np.int64)  # 4 bits of sub-pixel precision (cv2 shift=4)
    lim = 1 << 26
    pts = np.clip(pts, -lim, lim).astype(np.int32)
    for p in pts:  # one convex polygon each: fillPoly of many would XOR their overlaps
        cv2.fillConvexPoly(mask, p, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _xywh(m: np.ndarray) -> list[int]:
    b = mask_bbox(m)
    return [-1, -1, -1, -1] if b is None else [int(b[1]), int(b[0]), int(b[3] - b[1]), int(b[2] - b[0])]


class _Objects:
    """BOP objects by (source model, scale), numbered from 1 in order of first sight."""

    def __init__(self):
        self.ids: dict[tuple[str, float], int] = {}
        self.rows: list[dict] = []

    def get(self, index, model_id: str, s: float, cls_id: int) -> tuple[int, dict]:
        key = (model_id, float(s))
        if key not in self.ids:
            mesh = index.model_mesh(model_id)
            v_mm = (1000.0 * float(s) * np.asarray(mesh.vertices)) @ Q.T
            self.ids[key] = len(self.rows) + 1
            self.rows.append({"model_id": model_id, "s": float(s), "cls_id": int(cls_id), "vertices": v_mm,
                              "faces": np.asarray(mesh.faces), "nocs_vertices": np.asarray(mesh.vertices)})
        k = self.ids[key]
        return k, self.rows[k - 1]


def _write_models(out: Path, objects: _Objects) -> None:
    import trimesh

    info = {}
    for k, row in enumerate(objects.rows, 1):
        mesh = trimesh.Trimesh(row["vertices"], row["faces"], process=False)
        data = mesh.export(file_type="ply", encoding="binary", vertex_normal=True)
        atomic_write_bytes(out / "models" / f"obj_{k:06d}.ply", data)
        lo, hi = row["vertices"].min(0), row["vertices"].max(0)
        entry = {"diameter": diameter(row["vertices"]),
                 "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
                 "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2])}
        if is_symmetric(row["cls_id"]):  # bottle, bowl, can: about NOCS y = model z, through the box centre
            entry["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
        info[str(k)] = entry
    atomic_write_text(out / "models" / "models_info.json", json.dumps(info, indent=2))
    lines = ["# written by nocsforge export --format bop: the category of every exported object; its model",
             "# is in BOP axes (z = NOCS up, +y = NOCS front), so up / front are given, not found",
             "dataset: nocsforge-export", "models: models", "model_unit: mm", "targets: all", "objects:"]
    for k, row in enumerate(objects.rows, 1):
        name = json.dumps(f"{row['model_id']} s={row['s']:.6g}")
        lines.append(f"  {k}: {{category: {BY_ID[row['cls_id']].name}, name: {name}, up: '+z', front: '+y'}}")
    atomic_write_text(out / MAP_NAME, "\n".join(lines) + "\n")


def export_bop(src: Path, out: Path, *, layout: str = "auto", splits: list[str] | None = None,
               max_frames: int | None = None, log=print) -> dict:
    """Write ``src`` (its ``splits``; default every split of its manifest) as a BOP dataset in
    ``out``; returns the summary written to ``nocsforge_export.json``."""
    src, out = Path(src), Path(out)
    if splits is None:
        man = src / "manifest.json"
        if not man.is_file():
            raise ValueError(f"{src}: no manifest.json to list the splits; pass --split (e.g. --split test)")
        splits = sorted(json.loads(man.read_text()).get("splits", {}))
    indexes = {sp: open_dataset(src, layout, sp, max_frames=max_frames) for sp in splits}
    out.mkdir(parents=True, exist_ok=True)
    names = ["models", "camera.json", MAP_NAME, MARKER, "test_targets_bop19.json", *splits]
    refuse_foreign_outputs(out, names, MARKER, {"format": "nocsforge-bop-export"}, "nocsforge export")
    lock = lock_output(out, log=log)
    try:
        return _export(src, out, indexes, log)
    finally:
        lock.release()


def _export(src: Path, out: Path, indexes: dict, log) -> dict:
    t0 = time.perf_counter()
    objects = _Objects()
    camera, targets, counts = None, [], {}
    for sp, index in indexes.items():
        n_inst = 0
        scenes: dict[int, dict] = {}
        for i in range(len(index)):
            rec = index.read(i)
            scene, im = divmod(i, IMAGES_PER_SCENE)
            sdir = out / sp / f"{scene:06d}"
            sc = scenes.setdefault(scene, {"camera": {}, "gt": {}, "info": {}})
            H, W = rec.mask.shape
            if camera is None:
                K = rec.K
                camera = {"cx": K[0, 2], "cy": K[1, 2], "depth_scale": 1.0, "fx": K[0, 0], "fy": K[1, 1],
                          "height": H, "width": W}
            _png(sdir / "rgb" / f"{im:06d}.png", np.ascontiguousarray(rec.rgb[:, :, ::-1]))
            depth_mm = np.clip(np.round(rec.depth_m.astype(np.float64) * 1000.0), 0, 65535).astype(np.uint16)
            _png(sdir / "depth" / f"{im:06d}.png", depth_mm)
            sc["camera"][str(im)] = {"cam_K": np.asarray(rec.K, float).ravel().tolist(), "depth_scale": 1.0}
            gts, infos = [], []
            for k, lab in enumerate(sorted(rec.instances, key=lambda lab: lab.inst_id)):
                obj_id, row = objects.get(index, lab.model_id, lab.s, lab.cls_id)
                R = np.asarray(lab.R, np.float64)
                gts.append({"cam_R_m2c": (R @ Q.T).ravel().tolist(), "cam_t_m2c": (1000.0 * np.asarray(lab.t, float)).tolist(),
                            "obj_id": obj_id, "nocsforge": {"inst_id": int(lab.inst_id),
                                                            "handle_visible": bool(lab.handle_visible)}})
                visib = rec.mask == lab.inst_id
                full = silhouette(float(lab.s) * row["nocs_vertices"] @ R.T + np.asarray(lab.t, float), row["faces"],
                                  np.asarray(rec.K, float), (H, W)) | visib
                _png(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png", visib.astype(np.uint8) * 255)
                _png(sdir / "mask" / f"{im:06d}_{k:06d}.png", full.astype(np.uint8) * 255)
                n_all, n_vis = int(full.sum()), int(visib.sum())
                fract = n_vis / n_all if n_all else 0.0
                infos.append({"bbox_obj": _xywh(full), "bbox_visib": _xywh(visib), "px_count_all": n_all,
                              "px_count_valid": int((full & (depth_mm > 0)).sum()), "px_count_visib": n_vis,
                              "visib_fract": fract})
                if sp.startswith("test") and fract >= MIN_VISIB_TARGET:
                    targets.append({"im_id": im, "obj_id": obj_id, "inst_count": 1, "scene_id": scene})
                n_inst += 1
            sc["gt"][str(im)], sc["info"][str(im)] = gts, infos
        for scene, sc in scenes.items():
            sdir = out / sp / f"{scene:06d}"
            atomic_write_text(sdir / "scene_camera.json", json.dumps(sc["camera"], indent=2))
            atomic_write_text(sdir / "scene_gt.json", json.dumps(sc["gt"], indent=2))
            atomic_write_text(sdir / "scene_gt_info.json", json.dumps(sc["info"], indent=2))
        counts[sp] = {"frames": len(index), "instances": n_inst, "scenes": len(scenes), "missing": len(index.missing)}
        log(f"export: {sp}: {len(index)} frames, {n_inst} instances in {len(scenes)} scene(s)")
    _write_models(out, objects)
    if camera is not None:
        atomic_write_text(out / "camera.json", json.dumps(camera, indent=2))
    if targets:
        merged: dict[tuple, dict] = {}
        for t in targets:  # BOP lists one entry per (scene, image, object) with its count
            key = (t["scene_id"], t["im_id"], t["obj_id"])
            merged.setdefault(key, {**t, "inst_count": 0})["inst_count"] += 1
        atomic_write_text(out / "test_targets_bop19.json", json.dumps(list(merged.values()), indent=1))
    summary = {"format": "nocsforge-bop-export", "version": 1, "source": str(src), "splits": counts,
               "objects": len(objects.rows), "seconds": round(time.perf_counter() - t0, 3)}
    atomic_write_text(out / MARKER, json.dumps(summary, indent=2))
    log(f"export: {len(objects.rows)} BOP objects in {out / 'models'}; read it back with layout 'bop'")
    return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``nocsforge export``."""
    parser.add_argument("src", type=Path, help="the dataset to export (any layout nocsforge reads)")
    parser.add_argument("out", type=Path, help="the BOP dataset folder to write")
    parser.add_argument("--format", required=True, choices=["bop"], help="output format")
    parser.add_argument("--layout", default="auto", choices=["auto", "nocsforge", "camera25", "real275", "bop"])
    parser.add_argument("--split", action="append", default=None,
                        help="a split to export (repeatable; default: every split of the manifest)")
    parser.add_argument("--max-frames", type=int, default=None, help="at most this many frames per split")


def run(args: argparse.Namespace) -> int:
    """Run ``nocsforge export``; 0 on success, 2 on bad input (one line)."""
    try:
        export_bop(args.src, args.out, layout=args.layout, splits=args.split, max_frames=args.max_frames)
    except (FileNotFoundError, ValueError, KeyError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"nocsforge export: error: {msg}", file=sys.stderr)
        return 2
    return 0
