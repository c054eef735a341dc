"""The nocsforge layout (what ``nocsforge generate --out DIR`` writes): ``DIR/manifest.json``
+ ``DIR/{split}/%05d/%04d_*`` + ``DIR/obj_models/{split}/...``; models, NOCS maps and labels
agree directly: no z-flip, no mug re-centring. Generated with ``--layout camera25``: frames in
``DIR/CAMERA/{split}``, composed depth in ``DIR/camera_full_depths/{split}``, and the CAMERA
release's conventions (z-mirrored models, SPD's mug labels: mugs are recovered from the NOCS
map, as for the release); see :mod:`nocsforge_core.camera25`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nocsforge_core.camera25 import CAMERA_Z_FLIP, FRAMES_PER_FOLDER, camera_convention, frames_root
from nocsforge_core.category_set import CATEGORIES_FILE, dataset_category_set
from nocsforge_readers.base import DatasetIndex, FrameFiles, register_layout
from nocsforge_readers.folders import listdir
from nocsforge_readers.camera25 import ObjModelsMixin


@register_layout
class NocsforgeIndex(ObjModelsMixin, DatasetIndex):
    """``DIR/manifest.json`` + ``DIR/{split}/%05d/%04d_*`` + ``DIR/obj_models/{split}/...``;
    with ``--layout camera25`` as the module says (``DIR/CAMERA/{split}``, CAMERA conventions)."""

    layout = "nocsforge"

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None):
        manifest_path = Path(root) / "manifest.json"
        man = load_manifest(manifest_path)
        if split not in man["splits"]:
            raise ValueError(f"{manifest_path}: no split {split!r}; 'splits' has {sorted(man['splits'])}")
        i = man["intrinsics"]
        K = np.array([[i["fx"], 0.0, i["cx"]], [0.0, i["fy"], i["cy"]], [0.0, 0.0, 1.0]])
        # manifest 'layout': "nocsforge" = composed _depth.png; "camera25" = CAMERA's original
        # convention (object-only _depth.png, composed in camera_full_depths/{split}).
        self.written_layout = man.get("layout", "nocsforge")
        if self.written_layout not in ("nocsforge", "camera25"):
            raise ValueError(f"{manifest_path}: key 'layout' must be 'nocsforge' or 'camera25', "
                             f"got {self.written_layout!r}")
        super().__init__(root, split, depth="composed" if depth == "auto" else depth, cache_dir=cache_dir, K=K)
        self.manifest = man
        self.manifest_path = manifest_path
        self.categories = dataset_category_set(self.root)  # its categories.yaml: what id 7 means
        listed = man.get("categories")
        if isinstance(listed, dict) and listed.get("digest") not in (None, self.categories.digest):
            raise ValueError(f"{self.root / CATEGORIES_FILE}: not the category set {manifest_path} was written with "
                             f"(digest {self.categories.digest} != {listed.get('digest')}); restore the file")
        frames_dir = frames_root(self.root, self.written_layout)
        self._camera = camera_convention(self.root, self.written_layout)
        self.spd_labels = self._camera  # mug labels re-centred as SPD's: recovered from the map
        self.models_dir = self.root / "obj_models" / split
        full = self.root / "camera_full_depths" / split
        from_full = self.written_layout == "camera25" and self.depth == "composed"
        if from_full and not full.is_dir():
            raise FileNotFoundError(f"{manifest_path} says layout 'camera25': composed depth belongs in {full}, "
                                    f"which is missing; use depth='object_only' to read _depth.png")
        self._emulate_object_only = self.written_layout == "nocsforge" and self.depth == "object_only"
        info = man["splits"][split]
        n = max(int(info.get("frames", 0)), int(info.get("frames_requested", 0)))
        listing: dict[tuple[Path, int], set[str]] = {}
        for idx in range(n):
            folder, j = divmod(idx, FRAMES_PER_FOLDER)
            names = listing.setdefault((frames_dir, folder), listdir(frames_dir / split / f"{folder:05d}"))
            fid = f"{split}/{folder:05d}/{j:04d}"
            prefix = frames_dir / split / f"{folder:05d}" / f"{j:04d}"
            if from_full:
                full_names = listing.setdefault((full, folder), listdir(full / f"{folder:05d}"))
                self._list_frame(fid, prefix, names, full / f"{folder:05d}", full_names)
            else:
                self._list_frame(fid, prefix, names)

    def _label_path(self, f: FrameFiles) -> Path | None:
        for name in ("label.json", "label.pkl"):  # JSON first: no unpickling needed
            p = Path(f"{f.prefix}_{name}")
            if p.is_file():
                return p
        return None

    def _mesh_to_nocs(self, points, model_id):
        return points * CAMERA_Z_FLIP if self._camera else points  # camera25: written z-mirrored

    def frame_files(self, i: int) -> list[Path]:
        return super().frame_files(i) + [self.manifest_path]  # K comes from the manifest


def load_manifest(path: Path) -> dict:
    """A dataset's ``manifest.json``, checked for the keys the reader needs (errors name the file)."""
    try:
        man = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(man, dict) or man.get("format") != "nocsforge":
        got = man.get("format") if isinstance(man, dict) else man
        raise ValueError(f"{path}: expected 'format': 'nocsforge', got {got!r}")
    intr = man.get("intrinsics")
    if not isinstance(intr, dict) or not all(isinstance(intr.get(k), (int, float)) for k in ("fx", "fy", "cx", "cy")):
        raise ValueError(f"{path}: key 'intrinsics' must hold numbers fx, fy, cx, cy (OpenCV), got {intr!r}")
    splits = man.get("splits")
    if not isinstance(splits, dict) or not all(isinstance(v, dict) and isinstance(v.get("frames"), int)
                                               for v in splits.values()):
        raise ValueError(f"{path}: key 'splits' must map split names to {{'frames': int}}, got {splits!r}")
    return man
