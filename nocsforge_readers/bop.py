"""The BOP layout (bop_toolkit's BOP-scenewise format; files in :mod:`nocsforge_readers.bop_format`):
``ROOT/<split>/%06d/`` scenes read as frames of NOCS category instances.

``open_dataset(ROOT, "bop", "test")`` lists every image of every scene of ``ROOT/test`` (only
those of ``test_targets_bop19.json`` when the map's ``targets`` is ``bop19`` and the file
exists); frame ids are ``test/%06d/%06d`` (scene, image). A frame reads as: RGB (``rgb/`` or
``gray/`` made 3-channel), depth ``depth/ x depth_scale / 1000`` metres, the instance mask
built from ``mask_visib/`` (instance id = annotation index + 1, or the id a nocsforge export
recorded; 255 background), the frame's own ``cam_K``, and one :class:`GtInstance` per
annotation whose object the category map names (its pose converted by
:class:`~nocsforge_readers.bop_models.ModelFrame`, ``source`` "bop"); other objects are
distractors (in the mask, no label). No NOCS map: the pose defines it
(``nocsforge_readers.instances``). ``index.K`` is the first frame's ``cam_K`` (each
:class:`FrameRecord` has its own). Models: ``ROOT/<models>/obj_%06d.ply``, oriented once per
index (cached in ``cache_dir``).
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core.camera25 import mask_bbox
from nocsforge_core.categories import BY_NAME, DISTRACTOR_NAME
from nocsforge_readers.base import DatasetIndex, FrameRecord, GtInstance, register_layout
from nocsforge_readers.bop_format import (SCENE_RE, BopMap, inside, load_map, no_map_error, read_models_info,
                                         read_scene_camera, read_scene_gt, read_targets)
from nocsforge_readers.bop_models import ModelFrame, cached_frame

log = logging.getLogger(__name__)
GT_SCENES_KEPT = 4  # parsed scene_gt.json files kept in memory (frames are read scene by scene)
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif")


@dataclass
class BopFrame:
    """Where one listed image's files are."""

    frame_id: str
    scene_dir: Path
    scene_id: int
    im_id: int
    image: Path
    depth: Path
    gray: bool


def _by_stem(folder: Path) -> dict[int, Path]:
    """Image files of ``folder`` by integer stem (``000123.png`` -> 123)."""
    out = {}
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return out
    for n in names:
        stem, ext = os.path.splitext(n)
        if stem.isdigit() and ext.lower() in IMAGE_EXTS:
            out.setdefault(int(stem), folder / n)
    return out


def read_gray_or_color(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; a gray image repeated over the three channels; 16-bit images scaled."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot be read as an image")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB


def read_depth_bop(path: Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres: the uint16 PNG x depth_scale (mm) / 1000; 0 = no measurement."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot be read as an image")
    if img.ndim != 2 or img.dtype not in (np.uint16, np.uint8):
        raise ValueError(f"{path}: depth must be a single-channel 16-bit PNG (x depth_scale = mm), "
                         f"got dtype {img.dtype} shape {img.shape}")
    return (img.astype(np.float64) * (depth_scale / 1000.0)).astype(np.float32)


def read_visib(path: Path, shape: tuple[int, int]) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise ValueError(f"{path}: cannot be read as a mask image")
    if m.ndim == 3:
        m = m[:, :, 0]
    if m.shape != shape:
        raise ValueError(f"{path}: mask is {m.shape}, the image {shape}; expected one size")
    return m > 0


@register_layout
class BopIndex(DatasetIndex):
    """``ROOT/<split>/%06d/`` BOP scenes (module docstring)."""

    layout = "bop"

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None, labels: bool = True):
        """``labels=False``: no category map is read (every object a distractor), for callers that
        want only the images, the masks and the poses in the models' own frames (backgrounds)."""
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: dataset folder does not exist (a BOP dataset: models/, test/%06d/ ...)")
        if depth == "object_only":
            raise ValueError("BOP depth is the sensor's (composed); depth='object_only' does not apply to the bop layout")
        self.map, self.map_path = load_map(root) if labels else (BopMap(), None)
        if self.map_path is None and labels:  # depth / image measures (fit, gap) need no map; labels do
            log.warning("%s", no_map_error(root) + "; every object reads as a distractor (no labels)")
        split_dir = root / split
        if not split_dir.is_dir():
            have = sorted(d.name for d in root.iterdir() if d.is_dir() and any(SCENE_RE.match(s.name) for s in d.iterdir()))
            raise FileNotFoundError(f"{split_dir}: no BOP split {split!r}; splits with scene folders here: {have}")
        self.models_dir = root / self.map.models
        info_path = self.models_dir / "models_info.json"
        self.models_info = read_models_info(info_path) if info_path.is_file() else {}
        if self.map.objects and not info_path.is_file():
            raise FileNotFoundError(f"{info_path}: missing (BOP models_info.json with each object's diameter in mm)")
        targets = None
        tpath = root / "test_targets_bop19.json"
        if split.startswith("test") and self.map.targets == "bop19" and tpath.is_file():
            targets = read_targets(tpath)
        self._cams: dict[Path, dict] = {}
        self._gts: dict[Path, dict] = {}
        self._frames_of_model: dict[int, ModelFrame] = {}
        self.bop_frames: list[BopFrame] = []
        missing: list[str] = []
        for scene in sorted(d for d in os.listdir(split_dir) if SCENE_RE.match(d)):
            sdir = inside(root, split_dir / scene)
            sid = int(scene)
            for name in ("scene_camera.json", "scene_gt.json"):
                if not (sdir / name).is_file():
                    raise FileNotFoundError(f"{sdir / name}: missing (every BOP scene folder has scene_camera.json "
                                            f"and scene_gt.json)")
            if not (sdir / "mask_visib").is_dir():
                raise FileNotFoundError(f"{sdir / 'mask_visib'}: missing; nocsforge needs the visible masks "
                                        f"(bop_toolkit's scripts/calc_gt_masks.py writes them)")
            cams = self._camera(sdir)
            gray = not (sdir / "rgb").is_dir() and (sdir / "gray").is_dir()
            images = _by_stem(sdir / ("gray" if gray else "rgb"))
            depths = _by_stem(sdir / "depth")
            for im in sorted(cams):
                if targets is not None and (sid, im) not in targets:
                    continue
                fid = f"{split}/{scene}/{im:06d}"
                if im in images and im in depths:
                    self.bop_frames.append(BopFrame(fid, sdir, sid, im, inside(root, images[im]),
                                                    inside(root, depths[im]), gray))
                else:
                    missing.append(fid)
        K = self._camera(self.bop_frames[0].scene_dir)[self.bop_frames[0].im_id][0] if self.bop_frames else np.eye(3)
        super().__init__(root, split, depth="composed", cache_dir=cache_dir, K=K)
        self.frames = self.bop_frames  # len / frame_ids / max_frames slicing act on these
        self.missing = missing

    # -- files --------------------------------------------------------------------------
    def _camera(self, sdir: Path) -> dict:
        if sdir not in self._cams:
            self._cams[sdir] = read_scene_camera(sdir / "scene_camera.json")
        return self._cams[sdir]

    def _scene_gt(self, sdir: Path) -> dict:
        if sdir not in self._gts:
            if len(self._gts) >= GT_SCENES_KEPT:  # a train_pbr scene_gt.json parses to ~100 MB
                self._gts.pop(next(iter(self._gts)))
            self._gts[sdir] = read_scene_gt(sdir / "scene_gt.json")
        return self._gts[sdir]

    def _mask_path(self, f: BopFrame, k: int) -> Path:
        return f.scene_dir / "mask_visib" / f"{f.im_id:06d}_{k:06d}.png"

    def _mesh_path(self, model_id: str) -> Path:
        p = inside(self.root, self.models_dir / f"{model_id}.ply")
        if not p.is_file():
            raise FileNotFoundError(f"{p}: model mesh missing")
        return p

    def frame_files(self, i: int) -> list[Path]:
        f = self.frames[i]
        files = [f.image, f.depth, f.scene_dir / "scene_camera.json", f.scene_dir / "scene_gt.json"]
        files += [self._mask_path(f, k) for k in range(len(self._scene_gt(f.scene_dir).get(f.im_id, [])))]
        return files + [p for p in (self.map_path, self.models_dir / "models_info.json") if p is not None and p.is_file()]

    # -- models -------------------------------------------------------------------------
    def model_frame(self, obj_id: int) -> ModelFrame:
        """The NOCS frame of object ``obj_id`` (a mapped category object)."""
        obj_id = int(obj_id)
        if obj_id not in self._frames_of_model:
            obj = self.map.objects.get(obj_id)
            if obj is None or obj.category == DISTRACTOR_NAME:
                raise KeyError(f"object {obj_id} is not mapped to a category in {self.map_path}")
            path = self._mesh_path(f"obj_{obj_id:06d}")
            self._frames_of_model[obj_id] = cached_frame(path, obj_id, obj, self.map.model_unit,
                                                         self.models_info.get(obj_id), self.cache_dir)
        return self._frames_of_model[obj_id]

    @staticmethod
    def _obj_id(model_id: str) -> int:
        if not (model_id.startswith("obj_") and model_id[4:].isdigit()):
            raise KeyError(f"model {model_id!r} is not a BOP model id (obj_%06d)")
        return int(model_id[4:])

    def model_nocs_extents(self, model_id: str) -> np.ndarray:
        return self.model_frame(self._obj_id(model_id)).nocs_extents.copy()

    def _mesh_to_nocs(self, points, model_id):
        return self.model_frame(self._obj_id(model_id)).to_nocs(points)

    def model_symmetries(self, model_id: str) -> dict:
        """BOP's symmetries of a model in its NOCS frame: ``continuous`` unit axes (3,),
        ``discrete`` (4, 4) transforms of NOCS coordinates."""
        fr = self.model_frame(self._obj_id(model_id))
        return {"continuous": [a.copy() for a in fr.sym_axes], "discrete": [m.copy() for m in fr.sym_discrete]}

    # -- frames -------------------------------------------------------------------------
    def annotations(self, i: int) -> list[dict]:
        """The ``scene_gt.json`` rows of frame ``i``: obj_id, R (3, 3), t (3,) mm, and the
        instance id its pixels carry in :meth:`read`'s mask."""
        f = self.frames[i]
        return [{**g, "inst_id": g.get("inst_id", k + 1)} for k, g in enumerate(self._scene_gt(f.scene_dir).get(f.im_id, []))]

    def read(self, i: int, *, rgb: bool = True) -> FrameRecord:
        if not 0 <= i < len(self.frames):
            raise IndexError(f"frame {i} out of range for {len(self.frames)} frames of {self.root} ({self.split})")
        f = self.frames[i]
        K, depth_scale = self._camera(f.scene_dir)[f.im_id]
        depth = read_depth_bop(f.depth, depth_scale)
        color = read_gray_or_color(f.image) if rgb else None
        if color is not None and color.shape[:2] != depth.shape:
            raise ValueError(f"{f.image}: image is {color.shape[:2]}, depth {depth.shape}; expected one size")
        gts = self._scene_gt(f.scene_dir).get(f.im_id, [])
        if len(gts) > 254:
            raise ValueError(f"{f.scene_dir / 'scene_gt.json'} image {f.im_id}: {len(gts)} annotations; "
                             f"nocsforge's uint8 instance mask holds at most 254")
        mask = np.full(depth.shape, 255, np.uint8)
        ids = []
        for k, g in enumerate(gts):
            inst_id = g.get("inst_id", k + 1)
            ids.append(inst_id)
            mp = self._mask_path(f, k)
            if not mp.is_file():
                raise FileNotFoundError(f"{mp}: missing (the visible mask of annotation {k} of image {f.im_id})")
            m = read_visib(inside(self.root, mp), depth.shape) & (mask == 255)  # visible masks are disjoint; first one wins
            mask[m] = inst_id
        if len(set(ids)) != len(ids):
            raise ValueError(f"{f.scene_dir / 'scene_gt.json'} image {f.im_id}: instance ids {ids} repeat")
        instances, skipped = [], []
        for k, g in enumerate(gts):
            cat = self.map.category_of(g["obj_id"])
            if cat == DISTRACTOR_NAME:
                continue
            bbox = mask_bbox(mask == ids[k])
            if bbox is None:
                skipped.append((ids[k], "not_in_mask"))
                continue
            fr = self.model_frame(g["obj_id"])
            R, t, s = fr.nocs_pose(g["R"], g["t"])
            hv = g.get("handle_visible", self.map.objects[g["obj_id"]].handle_visible)
            instances.append(GtInstance(ids[k], BY_NAME[cat].cls_id, f"obj_{g['obj_id']:06d}", R, t, s,
                                        fr.nocs_extents.copy(), bool(hv), bbox, "bop"))
        return FrameRecord(f.frame_id, color, depth, mask, None, np.asarray(K, np.float64).copy(), instances, skipped)

