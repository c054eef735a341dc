"""A tiny BOP dataset written from fixture frames (:mod:`nocsforge_testing.synthetic_data`), in the
format's exact naming and units (bop_toolkit ``docs/bop_datasets_format.md``): 6-digit scene and
image names, ``mask_visib/%06d_%06d.png``, models and translations in mm, depth PNG x
``depth_scale`` = mm, ``models_info.json`` with diameters and symmetries.

Each object's BOP model is its fixture polytope in the BOP convention (NOCS +y -> model +z),
scaled to its metric size, moved so the model origin is off the box centre by ``offset_mm``,
and written in ``unit`` ("mm" or "cm" file coordinates); its BOP pose is derived by hand from the
fixture's exact NOCS pose, so a reader that converts BOP poses back must find the fixture's.
Hand-written, sharing no code with the reader it checks.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial.distance import pdist

from nocsforge_testing.synthetic_data import FixtureFrame

Q = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # NOCS axes -> BOP model axes: y -> z
CATEGORY = {1: "bottle", 2: "bowl", 3: "camera", 4: "can", 5: "laptop", 6: "mug"}


def tilt_table(fr: FixtureFrame, normal=(0.0, -0.8, -0.6), point=(0.0, 0.25, 1.2), far: float = 4.0) -> FixtureFrame:
    """The frame's fronto-parallel background replaced by a table plane seen from above
    (``normal`` . X = ``normal`` . ``point``, camera frame, metres; ``far`` where the ray misses
    it), so the compositor finds a support plane; object pixels behind the table become table."""
    K = fr.K
    H, W = fr.mask.shape
    v, u = np.mgrid[0:H, 0:W]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    n = np.asarray(normal, float)
    with np.errstate(divide="ignore"):
        z = (n @ np.asarray(point, float)) / (d @ n)
    z = np.where((z > 0) & (z < far), z, far)
    front = (fr.mask != 255) & (fr.depth_m < z)
    fr.mask = np.where(front, fr.mask, 255).astype(np.uint8)
    fr.depth_m = np.where(front, fr.depth_m, z)
    fr.pixels = {i: int((fr.mask == i).sum()) for i in fr.pixels}
    return fr


def _rot_z180() -> np.ndarray:
    return np.diag([-1.0, -1.0, 1.0])


def write_bop_dataset(root: Path, frames: list[FixtureFrame], split: str = "test", scene_id: int = 1,
                      unit: str = "mm", offset_mm=(30.0, -20.0, 15.0), depth_scale: float = 0.1,
                      axes: dict[str, tuple[str, str]] | None = None, write_map: bool = True,
                      targets: list[tuple[int, int]] | None = None) -> dict[str, int]:
    """Write ``root/models`` and ``root/{split}/{scene_id:06d}``; returns model_id -> obj_id.
    axes: model_id -> (up, front) written in the category map (default ``auto``, except the
    camera: ("+z", "+y"), the fixture's NOCS frame in BOP axes)."""
    root = Path(root)
    per_mm = {"mm": 1.0, "cm": 0.1}[unit]
    off = np.asarray(offset_mm, float)
    objs = {}
    for fr in frames:
        for o in fr.objects:
            objs.setdefault(o.model_id, o)
    obj_ids = {m: k + 1 for k, m in enumerate(sorted(objs))}
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    info = {}
    for m, o in objs.items():
        mesh = o.mesh()
        v_mm = (o.s * 1000.0 * mesh.vertices) @ Q.T + off
        trimesh.Trimesh(v_mm * per_mm, mesh.faces, process=False).export(models / f"obj_{obj_ids[m]:06d}.ply")
        lo, hi = v_mm.min(0), v_mm.max(0)
        entry = {"diameter": float(pdist(v_mm).max()), "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
                 "size_x": hi[0] - lo[0], "size_y": hi[1] - lo[1], "size_z": hi[2] - lo[2]}
        if o.cls_id in (1, 2, 4):  # a solid of revolution stand-in: continuous about model z
            entry["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": off.tolist()}]
        if o.shape == "box":  # half turn about model z through the box centre
            T = np.eye(4)
            T[:3, :3] = _rot_z180()
            T[:3, 3] = off - _rot_z180() @ off
            entry["symmetries_discrete"] = [T.ravel().tolist()]
        info[str(obj_ids[m])] = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in entry.items()}
    (models / "models_info.json").write_text(json.dumps(info, indent=2))
    sdir = root / split / f"{scene_id:06d}"
    for sub in ("rgb", "depth", "mask_visib"):
        (sdir / sub).mkdir(parents=True, exist_ok=True)
    cams, gts, gt_info = {}, {}, {}
    for im, fr in enumerate(frames):
        cv2.imwrite(str(sdir / "rgb" / f"{im:06d}.png"), fr.rgb[:, :, ::-1])
        depth = np.round(fr.depth_m * 1000.0 / depth_scale).astype(np.uint16)
        cv2.imwrite(str(sdir / "depth" / f"{im:06d}.png"), depth)
        cams[str(im)] = {"cam_K": fr.K.ravel().tolist(), "depth_scale": depth_scale}
        rows, infos = [], []
        for k, o in enumerate(fr.objects):
            R_m2c = o.R @ Q.T
            t_m2c = 1000.0 * o.t - R_m2c @ off
            rows.append({"cam_R_m2c": R_m2c.ravel().tolist(), "cam_t_m2c": t_m2c.tolist(), "obj_id": obj_ids[o.model_id]})
            vis = fr.mask == o.inst_id
            cv2.imwrite(str(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png"), vis.astype(np.uint8) * 255)
            ys, xs = np.nonzero(vis)
            box = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)] if len(xs) else [-1] * 4
            infos.append({"bbox_obj": box, "bbox_visib": box, "px_count_all": int(vis.sum()),
                          "px_count_valid": int((vis & (depth > 0)).sum()), "px_count_visib": int(vis.sum()),
                          "visib_fract": 1.0 if vis.any() else 0.0})
        gts[str(im)], gt_info[str(im)] = rows, infos
    (sdir / "scene_camera.json").write_text(json.dumps(cams))
    (sdir / "scene_gt.json").write_text(json.dumps(gts))
    (sdir / "scene_gt_info.json").write_text(json.dumps(gt_info))
    if targets is not None:
        (root / "test_targets_bop19.json").write_text(json.dumps(
            [{"im_id": im, "inst_count": 1, "obj_id": 1, "scene_id": s} for s, im in targets]))
    if write_map:
        axes = axes or {}
        lines = ["dataset: fixture", f"model_unit: {'auto' if unit == 'cm' else 'mm'}", "objects:"]
        for m, o in sorted(objs.items(), key=lambda kv: obj_ids[kv[0]]):
            cat = CATEGORY.get(o.cls_id, "distractor")
            up, front = axes.get(m, ("+z", "+y") if cat in ("camera", "laptop") else ("auto", "auto"))
            hv = "" if o.handle_visible else ", handle_visible: false"
            lines.append(f"  {obj_ids[m]}: {{category: {cat}, name: {m}, up: '{up}', front: '{front}'{hv}}}")
        (root / "nocsforge_bop.yaml").write_text("\n".join(lines) + "\n")
    return obj_ids
