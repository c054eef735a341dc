"""The CAMERA25 layout of the NOCS release (Wang et al., CVPR 2019), with SPD's labels (Tian
et al., ECCV 2020): ``ROOT/CAMERA/{split}/%05d/%04d_*``; composed depth in
``ROOT/camera_full_depths/{split}/%05d/%04d_composed.png``; models in
``ROOT/obj_models/{split}/<synset>/<model_id>/`` (z-flipped against the poses, as released);
``ROOT/gts/val``. :class:`ObjModelsMixin` reads that ``obj_models`` convention, which
nocsforge datasets follow too."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from nocsforge_core.camera25 import CAMERA_Z_FLIP, FRAMES_PER_FOLDER, read_bbox_extents
from nocsforge_core.categories import CAMERA_K
from nocsforge_core.files import check_data_name, inside_dataset
from nocsforge_readers.base import DatasetIndex, FrameFiles, register_layout, unit_extents
from nocsforge_readers.folders import index_gts, listdir, split_dir, sub_root

# SPD drops this CAMERA mug from training: its model is broken (preprocess/pose_data.py).
EXCLUDED_CAMERA_MODELS = frozenset({"b9be7cfe653740eb7633a2dd89cec754"})


class ObjModelsMixin:
    """``obj_models/<split>/<synset>/<model_id>/{model.obj,bbox.txt}`` (CAMERA, nocsforge)."""

    models_dir: Path
    _model_dirs: dict[str, Path] | None = None

    def _model_dir(self, model_id: str) -> Path:
        check_data_name(model_id, source=self.models_dir)
        if self._model_dirs is None:
            dirs = {}
            if self.models_dir.is_dir():
                for syn in sorted(os.scandir(self.models_dir), key=lambda e: e.name):
                    if syn.is_dir():
                        for m in os.scandir(syn.path):
                            dirs.setdefault(m.name, Path(m.path))
            self._model_dirs = dirs
        if model_id not in self._model_dirs:
            raise FileNotFoundError(f"model {model_id!r}: no folder {self.models_dir}/<synset>/{model_id}/ "
                                    f"(expected model.obj and bbox.txt there)")
        return self._inside(self._model_dirs[model_id], model_id)

    def _inside(self, p: Path, model_id: str) -> Path:
        # A model's files stay inside the (resolved) models folder: a symlinked obj_models/ is
        # the user's setup and is followed, an entry in it that leads elsewhere is refused.
        return inside_dataset(self.models_dir, str(p.relative_to(self.models_dir)), source=self.models_dir,
                              name=model_id)

    def _mesh_path(self, model_id: str) -> Path:
        p = self._model_dir(model_id) / "model.obj"
        self._inside(p, model_id)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: model mesh missing")
        return p

    def model_nocs_extents(self, model_id: str) -> np.ndarray:
        bbox = self._model_dir(model_id) / "bbox.txt"
        self._inside(bbox, model_id)
        if bbox.is_file():
            return unit_extents(np.abs(read_bbox_extents(bbox)))
        return unit_extents(trimesh.load(self._mesh_path(model_id), force="mesh", process=False).extents)


@register_layout
class Camera25Index(ObjModelsMixin, DatasetIndex):
    """``ROOT/CAMERA/{split}/%05d/%04d_*``; composed depth in
    ``ROOT/camera_full_depths/{split}/%05d/%04d_composed.png``; models in
    ``ROOT/obj_models/{split}`` (z-flipped against the poses, as released)."""

    layout = "camera25"
    spd_labels = True

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None):
        data_root, cam = sub_root(Path(root), "CAMERA")
        full = data_root / "camera_full_depths" / split
        if depth == "auto":
            depth = "composed" if full.is_dir() else "object_only"
        if depth == "composed" and not full.is_dir():
            raise FileNotFoundError(f"depth='composed' needs {full}/%05d/%04d_composed.png (camera_full_depths); "
                                    f"use depth='object_only' to read CAMERA's _depth.png")
        super().__init__(data_root, split, depth=depth, cache_dir=cache_dir, K=CAMERA_K)
        self.models_dir = data_root / "obj_models" / split
        self._gts = index_gts(data_root / "gts" / split, r"(\d{5})_(\d{4})\.pkl$")
        frames_dir = split_dir(cam, split, "CAMERA")
        for folder in sorted((d for d in os.listdir(frames_dir) if d.isdigit()), key=int):
            names = listdir(frames_dir / folder)
            full_names = listdir(full / folder) if depth == "composed" else set()
            for j in range(FRAMES_PER_FOLDER):
                fid = f"CAMERA/{split}/{folder}/{j:04d}"
                prefix = frames_dir / folder / f"{j:04d}"
                self._list_frame(fid, prefix, names, full / folder if depth == "composed" else None, full_names)

    def _gts_path(self, f: FrameFiles) -> Path | None:
        return self._gts.get((f.prefix.parent.name, f.prefix.name))

    def _mesh_to_nocs(self, points, model_id):
        return points * CAMERA_Z_FLIP  # CAMERA meshes are z-mirrored (Unity export)

    def _excluded(self, model_id: str) -> bool:
        return model_id in EXCLUDED_CAMERA_MODELS
