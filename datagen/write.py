"""Writing frames in the CAMERA25 layout that the field's loaders read.

``DIR/{train,val}/%05d/%04d_{color,coord,depth,mask}.png``, ``_meta.txt``, SPD-style
``_label.pkl`` and its ``_label.json`` twin; ``DIR/obj_models/{split}/<synset>/<model_id>/``
``model.obj`` + ``bbox.txt``. Conventions: ../shared/reference/nocs-format.md.

Every file is written to a temporary name and renamed, so no half-written file is ever
visible; ``_meta.txt`` is renamed last and marks a finished frame (resume skips it).
"""
from __future__ import annotations

import json
import os
import pickle
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from datagen.assets.base import ObjectModel
from datagen.assets.cache import atomic_write_bytes  # temporary name, fsync, rename
from datagen.compose import Frame
from datagen.geometry import make_RT

FRAMES_PER_FOLDER = 10  # CAMERA25: 10 frames per %05d folder
LAYOUTS = ("nocsforge", "camera25")


def frame_prefix(root: Path, split: str, index: int) -> Path:
    """``root/split/%05d/%04d`` for frame ``index`` (10 frames per folder, as CAMERA25)."""
    return Path(root) / split / f"{index // FRAMES_PER_FOLDER:05d}" / f"{index % FRAMES_PER_FOLDER:04d}"


def frame_done(root: Path, split: str, index: int) -> bool:
    return Path(f"{frame_prefix(root, split, index)}_meta.txt").is_file()


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def encode_coord(nocs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """NOCS (H, W, 3) in [-0.5, 0.5] -> the 8-bit ``_coord.png`` image in RGB order:
    ``(x + 0.5, y + 0.5, 0.5 - z) * 255``, background 0 (the NOCS loaders' z flip)."""
    img = np.empty(nocs.shape, dtype=np.float64)
    img[..., 0] = nocs[..., 0] + 0.5
    img[..., 1] = nocs[..., 1] + 0.5
    img[..., 2] = 0.5 - nocs[..., 2]
    out = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    out[~valid] = 0
    return out


def decode_coord(img_rgb: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_coord` (the NOCS / SPD loader rule), for RGB-order input."""
    c = img_rgb.astype(np.float64) / 255.0
    c[..., 2] = 1.0 - c[..., 2]
    return c - 0.5


def label_dict(frame: Frame) -> dict:
    """SPD-style ground truth of the category instances (distractors excluded)."""
    inst = [i for i in frame.instances if i.cls_id > 0]
    n = len(inst)
    return {
        "class_ids": np.array([i.cls_id for i in inst], dtype=np.int64),
        "bboxes": np.array([i.bbox for i in inst], dtype=np.int64).reshape(n, 4),
        "scales": np.array([i.s for i in inst], dtype=np.float64),
        "rotations": np.array([i.R for i in inst], dtype=np.float64).reshape(n, 3, 3),
        "translations": np.array([i.t for i in inst], dtype=np.float64).reshape(n, 3),
        "instance_ids": np.array([i.inst_id for i in inst], dtype=np.int64),
        "model_list": [i.model_id for i in inst],
        "size": np.array([i.nocs_extents for i in inst], dtype=np.float64).reshape(n, 3),
        "poses": np.array([make_RT(i.R, i.t, i.s) for i in inst], dtype=np.float64).reshape(n, 4, 4),
        "handle_visibility": np.array([int(i.handle_visible) for i in inst], dtype=np.int64),
    }


def _jsonable(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def composed_depth_path(root: Path, split: str, index: int) -> Path:
    """Where the ``camera25`` layout keeps composed depth, as the later CAMERA25 release."""
    return Path(root) / "camera_full_depths" / split / f"{index // FRAMES_PER_FOLDER:05d}" / f"{index % FRAMES_PER_FOLDER:04d}_composed.png"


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
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
    coord = encode_coord(frame.nocs, frame.nocs_valid)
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
    labels = label_dict(frame)
    blobs["label.pkl"] = pickle.dumps(labels, protocol=4)
    blobs["label.json"] = json.dumps(_jsonable(labels), indent=1).encode()
    meta = "".join(f"{i.inst_id} {i.cls_id} {i.synset} {i.model_id}\n" for i in frame.instances)
    t1 = time.perf_counter()
    prefix = frame_prefix(root, frame.split, frame.index)
    for path, data in extra.items():
        atomic_write_bytes(path, data)
    for name, data in blobs.items():
        atomic_write_bytes(Path(f"{prefix}_{name}"), data)
    atomic_write_text(Path(f"{prefix}_meta.txt"), meta)  # last: marks the frame finished
    t2 = time.perf_counter()
    return {"encode": 1e3 * (t1 - t0), "write": 1e3 * (t2 - t1)}


def model_dir(root: Path, split: str, model: ObjectModel) -> Path:
    return Path(root) / "obj_models" / split / model.synset / model.model_id


def write_model(root: Path, split: str, model: ObjectModel) -> bool:
    """Write ``model.obj`` (NOCS frame) and ``bbox.txt`` (max corner row, min corner row)
    once; returns True when written now. Concurrent writers race harmlessly: same bytes."""
    d = model_dir(root, split, model)
    if (d / "bbox.txt").is_file():
        return False
    obj = model.mesh.export(file_type="obj", include_normals=False, include_texture=False)
    if isinstance(obj, bytes):
        obj = obj.decode()
    atomic_write_text(d / "model.obj", obj)
    lo, hi = model.mesh.bounds
    atomic_write_text(d / "bbox.txt", f"{hi[0]:.6f} {hi[1]:.6f} {hi[2]:.6f}\n{lo[0]:.6f} {lo[1]:.6f} {lo[2]:.6f}\n")
    return True
