"""Writing frames in the CAMERA25 layout that the field's loaders read.

``FRAMES/{train,val}/%05d/%04d_{color,coord,depth,mask}.png``, ``_meta.txt``, SPD-style
``_label.pkl`` and its ``_label.json`` twin (``FRAMES``: ``DIR``, or ``DIR/CAMERA`` with
``--layout camera25``); ``DIR/obj_models/{split}/<synset>/<model_id>/`` ``model.obj`` +
``bbox.txt``; camera25 adds ``DIR/obj_models/mug_meta.pkl``, ``DIR/Real/train/mug_handle.pkl``
and the list files SPD / HS-Pose read (:func:`write_camera25_extras`). The encodings and both
layouts' conventions are :mod:`nocsforge_core.camera25`.

Every file is written to a temporary name and renamed, so no half-written file is ever
visible; ``_meta.txt`` is renamed last and marks a finished frame (resume skips it).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from datagen.assets.base import ObjectModel
from datagen.compose import Frame
from nocsforge_core.camera25 import (CAMERA_Z_FLIP, MUG_SYNSET, SPLITS, MetaLine, camera_obj_positions,
                                composed_depth_path, encode_coord, format_bbox_txt, format_camera_obj, format_meta,
                                frame_done, frame_prefix, label_files, make_label, model_dir, mug_recentre,
                                portable_pickle, read_meta, read_obj_positions, spd_label)
from nocsforge_core.categories import NOCS, CategorySet
from nocsforge_core.files import atomic_write_bytes, atomic_write_text

LAYOUTS = ("nocsforge", "camera25")


def label_dict(frame: Frame) -> dict:
    """SPD-style ground truth of the category instances (distractors excluded)."""
    inst = [i for i in frame.instances if i.cls_id > 0]
    return make_label(
        class_ids=[i.cls_id for i in inst], instance_ids=[i.inst_id for i in inst],
        model_list=[i.model_id for i in inst], bboxes=[i.bbox for i in inst], rotations=[i.R for i in inst],
        translations=[i.t for i in inst], scales=[i.s for i in inst], size=[i.nocs_extents for i in inst],
        handle_visibility=[int(i.handle_visible) for i in inst])


def png_params(level: int) -> list[int]:
    """OpenCV PNG settings: zlib ``level`` and the SUB row filter where OpenCV offers the
    choice. Its default tries every filter on every row (libpng's adaptive heuristic), which
    costs 2-9x more encoding time on these images for files within a few % of the size; PNG is
    lossless, so the decoded arrays are the same whatever the filter."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    return params


def coord_image(nocs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """:func:`nocsforge_core.camera25.encode_coord` computed on the valid pixels only (objects
    cover a small part of a frame): the same uint8 image, ~10x faster on a typical frame."""
    out = np.zeros(nocs.shape, dtype=np.uint8)
    rows, cols = np.nonzero(valid)
    if rows.size:
        out[rows, cols] = encode_coord(nocs[rows, cols][None], np.ones((1, rows.size), bool))[0]
    return out


def encode_exr(channels: dict[str, np.ndarray]) -> bytes:
    """float32 EXR bytes of named (H, W) channels (OpenEXR 3.x API, ZIP compression)."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    fd, tmp = tempfile.mkstemp(suffix=".exr")
    os.close(fd)
    try:
        with OpenEXR.File(header, {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}) as f:
            f.write(tmp)
        return Path(tmp).read_bytes()
    finally:
        os.unlink(tmp)


def write_frame(root: Path, frame: Frame, png_compression: int = 3, layout: str = "nocsforge",
                float_maps: bool = False, mug_meta: dict | None = None) -> dict:
    """Write one frame; returns timings in ms (``encode``, ``write``).

    layout ``nocsforge``: ``_depth.png`` holds the composed depth. ``camera25``: as the
    original release, frames under ``CAMERA/``, ``_depth.png`` holds the objects' depth alone
    and the composed depth goes to ``camera_full_depths/{split}/%05d/%04d_composed.png``;
    labels typed as SPD's and mugs re-labelled with ``mug_meta`` (model id -> the
    :func:`model_mug_meta` of each mug model the frame shows).
    float_maps: also ``_depth.exr`` (composed depth, metres, channel Z) and ``_coord.exr``
    (NOCS, channels R G B = x y z, 0 outside objects), float32.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    t0 = time.perf_counter()
    params = png_params(png_compression)
    coord = coord_image(frame.nocs, frame.nocs_valid)
    depth_png = frame.depth_mm if layout == "nocsforge" else frame.object_depth_mm
    blobs = {
        "color.png": cv2.imencode(".png", frame.rgb[:, :, ::-1], params)[1].tobytes(),
        "coord.png": cv2.imencode(".png", coord[:, :, ::-1], params)[1].tobytes(),
        "depth.png": cv2.imencode(".png", depth_png, params)[1].tobytes(),
        "mask.png": cv2.imencode(".png", frame.mask, params)[1].tobytes(),
    }
    extra = {}
    if layout == "camera25":
        extra[composed_depth_path(root, frame.split, frame.index)] = cv2.imencode(".png", frame.depth_mm, params)[1].tobytes()
    if float_maps:
        blobs["depth.exr"] = encode_exr({"Z": frame.depth_mm.astype(np.float32) / 1000.0})
        nocs = np.where(frame.nocs_valid[:, :, None], frame.nocs, 0.0)
        blobs["coord.exr"] = encode_exr({"R": nocs[:, :, 0], "G": nocs[:, :, 1], "B": nocs[:, :, 2]})
    if layout == "camera25":
        blobs.update(label_files(spd_label(label_dict(frame), mug_meta or {}), portable=True))
    else:
        blobs.update(label_files(label_dict(frame)))
    meta = format_meta([MetaLine(i.inst_id, i.cls_id, i.model_id, i.synset) for i in frame.instances])
    t1 = time.perf_counter()
    prefix = frame_prefix(root, frame.split, frame.index, layout)
    for path, data in extra.items():
        atomic_write_bytes(path, data)
    for name, data in blobs.items():
        atomic_write_bytes(Path(f"{prefix}_{name}"), data)
    atomic_write_text(Path(f"{prefix}_meta.txt"), meta)  # last: marks the frame finished
    t2 = time.perf_counter()
    return {"encode": 1e3 * (t1 - t0), "write": 1e3 * (t2 - t1)}


def write_model(root: Path, split: str, model: ObjectModel, obj_text: str | None = None,
                layout: str = "nocsforge") -> bool:
    """Write ``model.obj`` and ``bbox.txt`` (max corner row, min corner row) once; returns
    True when written now. Concurrent writers race harmlessly: same bytes.
    layout ``nocsforge``: the mesh's OBJ export in the NOCS frame (``obj_text``: that export
    made ahead, the asset cache keeps it; exporting costs ~30 ms a model, else exported here).
    ``camera25``: positions and faces only, z-mirrored as the CAMERA release
    (:func:`nocsforge_core.camera25.format_camera_obj`); bbox.txt in the file's frame."""
    d = model_dir(root, split, model.synset, model.model_id)
    if (d / "bbox.txt").is_file():
        return False
    if layout == "camera25":
        atomic_write_text(d / "model.obj", format_camera_obj(model.mesh.vertices, model.mesh.faces))
        pos = camera_obj_positions(model.mesh.vertices)
        atomic_write_text(d / "bbox.txt", format_bbox_txt(pos.min(axis=0), pos.max(axis=0)))
        return True
    obj = obj_text
    if obj is None:
        obj = model.mesh.export(file_type="obj", include_normals=False, include_texture=False)
        if isinstance(obj, bytes):
            obj = obj.decode()
    atomic_write_text(d / "model.obj", obj)
    lo, hi = model.mesh.bounds
    atomic_write_text(d / "bbox.txt", format_bbox_txt(lo, hi))
    return True


def model_mug_meta(model: ObjectModel) -> tuple[np.ndarray, float, np.ndarray]:
    """SPD's (shift, scale, size) of a mug model (:func:`nocsforge_core.camera25.mug_recentre`),
    from the positions its camera25 ``model.obj`` holds, so :func:`write_camera25_extras`
    reading the file back finds the same numbers."""
    return mug_recentre(camera_obj_positions(model.mesh.vertices) * CAMERA_Z_FLIP, model.model_id)


def write_camera25_extras(root: Path, n_frames: dict[str, int], categories: CategorySet = NOCS) -> None:
    """The camera25 files that hold more than one frame, so that SPD's preprocessing and the
    HS-Pose / GPV-Pose loaders run unchanged on ``root`` (rewritten from the files on disk at
    the end of every run, so a resumed run counts every frame and mug):

    - ``obj_models/mug_meta.pkl``: SPD's ``{model_id: [shift (3,), scale]}`` of every mug
      model written, both splits (:func:`nocsforge_core.camera25.mug_recentre`);
    - ``obj_models/{train,val}/<synset>/`` of all six categories, empty where no model of it
      was drawn (SPD's ``shape_data.py`` lists each of them);
    - ``CAMERA/{train,val}_list.txt``: ``split/%05d/%04d`` of the finished frames of the first
      ``n_frames[split]`` with at least one labelled instance, as SPD's ``pose_data.py``
      writes them (its val labels need the NOCS results files; nocsforge's labels are already
      SPD's, so the list is what it would add);
    - ``Real/train/mug_handle.pkl``: an empty dict (HS-Pose / GPV-Pose open it even to train
      on CAMERA alone and read it only for REAL mugs), and an empty ``Real/test/`` (SPD's
      ``create_img_list`` lists both Real folders). An existing mug_handle.pkl is kept.

    Pickles for numpy 1.x and 2.x (:func:`nocsforge_core.camera25.portable_pickle`)."""
    root = Path(root)
    meta = {}
    for split in SPLITS:
        for cat in categories.categories:  # SPD's loaders list a folder per category's synset
            (root / "obj_models" / split / cat.file_synset).mkdir(parents=True, exist_ok=True)
        mugs = root / "obj_models" / split / MUG_SYNSET
        found = sorted(p for p in mugs.iterdir() if (p / "model.obj").is_file()) if mugs.is_dir() else []
        for d in found:
            shift, scale, _ = mug_recentre(read_obj_positions(d / "model.obj") * CAMERA_Z_FLIP, d.name)
            meta[d.name] = [shift, float(scale)]
    atomic_write_bytes(root / "obj_models" / "mug_meta.pkl", portable_pickle(dict(sorted(meta.items()))))
    for split in SPLITS:
        lines = []
        for i in range(n_frames.get(split, 0)):
            prefix = frame_prefix(root, split, i, "camera25")
            # the label holds the meta's category lines (cls_id > 0): read the small text file
            if frame_done(root, split, i, "camera25") and any(m.cls_id > 0 for m in read_meta(Path(f"{prefix}_meta.txt"))):
                lines.append(f"{split}/{prefix.parent.name}/{prefix.name}\n")
        atomic_write_text(root / "CAMERA" / f"{split}_list.txt", "".join(lines))
    handle = root / "Real" / "train" / "mug_handle.pkl"
    if not handle.is_file():
        atomic_write_bytes(handle, portable_pickle({}))
    (root / "Real" / "test").mkdir(parents=True, exist_ok=True)
