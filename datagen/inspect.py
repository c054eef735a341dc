"""``nocsforge inspect DIR``: validate every frame of a dataset and print statistics.

Checks per frame (each failure is reported with the frame and the numbers):
- all files of the frame exist and decode (colour, coord, depth, mask, meta, label);
- mask ids = meta instance ids; background 255; fewer than 20 distinct mask values;
- label boxes = mask boxes; label instance ids are meta ids with a category class id;
- NOCS: every labelled object pixel with depth, back-projected with the intrinsics and mapped
  through the inverse label pose, gives the stored NOCS value within 8-bit quantisation;
- model files exist; their extents match ``bbox.txt`` and the label's NOCS size.
- camera25 layout (CAMERA conventions, :mod:`nocsforge_core.camera25`): mug labels are SPD's
  body-centred ones and are mapped back through ``obj_models/mug_meta.pkl`` for the NOCS check;
  every mug's ``mug_meta`` entry must be the re-centring of its ``model.obj``.

Every file is read through :mod:`nocsforge_core.camera25`, the one definition of the format.
"""
from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from datagen.preflight import read_manifest
from nocsforge_core.camera25 import (CAMERA_Z_FLIP, MUG_CLASS_ID, MUG_SYNSET, camera_convention, decode_coord,
                                frame_done, frame_prefix, load_pickle, mask_bbox, model_dir, mug_recentre,
                                read_bbox_extents, read_color, read_depth_mm, read_label_dict, read_mask, read_meta,
                                read_obj_positions, undo_spd_mug)
from nocsforge_core.categories import NOCS, CategorySet
from nocsforge_core.category_set import dataset_category_set
from nocsforge_core.errors import ConfigError
from nocsforge_core.files import check_data_name, inside_dataset, to_jsonable

# A NOCS value is stored with 8 bits: rounding error <= 0.5/255; allow float slack on top.
NOCS_TOLERANCE = 0.5 / 255 + 1e-4


@dataclass
class InspectReport:
    frames: int = 0
    missing: int = 0
    failures: list[str] = field(default_factory=list)
    instances: Counter = field(default_factory=Counter)
    distractors: int = 0
    handle_visible: Counter = field(default_factory=Counter)
    visible_pixels: dict = field(default_factory=lambda: defaultdict(list))
    distance_m: dict = field(default_factory=lambda: defaultdict(list))
    diagonal_m: dict = field(default_factory=lambda: defaultdict(list))
    max_nocs_error: float = 0.0
    models_checked: int = 0
    categories: CategorySet = NOCS  # the dataset's set (its categories.yaml)

    @property
    def ok(self) -> bool:
        return not self.failures

    def text(self, max_failures: int = 20) -> str:
        lines = [f"frames: {self.frames} (missing in the plan: {self.missing}), category instances: "
                 f"{sum(self.instances.values())}, distractors: {self.distractors}, models checked: {self.models_checked}",
                 f"largest NOCS back-projection error: {self.max_nocs_error:.5f} (tolerance {NOCS_TOLERANCE:.5f})"]
        lines.append(f"{'category':<8} {'inst':>6} {'px med':>7} {'dist m':>12} {'diag m':>12}")
        for cls_id in sorted(self.instances):
            c = self.categories.by_id.get(cls_id)
            name = c.name if c is not None else f"id {cls_id}"
            px, dist, diag = self.visible_pixels[cls_id], self.distance_m[cls_id], self.diagonal_m[cls_id]
            lines.append(f"{name:<8} {self.instances[cls_id]:>6} {np.median(px):>7.0f} "
                         f"{np.min(dist):>5.2f}-{np.max(dist):<5.2f} {np.min(diag):>5.3f}-{np.max(diag):<5.3f}")
        for cls_id, part in sorted(self.categories.part_ids.items()):
            if self.instances.get(cls_id):
                name = self.categories.by_id[cls_id].name
                lines.append(f"{name} {part} visible: {self.handle_visible[1]} of {self.instances[cls_id]}")
        if self.failures:
            lines.append(f"FAILED: {len(self.failures)} problems")
            lines += [f"  - {f}" for f in self.failures[:max_failures]]
            if len(self.failures) > max_failures:
                lines.append(f"  ... and {len(self.failures) - max_failures} more")
        else:
            lines.append("all checks passed")
        return "\n".join(lines)


# With a depth-sensor model on the written depth, NOCS stays exact but the depth is noisy:
# the check becomes one of bias (the mean error vector, where zero-mean noise averages out
# and a wrong pose does not) and of a loose median (NOCS units).
SENSOR_BIAS_TOLERANCE, SENSOR_MEDIAN_TOLERANCE = 0.01, 0.05


def _read_labels(prefix: Path):
    """(label dict, meta lines) of a frame. Both label files are read and must agree: the SPD
    pickle is what the field's loaders read (through the data-only unpickler, so a crafted
    pickle is refused, never run), the JSON twin is what nocsforge's training reader reads.
    ValueError naming the file otherwise."""
    pkl, js = Path(f"{prefix}_label.pkl"), Path(f"{prefix}_label.json")
    for p in (pkl, js):
        if not p.is_file():
            raise ValueError(f"{p}: missing (a nocsforge frame has both _label.pkl and _label.json)")
    labels, twin = read_label_dict(pkl), read_label_dict(js)
    if to_jsonable(labels) != twin:
        keys = sorted(k for k in set(labels) | set(twin) if to_jsonable(labels.get(k)) != twin.get(k))
        raise ValueError(f"{js}: does not agree with {pkl.name} (keys {keys})")
    return labels, read_meta(Path(f"{prefix}_meta.txt"))


def check_frame(prefix: Path, K: np.ndarray, report: InspectReport, sensor_depth: bool = False,
                mug_meta: dict | None = None) -> None:
    """``mug_meta``: SPD's ``{model_id: [shift, scale]}`` when the mug labels are SPD's
    (camera25 layout), mapped back to the NOCS map's frame before the checks."""
    name = str(prefix)
    fail = report.failures.append
    images = {}
    for what, read in (("color", read_color), ("coord", read_color), ("depth", read_depth_mm), ("mask", read_mask)):
        try:
            images[what] = read(Path(f"{prefix}_{what}.png"))
        except ValueError as err:  # missing, not an image, or (depth) not a depth encoding
            fail(str(err))
            return
    coord, depth, mask = images["coord"], images["depth"], images["mask"]
    try:
        labels, meta = _read_labels(prefix)
    except (OSError, ValueError) as err:  # UnsafePickleError is a ValueError
        fail(f"{name}: label or meta unreadable: {err}")
        return
    meta_ids = {m.inst_id: m for m in meta}
    mask_ids = set(np.unique(mask).tolist()) - {255}
    if mask_ids != set(meta_ids):
        fail(f"{name}: mask ids {sorted(mask_ids)} != meta ids {sorted(meta_ids)}")
    if len(mask_ids) + 1 >= 20:
        fail(f"{name}: {len(mask_ids) + 1} distinct mask values (loaders need < 20)")
    report.distractors += sum(1 for m in meta if m.cls_id == 0)
    nocs = decode_coord(coord)
    for k, inst_id in enumerate(np.asarray(labels["instance_ids"]).tolist()):
        cls_id = int(labels["class_ids"][k])
        if inst_id not in meta_ids or meta_ids[inst_id].cls_id != cls_id or cls_id == 0:
            fail(f"{name}: label instance {inst_id} (class {cls_id}) does not match meta")
            continue
        m = mask == inst_id
        box = np.asarray(labels["bboxes"][k])
        if not m.any() or not np.array_equal(mask_bbox(m), box):
            fail(f"{name}: instance {inst_id} label box {box.tolist()} != mask box "
                 f"{mask_bbox(m).tolist() if m.any() else None}")
        R = np.asarray(labels["rotations"][k], dtype=np.float64)
        t = np.asarray(labels["translations"][k], dtype=np.float64)
        s = float(labels["scales"][k])
        if mug_meta is not None and cls_id == MUG_CLASS_ID:
            model_id = labels["model_list"][k]
            if model_id not in mug_meta:
                fail(f"{name}: mug {model_id} has no entry in obj_models/mug_meta.pkl")
                continue
            t, s = undo_spd_mug(R, t, s, *mug_meta[model_id][:2])
        if abs(np.linalg.det(R) - 1) > 1e-6 or np.abs(R.T @ R - np.eye(3)).max() > 1e-6:
            fail(f"{name}: instance {inst_id} rotation is not a rotation")
            continue
        rows, cols = np.nonzero(m & (depth > 0))
        if len(rows):
            z = depth[rows, cols].astype(np.float64) / 1000.0
            X = np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], axis=1)
            diff = (X - t) @ R / s - nocs[rows, cols]
            errs = np.abs(diff).max(axis=1)
            if sensor_depth:
                bias, med = float(np.abs(diff.mean(axis=0)).max()), float(np.median(errs))
                report.max_nocs_error = max(report.max_nocs_error, bias)
                if bias > SENSOR_BIAS_TOLERANCE or med > SENSOR_MEDIAN_TOLERANCE:
                    fail(f"{name}: instance {inst_id} NOCS back-projection bias {bias:.4f} / median {med:.4f} "
                         f"> {SENSOR_BIAS_TOLERANCE} / {SENSOR_MEDIAN_TOLERANCE} (sensor depth)")
            else:
                err = float(errs.max())
                report.max_nocs_error = max(report.max_nocs_error, err)
                if err > NOCS_TOLERANCE:
                    fail(f"{name}: instance {inst_id} NOCS back-projection error {err:.4f} > {NOCS_TOLERANCE:.4f}")
        report.instances[cls_id] += 1
        report.visible_pixels[cls_id].append(int(m.sum()))
        report.distance_m[cls_id].append(float(np.linalg.norm(t)))
        report.diagonal_m[cls_id].append(s)
        if cls_id in report.categories.part_ids:
            report.handle_visible[int(labels["handle_visibility"][k])] += 1


def check_models(root: Path, used: dict[tuple[str, str, str], np.ndarray], report: InspectReport,
                 mug_meta: dict | None = None) -> None:
    """Every used model exists; its extents match bbox.txt and the labels' NOCS size (with
    ``mug_meta``, camera25: a mug's label size is its re-centred box, and its entry must be
    the re-centring of its ``model.obj``)."""
    for (split, synset, model_id), sizes in sorted(used.items()):
        d = model_dir(root, split, synset, model_id)
        obj, bbox = d / "model.obj", d / "bbox.txt"
        try:  # never read (or "check") a model file that a symlink puts outside the dataset
            for p in (obj, bbox):
                inside_dataset(root, str(p.relative_to(root)), source=d, name=model_id)
        except ValueError as err:
            report.failures.append(str(err))
            continue
        if not obj.is_file() or not bbox.is_file():
            report.failures.append(f"{d}: model.obj or bbox.txt missing")
            continue
        try:
            mesh = trimesh.load(obj, force="mesh", process=False)
            ext_file = read_bbox_extents(bbox)
        except Exception as err:  # noqa: BLE001 - trimesh raises many types for a broken file
            report.failures.append(f"{d}: model.obj or bbox.txt unreadable ({type(err).__name__}: {err})")
            continue
        report.models_checked += 1
        if np.abs(mesh.extents - ext_file).max() > 2e-5:
            report.failures.append(f"{bbox}: extents {ext_file.round(5).tolist()} != model.obj extents "
                                   f"{np.round(mesh.extents, 5).tolist()}")
        expected = ext_file
        if mug_meta is not None and synset == MUG_SYNSET:
            want = mug_recentre(read_obj_positions(obj) * CAMERA_Z_FLIP, model_id)
            have = mug_meta.get(model_id)
            if have is None or not (np.allclose(have[0], want[0], atol=1e-9) and abs(have[1] - want[1]) < 1e-9):
                report.failures.append(f"{root / 'obj_models' / 'mug_meta.pkl'}: entry of {model_id} "
                                       f"{None if have is None else [np.round(have[0], 5).tolist(), round(have[1], 5)]} "
                                       f"!= its model.obj's re-centring {[np.round(want[0], 5).tolist(), round(want[1], 5)]}")
            expected = want[2]  # SPD's size of a mug: its re-centred box
        for size in sizes:
            if np.abs(np.asarray(size) - expected).max() > 2e-5:
                report.failures.append(f"{d}: label size {np.round(size, 5).tolist()} != "
                                       f"{'bbox.txt extents' if expected is ext_file else 're-centred mug box'} "
                                       f"{np.round(expected, 5).tolist()}")
                break


def _plain_model_names(meta_path: Path, root: Path, lines, report: InspectReport) -> bool:
    """Whether every synset and model id of a ``_meta.txt`` is a plain name inside the dataset
    (they become ``obj_models/<split>/<synset>/<id>/`` paths); a failure naming the file and
    the id otherwise."""
    try:
        for m in lines:
            check_data_name(m.synset, source=meta_path, what="synset", root=root)
            check_data_name(m.model_id, source=meta_path, root=root)
    except ValueError as err:
        report.failures.append(str(err))
        return False
    return True


def inspect_dataset(root: Path) -> InspectReport:
    root = Path(root)
    report = InspectReport()
    mpath = root / "manifest.json"
    if not mpath.is_file():
        report.failures.append(f"{mpath}: missing (not a nocsforge dataset?)")
        return report
    try:
        manifest = read_manifest(mpath)
        k = manifest["intrinsics"]
        K = np.array([[float(k["fx"]), 0, float(k["cx"])], [0, float(k["fy"]), float(k["cy"])], [0, 0, 1.0]])
        splits = {s: int(info["frames_requested"]) for s, info in manifest["splits"].items()}
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        report.failures.append(f"{mpath}: not a nocsforge manifest ({type(err).__name__}: {err})")
        return report
    try:
        report.categories = dataset_category_set(root)
    except ConfigError as err:
        report.failures.append(str(err))
        return report
    used: dict[tuple[str, str, str], list] = defaultdict(list)
    layout = manifest.get("layout", "nocsforge")
    mug_meta = None
    if camera_convention(root, layout):
        try:
            mug_meta = load_pickle(root / "obj_models" / "mug_meta.pkl")
        except (OSError, ValueError) as err:
            report.failures.append(f"{root / 'obj_models' / 'mug_meta.pkl'}: unreadable ({err}); the camera25 "
                                   f"layout's mug labels need it")
            return report
    sensor_depth = bool(manifest.get("scene", {}).get("output", {}).get("depth_sensor"))
    for split, n_requested in splits.items():
        for i in range(n_requested):
            if not frame_done(root, split, i, layout):
                report.missing += 1
                continue
            prefix = frame_prefix(root, split, i, layout)
            report.frames += 1
            n_fail = len(report.failures)
            try:
                check_frame(prefix, K, report, sensor_depth, mug_meta)
                if len(report.failures) == n_fail:
                    labels, lines = _read_labels(prefix)
                    if not _plain_model_names(Path(f"{prefix}_meta.txt"), root, lines, report):
                        continue
                    meta = {m.inst_id: m for m in lines}
                    for k_, inst_id in enumerate(np.asarray(labels["instance_ids"]).tolist()):
                        used[(split, meta[inst_id].synset, meta[inst_id].model_id)].append(labels["size"][k_])
                    for m in meta.values():
                        used.setdefault((split, m.synset, m.model_id), [])
            except (KeyError, IndexError, TypeError, ValueError) as err:  # a label dict of the wrong shape
                report.failures.append(f"{prefix}_label.pkl: malformed label ({type(err).__name__}: {err})")
    check_models(root, used, report, mug_meta)
    skipped = manifest.get("skipped") if isinstance(manifest.get("skipped"), dict) else {}
    if report.missing and sum(skipped.values()) < report.missing:
        report.failures.append(f"{report.missing} frames of the plan are missing but the manifest counts only "
                               f"{sum(skipped.values())} skips (an unfinished run? rerun the same command)")
    return report
