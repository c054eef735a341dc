"""What every layout reader shares: the decoded frame, the per-instance ground truth, the
index of one split with its pose sources, and :func:`open_dataset`.

``open_dataset(root, layout, split)`` lists the frames of one split and returns a
:class:`DatasetIndex`; ``index.read(i)`` decodes frame ``i`` into a :class:`FrameRecord`
(images plus one :class:`GtInstance` per labelled category instance). The layouts register
themselves in :data:`LAYOUTS` (``nocsforge_readers`` imports them all).

Formats (NOCS, Wang et al., CVPR 2019; SPD, Tian et al., ECCV 2020; read with
:mod:`nocsforge_core.camera25`):
- Images: ``_color.png`` RGB (read BGR, reversed); ``_mask.png`` read as
  ``cv2.imread(p)[:, :, 2]``, 255 background; ``_depth.png`` uint16 mm, 0 = none (the legacy
  3-channel encoding is read exactly as the NOCS / SPD loaders do: ``img[:, :, 1] * 256 +
  img[:, :, 2]`` on cv2's BGR array, 32001 -> 0; it is never written); ``_coord.png`` NOCS map
  decoded ``img[:, :, ::-1] / 255``, third channel ``1 - c``, minus 0.5.
- Poses, first source that exists: the per-frame label file (nocsforge ``_label.json`` /
  ``_label.pkl``, SPD's ``_label.pkl``); the NOCS ``gts/{val,real_test}/results_*.pkl`` matched
  to the mask's instances by class and box (SPD's rule: same class, L1 box distance <= 5 px);
  else recovery from the NOCS map and depth by Umeyama inside SPD's RANSAC
  (:mod:`nocsforge_readers.pose_recovery`, cached on disk).
- Frames: camera ``X_cam = s R X_nocs + t`` (OpenCV camera frame, metres); NOCS frame +y up,
  front -z, tight box centred, unit diagonal. Ids are 1-based (``nocsforge_core.categories``).

Known traps, handled by the layout modules: CAMERA's ``model.obj`` must be z-flipped to agree
with its poses and NOCS maps; SPD's label files re-centre mug models (their mug poses are not
those of the NOCS map), so mug poses from SPD files are re-derived from the NOCS map; REAL's
``_norm.obj`` is in metres and is divided by the diagonal of ``_norm.txt``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import trimesh

from nocsforge_core.camera25 import load_gts, load_label, mask_bbox, read_color, read_depth_m, read_mask, read_meta, read_nocs
from nocsforge_core.categories import MUG_ID, NOCS, CategorySet
from nocsforge_core.files import atomic_write, atomic_write_bytes, check_data_name, content_key, file_stamp
from nocsforge_core.seeds import stable_seed
from nocsforge_core.geometry import split_RT
from nocsforge_readers.bop_format import looks_like_bop
from nocsforge_readers.pose_recovery import RANSAC, recover_pose

CACHE_VERSION = 1
GT_BOX_TOLERANCE_PX = 5  # SPD: a gts entry matches an instance of its class within 5 px (L1)
FRAME_FILES = ("color.png", "mask.png", "meta.txt")  # besides the depth, every frame has these


@dataclass
class GtInstance:
    """Ground truth of one category instance in one frame.

    R (3, 3) NOCS -> camera rotation; t (3,) metres; s: metric box diagonal (m); nocs_extents
    (3,) NOCS box extents (unit norm, so the metric size is ``s * nocs_extents``); bbox (4,)
    int (y1, x1, y2, x2), exclusive max.
    """

    inst_id: int
    cls_id: int
    model_id: str
    R: np.ndarray
    t: np.ndarray
    s: float
    nocs_extents: np.ndarray
    handle_visible: bool
    bbox: np.ndarray
    source: str = ""  # "label" | "gts" | "recovered": where the pose came from


@dataclass
class FrameRecord:
    """One decoded frame.

    rgb (H, W, 3) uint8 RGB (None when read with ``rgb=False``); depth_m (H, W) float32 metres,
    0 = no measurement; mask (H, W) uint8, 255 background, else instance ids; nocs (H, W, 3)
    float32 NOCS map (None without ``_coord.png``); K (3, 3) OpenCV intrinsics.
    skipped: ``(inst_id, reason)`` of category instances the reader could not label.
    """

    frame_id: str
    rgb: np.ndarray | None
    depth_m: np.ndarray
    mask: np.ndarray
    nocs: np.ndarray | None
    K: np.ndarray
    instances: list[GtInstance]
    skipped: list[tuple[int, str]] = field(default_factory=list)


@dataclass
class FrameFiles:
    """Where one listed frame's files are."""

    frame_id: str
    prefix: Path  # ".../%04d" : files are prefix + "_color.png" ...
    depth: Path


class DatasetIndex:
    """The frames of one split of one dataset. ``len(index)``, ``index.frame_ids``,
    ``index.read(i)``, ``index.model_points(model_id, n)``; ``index.missing`` lists frames
    skipped because a file was missing (the CAMERA loaders' rule). A layout subclasses it,
    lists its frames into ``frames`` and overrides the hooks below. ``index.categories``: the
    dataset's category set (what its class ids mean; NOCS's six unless the dataset says)."""

    layout: ClassVar[str] = ""
    spd_labels: ClassVar[bool] = False  # label files come from SPD's preprocessing
    _emulate_object_only = False

    def __init__(self, root: Path, split: str, *, depth: str, cache_dir: Path | None, K: np.ndarray):
        self.root = Path(root)
        self.split = split
        self.depth = depth  # resolved: "composed" | "object_only"
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.K = np.asarray(K, dtype=np.float64)
        self.frames: list[FrameFiles] = []
        self.missing: list[str] = []
        self._models: dict[tuple[str, int], np.ndarray] = {}
        self._poses: dict[str, dict] = {}
        self.categories: CategorySet = NOCS

    # layout hooks
    def _list_frame(self, fid: str, prefix: Path, names: set[str], composed_dir: Path | None = None,
                    composed_names: set[str] = frozenset()) -> None:
        """Add frame ``fid`` (files ``prefix_*``, listed in ``names``) to ``frames`` when all
        its files exist, else to ``missing``. Depth: ``composed_dir/<j>_composed.png`` (the
        camera_full_depths convention) when given, else ``prefix_depth.png``."""
        j = prefix.name
        if composed_dir is not None:
            ok, dpath = f"{j}_composed.png" in composed_names, composed_dir / f"{j}_composed.png"
        else:
            ok, dpath = f"{j}_depth.png" in names, Path(f"{prefix}_depth.png")
        if ok and all(f"{j}_{x}" in names for x in FRAME_FILES):
            self.frames.append(FrameFiles(fid, prefix, dpath))
        else:
            self.missing.append(fid)

    def _label_path(self, f: FrameFiles) -> Path | None:
        p = Path(f"{f.prefix}_label.pkl")
        return p if p.is_file() else None

    def _gts_path(self, f: FrameFiles) -> Path | None:
        return None

    def _mesh_path(self, model_id: str) -> Path:
        raise NotImplementedError

    def model_nocs_extents(self, model_id: str) -> np.ndarray:
        """(3,) NOCS extents of a model, unit norm (the contract's ``size / ||size||``)."""
        raise NotImplementedError

    def _metric_scale(self, model_id: str) -> float | None:
        return None  # REAL: the scanned object's known diagonal

    def _mesh_to_nocs(self, points: np.ndarray, model_id: str) -> np.ndarray:
        return points

    def _excluded(self, model_id: str) -> bool:
        return False

    # public API
    def __len__(self) -> int:
        return len(self.frames)

    @property
    def frame_ids(self) -> list[str]:
        return [f.frame_id for f in self.frames]

    def frame_files(self, i: int) -> list[Path]:
        """Every file ``read(i)`` depends on (for cache keys)."""
        f = self.frames[i]
        files = [Path(f"{f.prefix}_{n}") for n in ("color.png", "mask.png", "meta.txt")] + [f.depth]
        for extra in (Path(f"{f.prefix}_coord.png"), self._label_path(f), self._gts_path(f)):
            if extra is not None and extra.is_file():
                files.append(extra)
        return files

    def _frame(self, i: int) -> FrameFiles:
        if not 0 <= i < len(self.frames):
            raise IndexError(f"frame {i} out of range for {len(self.frames)} frames of {self.root} ({self.split})")
        return self.frames[i]

    def _images(self, f: FrameFiles, rgb: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(mask, depth_m, colour or None) of a frame, checked to share one size."""
        mask = read_mask(Path(f"{f.prefix}_mask.png"))
        depth = read_depth_m(f.depth)
        if depth.shape != mask.shape:
            raise ValueError(f"{f.depth}: depth is {depth.shape}, mask {mask.shape}; expected one size")
        if self._emulate_object_only:  # CAMERA's object-only depth = composed depth on object pixels
            depth = np.where(mask != 255, depth, np.float32(0))
        color = read_color(Path(f"{f.prefix}_color.png")) if rgb else None
        if color is not None and color.shape[:2] != mask.shape:
            raise ValueError(f"{f.prefix}_color.png: image is {color.shape[:2]}, mask {mask.shape}")
        return mask, depth, color

    def read_images(self, i: int, *, rgb: bool = True) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8 or None, depth_m (H, W) float32 metres, K (3, 3)) of frame ``i``:
        its images only. No label, ``_meta.txt``, ground-truth or pose file is opened (for
        readers of unlabelled frames, such as ``nocsforge fit``)."""
        _, depth, color = self._images(self._frame(i), rgb)
        return color, depth, self.K.copy()

    def read(self, i: int, *, rgb: bool = True) -> FrameRecord:
        f = self._frame(i)
        mask, depth, color = self._images(f, rgb)
        coord = Path(f"{f.prefix}_coord.png")
        nocs = read_nocs(coord) if coord.is_file() else None
        if nocs is not None and nocs.shape[:2] != mask.shape:
            raise ValueError(f"{coord}: NOCS map is {nocs.shape[:2]}, mask {mask.shape}; expected one size")
        meta_path = Path(f"{f.prefix}_meta.txt")
        meta = read_meta(meta_path)
        for m in meta:  # ids become paths (model files): never one leading out of the dataset
            check_data_name(m.model_id, source=meta_path, root=self.root)
            if m.synset is not None:
                check_data_name(m.synset, source=meta_path, what="synset", root=self.root)
        instances, skipped = self._labels(f, mask, depth, nocs, meta)
        return FrameRecord(f.frame_id, color, depth, mask, nocs, self.K.copy(), instances, skipped)

    def model_points(self, model_id: str, n: int = 1024) -> np.ndarray:
        """(n, 3) float32 points on the model surface, NOCS frame, unit diagonal; the same
        points for the same (model, n) in every process and run (seeded by the model id)."""
        key = (model_id, int(n))
        if key in self._models:
            return self._models[key]
        path = self._mesh_path(model_id)
        disk = None
        if self.cache_dir is not None:
            disk_key = content_key("model", CACHE_VERSION, self.layout, model_id, n, file_stamp(path))
            disk = self.cache_dir / "models" / f"{disk_key}.npy"
            if disk.is_file():
                pts = np.load(disk)
                self._models[key] = pts
                return pts
        mesh = trimesh.load(path, force="mesh", process=False, skip_materials=True)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"{path}: not a triangle mesh")
        rng = np.random.default_rng(stable_seed("model_points", model_id, int(n)))
        pts, _ = trimesh.sample.sample_surface(mesh, int(n), seed=rng)
        pts = self._mesh_to_nocs(np.asarray(pts, dtype=np.float64), model_id).astype(np.float32)
        pts.setflags(write=False)
        if disk is not None:
            atomic_write(disk, lambda fh: np.save(fh, pts))
        self._models[key] = pts
        return pts

    def model_mesh(self, model_id: str) -> trimesh.Trimesh:
        """The model's mesh (geometry only) in its NOCS frame: tight box centred, unit diagonal."""
        path = self._mesh_path(model_id)
        mesh = trimesh.load(path, force="mesh", process=False, skip_materials=True)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"{path}: not a triangle mesh")
        v = self._mesh_to_nocs(np.asarray(mesh.vertices, dtype=np.float64), model_id)
        return trimesh.Trimesh(v, np.asarray(mesh.faces), process=False)

    # labels: label file, else NOCS gts, else recovery from the NOCS map
    def _labels(self, f, mask, depth, nocs, meta):
        present = set(int(v) for v in np.unique(mask)) - {255}
        label = self._label_path(f)
        if label is not None:
            return self._from_label(f, load_label(label), mask, depth, nocs, present)
        skipped, todo = [], []
        for m in meta:
            if m.cls_id == 0:
                continue
            if self._excluded(m.model_id):
                skipped.append((m.inst_id, "excluded_model"))
            elif m.inst_id not in present:
                skipped.append((m.inst_id, "not_in_mask"))
            else:
                todo.append((m.inst_id, m.cls_id, m.model_id, True))
        gts = self._gts_path(f)
        if gts is not None:
            labels, more = self._from_gts(load_gts(gts), mask, todo)
            return labels, skipped + more
        labels, more = self._recover(f, mask, depth, nocs, todo)
        return labels, skipped + more

    def _from_label(self, f, lab, mask, depth, nocs, present):
        labels, skipped, todo = [], [], []
        for j, inst_id in enumerate(lab["instance_ids"].tolist()):
            cls, model = int(lab["class_ids"][j]), lab["model_list"][j]
            check_data_name(model, source=self._label_path(f), root=self.root)
            hv = bool(lab["handle_visibility"][j]) if lab["handle_visibility"] is not None else True
            if self._excluded(model):
                skipped.append((inst_id, "excluded_model"))
                continue
            if self.spd_labels and cls == MUG_ID and inst_id in present:
                todo.append((inst_id, cls, model, hv))  # SPD re-centred this mug: not the map's frame
                continue
            ext = lab["size"][j] if lab["size"] is not None else self.model_nocs_extents(model)
            if lab["bboxes"] is not None:
                bbox = lab["bboxes"][j]
            else:
                bbox = mask_bbox(mask == inst_id)
                bbox = np.zeros(4, np.int64) if bbox is None else bbox
            labels.append(GtInstance(inst_id, cls, model, lab["R"][j], lab["t"][j], float(lab["s"][j]),
                                     unit_extents(ext), hv, np.asarray(bbox, np.int64), "label"))
        rec, more = self._recover(f, mask, depth, nocs, todo)
        return labels + rec, skipped + more

    def _from_gts(self, gts, mask, todo):
        labels, skipped, used = [], [], set()
        for inst_id, cls, model, _ in todo:
            bbox = mask_bbox(mask == inst_id)
            match = next((j for j in range(len(gts["cls"])) if j not in used and gts["cls"][j] == cls
                          and np.abs(gts["bboxes"][j] - bbox).sum() <= GT_BOX_TOLERANCE_PX), None)
            if match is None:
                skipped.append((inst_id, "no_gt_match"))
                continue
            used.add(match)
            R, t, s = split_RT(gts["RTs"][match])
            ext = gts["scales"][match] if gts["scales"] is not None else self.model_nocs_extents(model)
            hv = bool(gts["handle"][match]) if gts["handle"] is not None else True
            labels.append(GtInstance(inst_id, cls, model, R, t, s, unit_extents(ext), hv, bbox, "gts"))
        return labels, skipped

    def _recover(self, f, mask, depth, nocs, todo):
        """Poses of ``todo`` instances from the NOCS map and depth (SPD's RANSAC Umeyama),
        cached per frame keyed by the mask / depth / coord files (path, mtime, size)."""
        if not todo:
            return [], []
        if nocs is None:
            return [], [(inst_id, "no_label") for inst_id, *_ in todo]
        ids = sorted(inst_id for inst_id, *_ in todo)
        key = content_key("pose", CACHE_VERSION, RANSAC, f.frame_id, ids, self.K.tolist(),
                          file_stamp(Path(f"{f.prefix}_mask.png"), f.depth, Path(f"{f.prefix}_coord.png")))
        fits = self._poses.get(key)
        disk = self.cache_dir / "poses" / f"{key}.json" if self.cache_dir is not None else None
        if fits is None and disk is not None and disk.is_file():
            fits = json.loads(disk.read_text())
        if fits is None:
            fits = {str(i): recover_pose(f.frame_id, i, mask, depth, nocs, self.K) for i in ids}
            if disk is not None:
                atomic_write_bytes(disk, json.dumps(fits).encode())
        self._poses[key] = fits
        labels, skipped = [], []
        for inst_id, cls, model, hv in todo:
            fit = fits[str(inst_id)]
            if fit["status"] != "ok":
                skipped.append((inst_id, fit["status"]))
                continue
            s = self._metric_scale(model) or fit["s"]  # REAL: SPD keeps the scan's known size
            labels.append(GtInstance(inst_id, cls, model, np.array(fit["R"]), np.array(fit["t"]), float(s),
                                     self.model_nocs_extents(model), hv,
                                     mask_bbox(mask == inst_id), "recovered"))
        return labels, skipped


# -- helpers of the layout modules ----------------------------------------------------------

def unit_extents(v) -> np.ndarray:
    """(3,) extents scaled to unit norm (NOCS extents); a ValueError unless positive."""
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n <= 0:
        raise ValueError(f"NOCS extents {v} must be positive")
    return v / n


# -- layouts ----------------------------------------------------------------------------------

LAYOUTS: dict[str, type[DatasetIndex]] = {}  # filled by the layout modules (register_layout)


def register_layout(cls: type[DatasetIndex]) -> type[DatasetIndex]:
    """Class decorator: make a :class:`DatasetIndex` subclass openable by its ``layout`` name."""
    LAYOUTS[cls.layout] = cls
    return cls


def detect_layout(root: Path, split: str) -> str:
    """Which layout ``root`` holds for ``split``; a ValueError says what was looked for."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: dataset folder does not exist")
    if (root / "manifest.json").is_file():
        return "nocsforge"
    found = [name for name, sub in (("camera25", "CAMERA"), ("real275", "Real"))
             if (root / sub / split).is_dir() or (root.name == sub and (root / split).is_dir())]
    if len(found) == 1:
        return found[0]
    if not found and looks_like_bop(root, split):
        return "bop"
    if len(found) > 1:
        raise ValueError(f"{root}: both CAMERA/{split} and Real/{split} are here; pass layout='camera25' or 'real275'")
    raise ValueError(f"{root}: cannot tell the layout for split {split!r}: expected manifest.json (nocsforge), "
                     f"CAMERA/{split}/ (camera25), Real/{split}/ (real275) or models/models_info.json with "
                     f"{split}/%06d/ scene folders (bop)")


def open_dataset(root, layout: str = "auto", split: str = "train", *, depth: str = "auto",
                 cache_dir=None, max_frames: int | None = None) -> DatasetIndex:
    """List the frames of ``split`` under ``root``. layout: auto | nocsforge | camera25 |
    real275 | bop; depth: auto | composed | object_only (see training.data_config.SourceConfig);
    cache_dir: where recovered poses and sampled model points are kept across runs."""
    if depth not in ("auto", "composed", "object_only"):
        raise ValueError(f"depth must be 'auto', 'composed' or 'object_only', got {depth!r}")
    if layout == "auto":
        layout = detect_layout(root, split)
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected 'auto' or one of {sorted(LAYOUTS)}")
    index = LAYOUTS[layout](Path(root), split, depth=depth, cache_dir=cache_dir)
    if max_frames is not None:
        index.frames = index.frames[:max_frames]
    return index
