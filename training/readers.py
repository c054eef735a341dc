"""Frame readers for the three layouts training reads: nocsforge, CAMERA25 and REAL275.

``open_dataset(root, layout, split)`` lists the frames of one split and returns a
:class:`DatasetIndex`; ``index.read(i)`` decodes frame ``i`` into a :class:`FrameRecord`
(images plus one :class:`InstanceLabel` per labelled category instance).

Formats (../shared/reference/nocs-format.md; NOCS, Wang et al., CVPR 2019; SPD, Tian et al.,
ECCV 2020):
- Images: ``_color.png`` RGB (read BGR, reversed); ``_mask.png`` read as
  ``cv2.imread(p)[:, :, 2]``, 255 background; ``_depth.png`` uint16 mm, 0 = none (the legacy
  3-channel encoding is read exactly as the NOCS / SPD loaders do: ``img[:, :, 1] * 256 +
  img[:, :, 2]`` on cv2's BGR array, 32001 -> 0; it is never written); ``_coord.png`` NOCS map
  decoded ``img[:, :, ::-1] / 255``, third channel ``1 - c``, minus 0.5.
- Poses, first source that exists: the per-frame label file (nocsforge ``_label.json`` /
  ``_label.pkl``, SPD's ``_label.pkl``); the NOCS ``gts/{val,real_test}/results_*.pkl`` matched
  to the mask's instances by class and box (SPD's rule: same class, L1 box distance <= 5 px);
  else recovery from the NOCS map and depth by Umeyama inside SPD's RANSAC (cached on disk).
- Frames: camera ``X_cam = s R X_nocs + t`` (OpenCV camera frame, metres); NOCS frame +y up,
  front -z, tight box centred, unit diagonal. Ids are 1-based (``nocsforge.categories``).

Known traps handled here: CAMERA's ``model.obj`` must be z-flipped to agree with its poses and
NOCS maps; SPD's label files re-centre mug models (their mug poses are not those of the NOCS
map), so mug poses from SPD files are re-derived from the NOCS map; REAL's ``_norm.obj`` is in
metres and is divided by the diagonal of ``_norm.txt``.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import trimesh

from nocsforge.camera25 import (FRAMES_PER_FOLDER, MetaLine, load_gts, load_label, load_pickle, mask_bbox,  # noqa: F401
                                read_color, read_depth_m, read_mask, read_meta, read_nocs)
from nocsforge.categories import CAMERA_K, MUG_ID, REAL_K
from nocsforge.files import atomic_write, content_key, file_stamp, stable_seed
from nocsforge.geometry import back_project, split_RT, umeyama
from training.data_config import DepthMode, Layout, SourceConfig  # noqa: F401  (re-exported)

CACHE_VERSION = 1
# SPD drops this CAMERA mug from training: its model is broken (preprocess/pose_data.py).
EXCLUDED_CAMERA_MODELS = frozenset({"b9be7cfe653740eb7633a2dd89cec754"})
GT_BOX_TOLERANCE_PX = 5  # SPD: a gts entry matches an instance of its class within 5 px (L1)
# SPD's RANSAC (lib/align.py): 5-point samples, inlier threshold 0.1 x source diameter x
# sample scale, <= 128 iterations, stop at 99 % confidence, fail below 10 % inliers.
RANSAC = {"sample_size": 5, "threshold_ratio": 0.1, "max_iter": 128, "confidence": 0.99, "min_inlier_ratio": 0.1}


@dataclass
class InstanceLabel:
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
    instances: list[InstanceLabel]
    skipped: list[tuple[int, str]] = field(default_factory=list)


# -- pose recovery ------------------------------------------------------------------------

def ransac_umeyama(source: np.ndarray, target: np.ndarray, rng: np.random.Generator, *,
                   sample_size: int = 5, threshold_ratio: float = 0.1, max_iter: int = 128,
                   confidence: float = 0.99, min_inlier_ratio: float = 0.1):
    """Robust similarity ``target ~ s R source + t`` (SPD's ``estimateSimilarityTransform``).

    source: (M, 3) NOCS points; target: (M, 3) camera points (m). Inlier threshold
    ``threshold_ratio * diameter(source) * s_sample`` (so it is in target units), then a refit
    on the best hypothesis' inliers. Returns ``(s, R, t, inliers (M,) bool)`` or None when no
    hypothesis reaches ``min_inlier_ratio``. Differences from SPD, both fixes: samples are
    drawn without replacement, and the stopping rule counts the current iteration.
    """
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    m = len(src)
    if m < sample_size or src.shape != dst.shape:
        raise ValueError(f"ransac_umeyama needs two (M>={sample_size}, 3) arrays, got {src.shape}, {dst.shape}")
    diameter = 2.0 * np.linalg.norm(src - src.mean(0), axis=1).max()
    best_ratio, best = 0.0, None
    for it in range(max_iter):
        idx = rng.choice(m, sample_size, replace=False)
        s, R, t = umeyama(src[idx], dst[idx])
        inliers = np.linalg.norm(dst - (s * src @ R.T + t), axis=1) < threshold_ratio * diameter * s
        ratio = inliers.mean()
        if ratio > best_ratio:
            best_ratio, best = ratio, inliers
        if 1.0 - (1.0 - best_ratio**sample_size) ** (it + 1) > confidence:
            break
    if best is None or best_ratio < min_inlier_ratio or best.sum() < 3:
        return None
    s, R, t = umeyama(src[best], dst[best])
    return s, R, t, best


# -- the index ----------------------------------------------------------------------------

@dataclass
class _Frame:
    frame_id: str
    prefix: Path  # ".../%04d" : files are prefix + "_color.png" ...
    depth: Path


class DatasetIndex:
    """The frames of one split of one dataset. ``len(index)``, ``index.frame_ids``,
    ``index.read(i)``, ``index.model_points(model_id, n)``; ``index.missing`` lists frames
    skipped because a file was missing (the CAMERA loaders' rule)."""

    layout: ClassVar[str] = ""
    spd_labels: ClassVar[bool] = False  # label files come from SPD's preprocessing
    _emulate_object_only = False

    def __init__(self, root: Path, split: str, *, depth: str, cache_dir: Path | None, K: np.ndarray):
        self.root = Path(root)
        self.split = split
        self.depth = depth  # resolved: "composed" | "object_only"
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.K = np.asarray(K, dtype=np.float64)
        self.frames: list[_Frame] = []
        self.missing: list[str] = []
        self._models: dict[tuple[str, int], np.ndarray] = {}
        self._poses: dict[str, dict] = {}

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
        if ok and all(f"{j}_{x}" in names for x in _FRAME_FILES):
            self.frames.append(_Frame(fid, prefix, dpath))
        else:
            self.missing.append(fid)

    def _label_path(self, f: _Frame) -> Path | None:
        p = Path(f"{f.prefix}_label.pkl")
        return p if p.is_file() else None

    def _gts_path(self, f: _Frame) -> Path | None:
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

    def read(self, i: int, *, rgb: bool = True) -> FrameRecord:
        if not 0 <= i < len(self.frames):
            raise IndexError(f"frame {i} out of range for {len(self.frames)} frames of {self.root} ({self.split})")
        f = self.frames[i]
        mask = read_mask(Path(f"{f.prefix}_mask.png"))
        depth = read_depth_m(f.depth)
        if depth.shape != mask.shape:
            raise ValueError(f"{f.depth}: depth is {depth.shape}, mask {mask.shape}; expected one size")
        if self._emulate_object_only:  # CAMERA's object-only depth = composed depth on object pixels
            depth = np.where(mask != 255, depth, np.float32(0))
        coord = Path(f"{f.prefix}_coord.png")
        nocs = read_nocs(coord) if coord.is_file() else None
        if nocs is not None and nocs.shape[:2] != mask.shape:
            raise ValueError(f"{coord}: NOCS map is {nocs.shape[:2]}, mask {mask.shape}; expected one size")
        color = read_color(Path(f"{f.prefix}_color.png")) if rgb else None
        if color is not None and color.shape[:2] != mask.shape:
            raise ValueError(f"{f.prefix}_color.png: image is {color.shape[:2]}, mask {mask.shape}")
        meta = read_meta(Path(f"{f.prefix}_meta.txt"))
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

    # labels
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
            labels.append(InstanceLabel(inst_id, cls, model, lab["R"][j], lab["t"][j], float(lab["s"][j]),
                                        _unit(ext), hv, np.asarray(bbox, np.int64), "label"))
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
            labels.append(InstanceLabel(inst_id, cls, model, R, t, s, _unit(ext), hv, bbox, "gts"))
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
            fits = {str(i): self._fit(f, i, mask, depth, nocs) for i in ids}
            if disk is not None:
                blob = json.dumps(fits).encode()
                atomic_write(disk, lambda fh: fh.write(blob))
        self._poses[key] = fits
        labels, skipped = [], []
        for inst_id, cls, model, hv in todo:
            fit = fits[str(inst_id)]
            if fit["status"] != "ok":
                skipped.append((inst_id, fit["status"]))
                continue
            s = self._metric_scale(model) or fit["s"]  # REAL: SPD keeps the scan's known size
            labels.append(InstanceLabel(inst_id, cls, model, np.array(fit["R"]), np.array(fit["t"]), float(s),
                                        self.model_nocs_extents(model), hv,
                                        mask_bbox(mask == inst_id), "recovered"))
        return labels, skipped

    def _fit(self, f, inst_id, mask, depth, nocs) -> dict:
        pts, rc = back_project(depth, self.K, mask == inst_id)
        if len(pts) < RANSAC["sample_size"]:
            return {"status": "few_points"}
        rng = np.random.default_rng(stable_seed("ransac", f.frame_id, inst_id))
        fit = ransac_umeyama(nocs[rc[:, 0], rc[:, 1]], pts, rng, **RANSAC)
        if fit is None:
            return {"status": "pose_recovery_failed"}
        s, R, t, inl = fit
        return {"status": "ok", "s": s, "R": R.tolist(), "t": t.tolist(), "inlier_ratio": float(inl.mean())}


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n <= 0:
        raise ValueError(f"NOCS extents {v} must be positive")
    return v / n


def _listdir(d: Path) -> set[str]:
    try:
        return set(os.listdir(d))
    except FileNotFoundError:
        return set()


_FRAME_FILES = ("color.png", "mask.png", "meta.txt")


class _ObjModelsMixin:
    """``obj_models/<split>/<synset>/<model_id>/{model.obj,bbox.txt}`` (CAMERA, nocsforge)."""

    models_dir: Path
    _model_dirs: dict[str, Path] | None = None

    def _model_dir(self, model_id: str) -> Path:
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
        return self._model_dirs[model_id]

    def _mesh_path(self, model_id: str) -> Path:
        p = self._model_dir(model_id) / "model.obj"
        if not p.is_file():
            raise FileNotFoundError(f"{p}: model mesh missing")
        return p

    def model_nocs_extents(self, model_id: str) -> np.ndarray:
        bbox = self._model_dir(model_id) / "bbox.txt"
        if bbox.is_file():
            b = np.loadtxt(bbox, dtype=np.float64)
            if b.shape != (2, 3):
                raise ValueError(f"{bbox}: expected 2 rows x 3 (max corner, min corner), got shape {b.shape}")
            return _unit(np.abs(b[0] - b[1]))
        return _unit(trimesh.load(self._mesh_path(model_id), force="mesh", process=False).extents)


class NocsforgeIndex(_ObjModelsMixin, DatasetIndex):
    """``DIR/manifest.json`` + ``DIR/{split}/%05d/%04d_*`` + ``DIR/obj_models/{split}/...``
    (+ ``DIR/camera_full_depths/{split}`` when generated with ``--layout camera25``). Models,
    NOCS maps and labels agree directly: no z-flip, no mug re-centring."""

    layout = "nocsforge"

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None):
        manifest_path = Path(root) / "manifest.json"
        man = _load_manifest(manifest_path)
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
            names = listing.setdefault((self.root, folder), _listdir(self.root / split / f"{folder:05d}"))
            fid = f"{split}/{folder:05d}/{j:04d}"
            prefix = self.root / split / f"{folder:05d}" / f"{j:04d}"
            if from_full:
                full_names = listing.setdefault((full, folder), _listdir(full / f"{folder:05d}"))
                self._list_frame(fid, prefix, names, full / f"{folder:05d}", full_names)
            else:
                self._list_frame(fid, prefix, names)

    def _label_path(self, f: _Frame) -> Path | None:
        for name in ("label.json", "label.pkl"):  # JSON first: no unpickling needed
            p = Path(f"{f.prefix}_{name}")
            if p.is_file():
                return p
        return None

    def frame_files(self, i: int) -> list[Path]:
        return super().frame_files(i) + [self.manifest_path]  # K comes from the manifest


class Camera25Index(_ObjModelsMixin, DatasetIndex):
    """``ROOT/CAMERA/{split}/%05d/%04d_*``; composed depth in
    ``ROOT/camera_full_depths/{split}/%05d/%04d_composed.png``; models in
    ``ROOT/obj_models/{split}`` (z-flipped against the poses, as released)."""

    layout = "camera25"
    spd_labels = True

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None):
        data_root, cam = _sub_root(Path(root), "CAMERA")
        full = data_root / "camera_full_depths" / split
        if depth == "auto":
            depth = "composed" if full.is_dir() else "object_only"
        if depth == "composed" and not full.is_dir():
            raise FileNotFoundError(f"depth='composed' needs {full}/%05d/%04d_composed.png (camera_full_depths); "
                                    f"use depth='object_only' to read CAMERA's _depth.png")
        super().__init__(data_root, split, depth=depth, cache_dir=cache_dir, K=CAMERA_K)
        self.models_dir = data_root / "obj_models" / split
        self._gts = _index_gts(data_root / "gts" / split, r"(\d{5})_(\d{4})\.pkl$")
        split_dir = _split_dir(cam, split, "CAMERA")
        for folder in sorted((d for d in os.listdir(split_dir) if d.isdigit()), key=int):
            names = _listdir(split_dir / folder)
            full_names = _listdir(full / folder) if depth == "composed" else set()
            for j in range(FRAMES_PER_FOLDER):
                fid = f"CAMERA/{split}/{folder}/{j:04d}"
                prefix = split_dir / folder / f"{j:04d}"
                self._list_frame(fid, prefix, names, full / folder if depth == "composed" else None, full_names)

    def _gts_path(self, f: _Frame) -> Path | None:
        return self._gts.get((f.prefix.parent.name, f.prefix.name))

    def _mesh_to_nocs(self, points, model_id):
        return points * np.array([1.0, 1.0, -1.0])  # CAMERA meshes are z-flipped (Unity export)

    def _excluded(self, model_id: str) -> bool:
        return model_id in EXCLUDED_CAMERA_MODELS


class Real275Index(DatasetIndex):
    """``ROOT/Real/{train,test}/scene_N/%04d_*``; models ``ROOT/obj_models/real_{split}/
    <name>_norm.obj`` (metres) + ``.txt`` (metric extents); ``ROOT/gts/real_test``."""

    layout = "real275"
    spd_labels = True

    def __init__(self, root: Path, split: str, *, depth: str = "auto", cache_dir=None):
        if depth == "object_only":
            raise ValueError("REAL275 has only sensor depth; depth='object_only' is not available (use 'auto')")
        data_root, real = _sub_root(Path(root), "Real")
        super().__init__(data_root, split, depth="composed", cache_dir=cache_dir, K=REAL_K)
        self.models_dir = data_root / "obj_models" / f"real_{split}"
        self._gts = _index_gts(data_root / "gts" / f"real_{split}", r"(scene_\d+)_(\d{4})\.pkl$")
        split_dir = _split_dir(real, split, "Real")
        scenes = [d for d in os.listdir(split_dir) if re.fullmatch(r"scene_\d+", d)]
        for scene in sorted(scenes, key=lambda s: int(s[6:])):
            names = _listdir(split_dir / scene)
            ids = sorted({int(n[:4]) for n in names if re.fullmatch(r"\d{4}_color\.png", n)})
            for j in ids:
                fid = f"Real/{split}/{scene}/{j:04d}"
                prefix = split_dir / scene / f"{j:04d}"
                if all(f"{j:04d}_{x}" in names for x in _FRAME_FILES + ("depth.png",)):
                    self.frames.append(_Frame(fid, prefix, Path(f"{prefix}_depth.png")))
                else:
                    self.missing.append(fid)

    def _gts_path(self, f: _Frame) -> Path | None:
        return self._gts.get((f.prefix.parent.name, f.prefix.name))

    def _model_file(self, model_id: str, ext: str) -> Path:
        for name in (f"{model_id}{ext}", f"{model_id}_norm{ext}"):
            if (self.models_dir / name).is_file():
                return self.models_dir / name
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
        return _unit(self._metric_extents(model_id))

    def _metric_scale(self, model_id: str) -> float | None:
        return float(np.linalg.norm(self._metric_extents(model_id)))

    def _mesh_to_nocs(self, points, model_id):
        return points / np.linalg.norm(self._metric_extents(model_id))  # metric mesh -> unit diagonal


def _sub_root(root: Path, name: str) -> tuple[Path, Path]:
    """(data root, data root / name) for a root that is either the data folder or ``name``."""
    if (root / name).is_dir():
        return root, root / name
    if root.name == name and root.is_dir():
        return root.parent, root
    raise FileNotFoundError(f"{root}: expected a folder {name}/ inside it (or {root} to be {name}/ itself)")


def _split_dir(base: Path, split: str, what: str) -> Path:
    d = base / split
    if not d.is_dir():
        have = sorted(p.name for p in base.iterdir() if p.is_dir())
        raise FileNotFoundError(f"{d}: no {what} split {split!r}; found splits {have}")
    return d


def _index_gts(gts_dir: Path, pattern: str) -> dict[tuple[str, str], Path]:
    out = {}
    if gts_dir.is_dir():
        for name in os.listdir(gts_dir):
            m = re.search(pattern, name)
            if name.startswith("results_") and m:
                out[(m.group(1), m.group(2))] = gts_dir / name
    return out


def _load_manifest(path: Path) -> dict:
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


LAYOUTS: dict[str, type[DatasetIndex]] = {"nocsforge": NocsforgeIndex, "camera25": Camera25Index,
                                          "real275": Real275Index}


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
    if len(found) > 1:
        raise ValueError(f"{root}: both CAMERA/{split} and Real/{split} are here; pass layout='camera25' or 'real275'")
    raise ValueError(f"{root}: cannot tell the layout for split {split!r}: expected manifest.json (nocsforge), "
                     f"CAMERA/{split}/ (camera25) or Real/{split}/ (real275)")


def open_dataset(root, layout: str = "auto", split: str = "train", *, depth: str = "auto",
                 cache_dir=None, max_frames: int | None = None) -> DatasetIndex:
    """List the frames of ``split`` under ``root``. layout: auto | nocsforge | camera25 |
    real275; depth: auto | composed | object_only (see :class:`SourceConfig`); cache_dir:
    where recovered poses and sampled model points are kept across runs."""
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
