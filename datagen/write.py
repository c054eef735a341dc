"""Writing frames in the CAMERA25 layout that the field's loaders read.

``DIR/{train,val}/%05d/%04d_{color,coord,depth,mask}.png``, ``_meta.txt``, SPD-style
``_label.pkl`` and its ``_label.json`` twin; ``DIR/obj_models/{split}/<synset>/<model_id>/``
``model.obj`` + ``bbox.txt``; the encodings are :mod:`nocsforge_core.camera25`.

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
from nocsforge_core.camera25 import (MetaLine, composed_depth_path, encode_coord, format_bbox_txt, format_meta,
                                frame_prefix, label_files, make_label, model_dir)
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
                float_maps: bool = False) -> dict:
    """Write one frame; returns timings in ms (``encode``, ``write``).

    layout ``nocsforge``: ``_depth.png`` holds the composed depth. ``camera25``: as the
    original release, ``_depth.png`` holds the objects' depth alone and the composed depth
    goes to ``camera_full_depths/{split}/%05d/%04d_composed.png``.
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
    blobs.update(label_files(label_dict(frame)))
    meta = format_meta([MetaLine(i.inst_id, i.cls_id, i.model_id, i.synset) for i in frame.instances])
    t1 = time.perf_counter()
    prefix = frame_prefix(root, frame.split, frame.index)
    for path, data in extra.items():
        atomic_write_bytes(path, data)
    for name, data in blobs.items():
        atomic_write_bytes(Path(f"{prefix}_{name}"), data)
    atomic_write_text(Path(f"{prefix}_meta.txt"), meta)  # last: marks the frame finished
    t2 = time.perf_counter()
    return {"encode": 1e3 * (t1 - t0), "write": 1e3 * (t2 - t1)}


def write_model(root: Path, split: str, model: ObjectModel, obj_text: str | None = None) -> bool:
    """Write ``model.obj`` (NOCS frame) and ``bbox.txt`` (max corner row, min corner row)
    once; returns True when written now. Concurrent writers race harmlessly: same bytes.
    ``obj_text``: the mesh's OBJ export made ahead (the asset cache keeps it; exporting
    costs ~30 ms a model), else exported here."""
    d = model_dir(root, split, model.synset, model.model_id)
    if (d / "bbox.txt").is_file():
        return False
    obj = obj_text
    if obj is None:
        obj = model.mesh.export(file_type="obj", include_normals=False, include_texture=False)
        if isinstance(obj, bytes):
            obj = obj.decode()
    atomic_write_text(d / "model.obj", obj)
    lo, hi = model.mesh.bounds
    atomic_write_text(d / "bbox.txt", format_bbox_txt(lo, hi))
    return True
