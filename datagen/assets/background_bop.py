"""BOP scenes as backgrounds: real RGB-D frames with their own ``cam_K`` and ``depth_scale``, read
by the ``bop`` layout reader (:mod:`nocsforge_readers.bop`), and their annotated objects either
kept as real clutter or masked out (``bop_objects`` of a background folder).

- ``clutter``: the objects stay in the images; ``Background.info["clutter"]`` lists each one's
  visible mask (``mask_visib``) and its pose in its own model's frame (``X_cam = s R X + t``
  with ``X`` the BOP model centred on its ``models_info.json`` box and scaled to a unit diagonal:
  ``R = R_m2c``, ``s`` the box diagonal, ``t = (R_m2c c + t_m2c) / 1000``). The compositor writes
  the parts the rendered objects leave visible into the frame's mask as distractors (class 0),
  so a real mug standing in a BOP scene is a known distractor, never an unlabelled mug.
- ``mask_out``: the objects' visible masks (dilated by ``MASK_OUT_DILATE_PX``) are inpainted in
  colour (OpenCV's Telea inpainting) and depth (its Navier-Stokes one): the table stays, the objects go.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import trimesh

from datagen.assets.base import Background, ObjectModel
from datagen.assets.mesh_index import PLAIN_DISTRACTOR_SYNSET
from nocsforge_core.files import content_key
from nocsforge_core.skips import Skipped
from nocsforge_readers.bop import BopIndex
from nocsforge_readers.bop_format import SCENE_RE
from nocsforge_readers.bop_models import load_mesh

MASK_OUT_DILATE_PX = 4
INPAINT_RADIUS_PX = 5


def is_bop_root(root: Path) -> bool:
    """A BOP dataset root: ``models*/models_info.json`` and a split folder of ``%06d/`` scenes
    holding ``scene_camera.json``."""
    try:
        if not any(d.is_dir() and (d / "models_info.json").is_file() for d in root.glob("models*")):
            return False
        return any((s / "scene_camera.json").is_file() for d in root.iterdir() if d.is_dir()
                   for s in d.iterdir() if SCENE_RE.match(s.name))
    except OSError:
        return False


def open_bop(root: Path, split: str, where: str) -> BopIndex:
    """The frames of ``root/split`` (one line naming the folder when it is no BOP split)."""
    try:
        return BopIndex(root, split, labels=False)
    except (ValueError, FileNotFoundError) as err:
        raise FileNotFoundError(f"{where}: {err}") from None


def _clutter(index: BopIndex, i: int, mask: np.ndarray, source: Path, name: str) -> list[dict]:
    out = []
    for a in index.annotations(i):
        m = mask == a["inst_id"]
        if not m.any():
            continue
        info = index.models_info.get(a["obj_id"])
        if info is None or "size" not in info:
            raise Skipped.background("unreadable", source, f"object {a['obj_id']} has no box in "
                                     f"{index.models_dir / 'models_info.json'} (min_x ... size_z, mm)")
        lo, size = info["min"], info["size"]
        diag = float(np.linalg.norm(size))
        R = np.asarray(a["R"], np.float64)
        t = (R @ (lo + size / 2) + np.asarray(a["t"], np.float64)) / 1000.0
        out.append({"mask": m, "obj_id": int(a["obj_id"]), "model_id": f"bop-{name}-obj_{a['obj_id']:06d}", "R": R,
                    "t": t, "s": diag / 1000.0, "nocs_extents": size / diag, "box_mm": (lo, size),
                    "ply": str(index.models_dir / f"obj_{a['obj_id']:06d}.ply")})
    out.sort(key=lambda c: -int(c["mask"].sum()))  # the largest first: they are kept when ids run short
    return out


def load_bop_background(index: BopIndex, i: int, bg_id: str, mode: str, name: str) -> Background:
    """Frame ``i`` of ``index`` as a :class:`Background` (module docstring; ``name``: the folder's
    id prefix, part of each clutter model's id); a background
    :class:`~nocsforge_core.skips.Skipped` when a file is unreadable."""
    f = index.frames[i]
    try:
        rec = index.read(i)
    except (ValueError, FileNotFoundError, KeyError) as err:
        raise Skipped.background("unreadable", f.image, str(err)) from None
    if not (rec.depth_m > 0).any():
        raise Skipped.background("no_valid_depth", f.depth, "every pixel is 0 / invalid")
    rgb, depth = rec.rgb, rec.depth_m.astype(np.float32)
    objects = rec.mask != 255
    info = {"depth_file": str(f.depth), "intrinsics_file": str(f.scene_dir / "scene_camera.json"),
            "depth_unit_m": float(index._camera(f.scene_dir)[f.im_id][1]) / 1000.0, "bop_objects": mode}
    if mode == "mask_out":
        if objects.any():
            k = 2 * MASK_OUT_DILATE_PX + 1
            hole = cv2.dilate(objects.astype(np.uint8), np.ones((k, k), np.uint8))
            rgb = np.ascontiguousarray(cv2.inpaint(rgb[:, :, ::-1].copy(), hole, INPAINT_RADIUS_PX,
                                                   cv2.INPAINT_TELEA)[:, :, ::-1])
            # Navier-Stokes on float depth (OpenCV's Telea is wrong on float32 input); pixels the
            # sensor left empty take part as holes, so no 0 is smeared in, and stay empty after.
            empty = (depth <= 0) & (hole == 0)
            filled = cv2.inpaint(depth, (hole | empty).astype(np.uint8), INPAINT_RADIUS_PX, cv2.INPAINT_NS)
            depth = np.where(empty, np.float32(0), filled).astype(np.float32)
    else:
        info["clutter"] = _clutter(index, i, rec.mask, f.image, name)
    info["content_key"] = content_key(rgb.tobytes(), depth.tobytes(), rec.K.tolist(), mode, rec.mask.tobytes())
    return Background(bg_id=bg_id, rgb=rgb, depth=depth, K=rec.K.copy(), source=str(f.image), info=info)


@lru_cache(maxsize=32)
def _clutter_mesh(ply: str, lo: tuple, size: tuple) -> trimesh.Trimesh:
    mesh = load_mesh(Path(ply))
    c, diag = np.asarray(lo) + np.asarray(size) / 2, float(np.linalg.norm(size))
    out = trimesh.Trimesh((np.asarray(mesh.vertices, np.float64) - c) / diag, np.asarray(mesh.faces), process=False)
    out.visual.vertex_colors = np.tile([128, 128, 128, 255], (len(out.vertices), 1)).astype(np.uint8)
    return out


def clutter_model(model_id: str, entry: dict) -> ObjectModel:
    """The model of a clutter object written into a frame (``obj_models/<split>/00000000/<id>/``):
    the BOP mesh in the frame its pose is given in, its ``models_info.json`` box centred and scaled
    to a unit diagonal. Geometry only (the object's colour is in the frame's image)."""
    lo, size = entry["box_mm"]
    mesh = _clutter_mesh(entry["ply"], tuple(float(x) for x in lo), tuple(float(x) for x in size))
    return ObjectModel(model_id, "distractor", 0, PLAIN_DISTRACTOR_SYNSET, mesh.copy(), source=entry["ply"])
