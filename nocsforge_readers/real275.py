"""The REAL275 layout of the NOCS release (Wang et al., CVPR 2019):
``ROOT/Real/{train,test}/scene_N/%04d_*``; models ``ROOT/obj_models/real_{split}/<name>_norm.obj``
in metres with ``<name>_norm.txt`` (metric extents); NOCS ground truth in ``ROOT/gts/real_test``."""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from nocsforge_core.categories import REAL_K
from nocsforge_core.files import check_data_name, inside_dataset
from nocsforge_readers.base import FRAME_FILES, DatasetIndex, FrameFiles, register_layout, unit_extents
from nocsforge_readers.folders import index_gts, listdir, split_dir, sub_root


@register_layout
class Real275Index(DatasetIndex):
    """``ROOT/Real/{train,test}/scene_N/%04d_*``; models ``ROOT/obj_models/real_{split}/
    <name>_norm.obj`` (metres) + ``.txt`` (metric extents); ``ROOT/gts/real_test``."""

    layout = "real275"
    spd_labels = True

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None):
        if depth == "object_only":
            raise ValueError("REAL275 has only sensor depth; depth='object_only' is not available (use 'auto')")
        data_root, real = sub_root(Path(root), "Real")
        super().__init__(data_root, split, depth="composed", cache_dir=cache_dir, K=REAL_K)
        self.models_dir = data_root / "obj_models" / f"real_{split}"
        self._gts = index_gts(data_root / "gts" / f"real_{split}", r"(scene_\d+)_(\d{4})\.pkl$")
        frames_dir = split_dir(real, split, "Real")
        scenes = [d for d in os.listdir(frames_dir) if re.fullmatch(r"scene_\d+", d)]
        for scene in sorted(scenes, key=lambda s: int(s[6:])):
            names = listdir(frames_dir / scene)
            ids = sorted({int(n[:4]) for n in names if re.fullmatch(r"\d{4}_color\.png", n)})
            for j in ids:
                fid = f"Real/{split}/{scene}/{j:04d}"
                prefix = frames_dir / scene / f"{j:04d}"
                if all(f"{j:04d}_{x}" in names for x in FRAME_FILES + ("depth.png",)):
                    self.frames.append(FrameFiles(fid, prefix, Path(f"{prefix}_depth.png")))
                else:
                    self.missing.append(fid)

    def _gts_path(self, f: FrameFiles) -> Path | None:
        return self._gts.get((f.prefix.parent.name, f.prefix.name))

    def _model_file(self, model_id: str, ext: str) -> Path:
        check_data_name(model_id, source=self.models_dir)
        for name in (f"{model_id}{ext}", f"{model_id}_norm{ext}"):
            # the id comes from a _meta.txt: checked to stay inside the dataset (no ../, no symlink out)
            p = inside_dataset(self.models_dir, name, source=self.models_dir, name=model_id)
            if p.is_file():
                return p
        raise FileNotFoundError(f"model {model_id!r}: no {self.models_dir}/{model_id}{ext} "
                                f"(nor {model_id}_norm{ext})")

    def _mesh_path(self, model_id: str) -> Path:
        return self._model_file(model_id, ".obj")

    def _metric_extents(self, model_id: str) -> np.ndarray:
        p = self._model_file(model_id, ".txt")
        b = np.loadtxt(p, dtype=np.float64)
        if b.shape == (2, 3):
            b = np.abs(b[0] - b[1])
        if b.shape != (3,):
            raise ValueError(f"{p}: expected 3 metric extents (or 2 x 3 corners), got shape {b.shape}")
        return b

    def model_nocs_extents(self, model_id: str) -> np.ndarray:
        return unit_extents(self._metric_extents(model_id))

    def _metric_scale(self, model_id: str) -> float | None:
        return float(np.linalg.norm(self._metric_extents(model_id)))

    def _mesh_to_nocs(self, points, model_id):
        return points / np.linalg.norm(self._metric_extents(model_id))  # metric mesh -> unit diagonal
