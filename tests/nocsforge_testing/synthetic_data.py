"""Tiny frames with exactly known labels, written in the nocsforge, CAMERA25 and REAL275
layouts, for tests (``from nocsforge_testing.synthetic_data import render_frame, write_nocsforge_dataset``).

No renderer: each object is a convex polytope in its NOCS frame (a box, a wedge, an n-gon
prism; tight box centred at the origin, unit diagonal), ray-cast with numpy at a known pose
``X_cam = s R X_nocs + t`` (OpenCV camera, pixel centres at integer coordinates), in front of a
flat background plane ``z = plane_z``. Depth and NOCS at every pixel are exact before the
files quantise them (mm, 8 bit). Hand-written because it is the ground truth the readers are
checked against: it must not share code with them.

The writers follow the NOCS release (Wang et al., CVPR 2019) and SPD's preprocessed labels
(Tian et al., ECCV 2020). ``write_camera25_dataset`` reproduces
the released data's quirks on purpose (z-flipped ``model.obj``, SPD's re-centred mug labels,
object-only ``_depth.png``) and ``write_real275_dataset`` optionally the legacy 3-channel depth,
so the readers' handling of each is tested; nocsforge data must never contain those.
"""
from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from nocsforge_core.camera25 import portable_pickle
from nocsforge_core.categories import BY_ID, CAMERA_K
from nocsforge_core.geometry import make_RT

DISTRACTOR_SYNSET = "00000000"
SPD_MUG_SHIFT = np.array([0.1, 0.0, 0.0])  # stands in for SPD's per-mug re-centring shift
SPD_MUG_SCALE = 0.9  # and its re-normalisation factor


def shape_vertices(shape: str, extents) -> np.ndarray:
    """(V, 3) vertices of ``shape`` ("box", "wedge", "prism<n>" e.g. "prism24") in the NOCS
    frame, scaled per axis so that its tight box is centred with exactly ``extents``."""
    if shape == "box":
        v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    elif shape == "wedge":  # triangle in y-z extruded along x: asymmetric in y and z
        v = np.array([[x, y, z] for x in (-1, 1) for (y, z) in ((-1, -1), (-1, 1), (1, -1))], float)
    elif shape.startswith("prism"):  # n-gon about +y (a cylinder stand-in)
        n = int(shape[5:])
        a = 2 * np.pi * np.arange(n) / n
        ring = np.stack([np.cos(a), np.sin(a)], 1)
        v = np.array([[c, y, s] for y in (-1, 1) for c, s in ring], float)
    else:
        raise ValueError(f"unknown fixture shape {shape!r}; expected box, wedge or prism<n>")
    lo, hi = v.min(0), v.max(0)
    return (v - (lo + hi) / 2) / (hi - lo) * np.asarray(extents, float)


@dataclass
class FixtureObject:
    """One object at a known pose. ``extents`` are normalised to unit norm (NOCS)."""

    inst_id: int
    cls_id: int
    model_id: str
    shape: str
    extents: np.ndarray
    R: np.ndarray
    t: np.ndarray
    s: float
    handle_visible: bool = True
    synset: str | None = None

    def __post_init__(self):
        e = np.asarray(self.extents, float)
        self.extents = e / np.linalg.norm(e)
        self.R, self.t = np.asarray(self.R, float), np.asarray(self.t, float)
        if self.synset is None:
            self.synset = BY_ID[self.cls_id].synset if self.cls_id else DISTRACTOR_SYNSET
        self.vertices = shape_vertices(self.shape, self.extents)
        eq = np.round(ConvexHull(self.vertices).equations, 9)
        self.planes = np.unique(eq, axis=0)  # (F, 4): n . x + c <= 0 inside

    def mesh(self) -> trimesh.Trimesh:
        return trimesh.convex.convex_hull(self.vertices)


@dataclass
class FixtureFrame:
    """Exact images of one frame: depth_m composed (objects over the plane), object_depth_m
    (objects only, CAMERA's original ``_depth.png``), mask uint8 (255 background), nocs
    (H, W, 3) float64 (0 off objects), rgb uint8 RGB, visible pixel count per inst_id."""

    objects: list[FixtureObject]
    K: np.ndarray
    rgb: np.ndarray
    depth_m: np.ndarray
    object_depth_m: np.ndarray
    mask: np.ndarray
    nocs: np.ndarray
    pixels: dict[int, int] = field(default_factory=dict)


def _cast(obj: FixtureObject, K: np.ndarray, width: int, height: int):
    """Depth (H, W) of the first hit (inf = miss) and NOCS (H, W, 3) at it (Cyrus-Beck)."""
    depth = np.full((height, width), np.inf)
    nocs = np.zeros((height, width, 3))
    corners = obj.s * shape_vertices("box", obj.extents) @ obj.R.T + obj.t
    if np.any(corners[:, 2] <= 1e-3):
        raise ValueError(f"object {obj.inst_id} is not in front of the camera")
    uv = (corners @ K.T)[:, :2] / corners[:, 2:3]
    c0, r0 = np.clip(np.floor(uv.min(0)).astype(int) - 1, 0, None)
    c1, r1 = np.minimum(np.ceil(uv.max(0)).astype(int) + 2, [width, height])
    if c0 >= c1 or r0 >= r1:
        return depth, nocs
    rr, cc = np.mgrid[r0:r1, c0:c1]
    d = np.stack([(cc - K[0, 2]) / K[0, 0], (rr - K[1, 2]) / K[1, 1], np.ones(rr.shape)], -1).reshape(-1, 3)
    o = -obj.R.T @ obj.t / obj.s  # camera centre in NOCS
    v = d @ obj.R / obj.s  # ray directions in NOCS (camera point = lam * d, z = lam)
    n, c = obj.planes[:, :3], obj.planes[:, 3]
    num = -(n @ o + c)  # (F,)
    den = v @ n.T  # (P, F)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = num / den
    lam_in = np.where(den < 0, ratio, -np.inf).max(1)
    lam_out = np.where(den > 0, ratio, np.inf).min(1)
    parallel_out = ((den == 0) & (num < 0)).any(1)
    hit = (lam_in <= lam_out) & (lam_in > 0) & ~parallel_out
    lam = np.where(hit, lam_in, np.inf)
    depth[r0:r1, c0:c1] = lam.reshape(rr.shape)
    x = o + np.where(hit, lam, 0)[:, None] * v
    nocs[r0:r1, c0:c1] = np.clip(x, -0.5, 0.5).reshape(*rr.shape, 3)
    return depth, nocs


def render_frame(objects: list[FixtureObject], K: np.ndarray = CAMERA_K, width: int = 640, height: int = 480,
                 plane_z: float = 1.5) -> FixtureFrame:
    """Ray-cast ``objects`` over the plane ``z = plane_z`` (metres)."""
    K = np.asarray(K, float)
    ids = [o.inst_id for o in objects]
    if len(set(ids)) != len(ids) or any(not 0 <= i < 255 for i in ids):
        raise ValueError(f"instance ids must be distinct and in 0..254, got {ids}")
    best = np.full((height, width), np.inf)
    owner = np.full((height, width), -1)
    nocs = np.zeros((height, width, 3))
    for k, obj in enumerate(objects):
        dk, nk = _cast(obj, K, width, height)
        closer = dk < best
        best[closer], owner[closer] = dk[closer], k
        nocs[closer] = nk[closer]
    object_depth = np.where(np.isfinite(best), best, 0.0)
    visible = best < plane_z
    mask = np.full((height, width), 255, np.uint8)
    mask[visible] = np.array(ids, np.uint8)[owner[visible]]
    nocs[~visible] = 0.0
    depth = np.where(visible, best, plane_z)
    rr, cc = np.mgrid[0:height, 0:width]
    rgb = np.stack([80 + 40 * ((rr // 16 + cc // 16) % 2), 90 + cc % 50, 70 + rr % 60], -1).astype(np.uint8)
    rgb[visible] = np.round(40 + 200 * (nocs[visible] + 0.5)).astype(np.uint8)
    pixels = {i: int((mask == i).sum()) for i in ids}
    return FixtureFrame(list(objects), K, rgb, depth, object_depth, mask, nocs, pixels)


def demo_objects(variant: int = 0, distractor: bool = True) -> list[FixtureObject]:
    """A bottle, a camera and a mug (handle hidden) at fixed poses, plus a distractor box;
    ``variant`` changes the rotations (seeded)."""
    rng = np.random.default_rng(1000 + variant)
    rot = [Rotation.random(random_state=rng).as_matrix() for _ in range(4)]
    objs = [
        FixtureObject(1, 1, "bottle_a", "prism24", [0.35, 0.9, 0.35], rot[0], [-0.13, 0.02, 0.80], 0.20),
        FixtureObject(2, 3, "camera_a", "wedge", [0.6, 0.5, 0.4], rot[1], [0.12, 0.06, 0.72], 0.15),
        FixtureObject(3, 6, "mug_a", "prism12", [0.5, 0.55, 0.5], rot[2], [0.02, -0.14, 0.92], 0.14,
                      handle_visible=False),
    ]
    if distractor:
        objs.append(FixtureObject(7, 0, "distractor_a", "box", [0.5, 0.5, 0.7], rot[3], [0.25, 0.16, 1.05], 0.18))
    return objs


# -- file writers ---------------------------------------------------------------------------

def _png(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def encode_coord(nocs: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The ``_coord.png`` image in BGR order (as written): RGB = (x+.5, y+.5, .5-z) * 255."""
    code = np.stack([nocs[..., 0] + 0.5, nocs[..., 1] + 0.5, 0.5 - nocs[..., 2]], -1)
    code = np.clip(np.round(code * 255), 0, 255).astype(np.uint8)
    code[mask == 255] = 0
    return np.ascontiguousarray(code[:, :, ::-1])


def to_mm(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


def _bbox(mask: np.ndarray, inst_id: int) -> list[int]:
    rows, cols = np.nonzero(mask == inst_id)
    if len(rows) == 0:
        return [0, 0, 0, 0]
    return [int(rows.min()), int(cols.min()), int(rows.max()) + 1, int(cols.max()) + 1]


def _write_images(prefix: Path, frame: FixtureFrame, depth_mm: np.ndarray | None) -> None:
    _png(Path(f"{prefix}_color.png"), np.ascontiguousarray(frame.rgb[:, :, ::-1]))
    _png(Path(f"{prefix}_mask.png"), frame.mask)
    _png(Path(f"{prefix}_coord.png"), encode_coord(frame.nocs, frame.mask))
    if depth_mm is not None:
        _png(Path(f"{prefix}_depth.png"), depth_mm)


def nocsforge_label(frame: FixtureFrame, include_hidden: bool = True) -> dict:
    """The nocsforge / SPD test-style label of a frame's category objects."""
    objs = [o for o in frame.objects if o.cls_id > 0 and (include_hidden or frame.pixels[o.inst_id] > 0)]
    n = len(objs)
    return {
        "class_ids": np.array([o.cls_id for o in objs], np.int64),
        "bboxes": np.array([_bbox(frame.mask, o.inst_id) for o in objs], np.int64).reshape(n, 4),
        "scales": np.array([o.s for o in objs], float),
        "rotations": np.array([o.R for o in objs], float).reshape(n, 3, 3),
        "translations": np.array([o.t for o in objs], float).reshape(n, 3),
        "instance_ids": np.array([o.inst_id for o in objs], np.int64),
        "model_list": [o.model_id for o in objs],
        "size": np.array([o.extents for o in objs], float).reshape(n, 3),
        "poses": np.array([make_RT(o.R, o.t, o.s) for o in objs], float).reshape(n, 4, 4),
        "handle_visibility": np.array([int(o.handle_visible) for o in objs], np.int64),
    }


def _camera_meta(frame: FixtureFrame) -> str:
    """``inst_id cls_id synset_id model_id`` per placed object, distractors included."""
    return "".join(f"{o.inst_id} {o.cls_id} {o.synset} {o.model_id}\n" for o in frame.objects)


def _write_model_dir(d: Path, obj: FixtureObject, flip_z: bool = False) -> None:
    d.mkdir(parents=True, exist_ok=True)
    mesh = obj.mesh()
    if flip_z:
        mesh.vertices = mesh.vertices * np.array([1.0, 1.0, -1.0])
    mesh.export(d / "model.obj")
    lo, hi = mesh.bounds
    np.savetxt(d / "bbox.txt", np.stack([hi, lo]), fmt="%.6f")


def write_nocsforge_frame(root: Path, split: str, index: int, frame: FixtureFrame,
                          labels: tuple[str, ...] = ("pkl", "json"), layout: str = "nocsforge") -> Path:
    """Write frame ``index`` of ``split`` as ``nocsforge generate`` does; returns its prefix.
    layout "camera25": object-only ``_depth.png``, composed depth in ``camera_full_depths``."""
    folder, j = f"{index // 10:05d}", f"{index % 10:04d}"
    prefix = Path(root) / split / folder / j
    if layout == "camera25":
        _write_images(prefix, frame, to_mm(frame.object_depth_m))
        _png(Path(root) / "camera_full_depths" / split / folder / f"{j}_composed.png", to_mm(frame.depth_m))
    else:
        _write_images(prefix, frame, to_mm(frame.depth_m))
    lab = nocsforge_label(frame)
    if "pkl" in labels:
        Path(f"{prefix}_label.pkl").write_bytes(pickle.dumps(lab, protocol=4))
    if "json" in labels:
        Path(f"{prefix}_label.json").write_text(
            json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in lab.items()}))
    Path(f"{prefix}_meta.txt").write_text(_camera_meta(frame))
    return prefix


def write_nocsforge_dataset(root: Path, splits: dict[str, list[FixtureFrame]], seed: int = 0,
                            labels: tuple[str, ...] = ("pkl", "json"), layout: str = "nocsforge") -> Path:
    """``root/manifest.json``, ``root/{split}/...`` and ``root/obj_models/{split}/...``."""
    root = Path(root)
    first = next(f for frames in splits.values() for f in frames)
    K = first.K
    h, w = first.mask.shape
    for split, frames in splits.items():
        for i, fr in enumerate(frames):
            write_nocsforge_frame(root, split, i, fr, labels, layout)
            for o in fr.objects:
                _write_model_dir(root / "obj_models" / split / o.synset / o.model_id, o)
    manifest = {"format": "nocsforge", "version": 1, "layout": layout, "seed": seed, "width": w, "height": h,
                "intrinsics": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
                "splits": {s: {"frames": len(f), "frames_requested": len(f)} for s, f in splits.items()},
                "scene": {"fixture": True}}
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return root


def write_camera25_dataset(root: Path, frames: list[FixtureFrame], split: str = "train",
                           depth: tuple[str, ...] = ("composed", "object_only"), label: bool = True,
                           gts: bool = False) -> Path:
    """``root/CAMERA/{split}``, ``root/camera_full_depths/{split}`` (when "composed" in
    ``depth``), ``root/obj_models/{split}`` (z-flipped meshes, as released) and SPD train
    ``_label.pkl`` files (mug poses re-centred as SPD's are) when ``label``; NOCS
    ``gts/{split}/results_{split}_%05d_%04d.pkl`` when ``gts``."""
    root = Path(root)
    for i, fr in enumerate(frames):
        folder, j = f"{i // 10:05d}", f"{i % 10:04d}"
        prefix = root / "CAMERA" / split / folder / j
        _write_images(prefix, fr, to_mm(fr.object_depth_m) if "object_only" in depth else None)
        if "composed" in depth:
            _png(root / "camera_full_depths" / split / folder / f"{j}_composed.png", to_mm(fr.depth_m))
        Path(f"{prefix}_meta.txt").write_text(_camera_meta(fr))
        cats = [o for o in fr.objects if o.cls_id > 0 and fr.pixels[o.inst_id] > 0]
        if label:
            ts, ss = [], []
            for o in cats:
                t, s = o.t, o.s
                if o.cls_id == 6:  # SPD: T' = T - s R T0, s' = s / s0 for its re-centred mug model
                    t, s = o.t - o.s * o.R @ SPD_MUG_SHIFT, o.s / SPD_MUG_SCALE
                ts.append(t)
                ss.append(s)
            n = len(cats)
            lab = {"class_ids": np.array([o.cls_id for o in cats], np.int32),
                   "bboxes": np.array([_bbox(fr.mask, o.inst_id) for o in cats], np.int32).reshape(n, 4),
                   "scales": np.array(ss, np.float32),
                   "rotations": np.array([o.R for o in cats], np.float32).reshape(n, 3, 3),
                   "translations": np.array(ts, np.float32).reshape(n, 3),
                   "instance_ids": [o.inst_id for o in cats], "model_list": [o.model_id for o in cats]}
            Path(f"{prefix}_label.pkl").write_bytes(pickle.dumps(lab, protocol=2))
        if gts:
            _write_gts(root / "gts" / split / f"results_{split}_{folder}_{j}.pkl", fr, cats)
        for o in fr.objects:
            _write_model_dir(root / "obj_models" / split / o.synset / o.model_id, o, flip_z=True)
    return root


def _write_gts(path: Path, fr: FixtureFrame, cats: list[FixtureObject]) -> None:
    cats = cats[::-1]  # not in instance order: readers must match by class and box
    n = len(cats)
    d = {"gt_class_ids": np.array([o.cls_id for o in cats], np.int32),
         "gt_bboxes": np.array([_bbox(fr.mask, o.inst_id) for o in cats], np.int32).reshape(n, 4),
         "gt_RTs": np.array([make_RT(o.R, o.t, o.s) for o in cats]).reshape(n, 4, 4),
         "gt_scales": np.array([o.extents for o in cats]).reshape(n, 3),
         "gt_handle_visibility": np.array([int(o.handle_visible) for o in cats], np.int32)}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(d, protocol=2))


def legacy_depth_encoding(depth_mm: np.ndarray) -> np.ndarray:
    """The 3-channel 8-bit depth some released frames use, as cv2 arrays it (BGR order) and
    the NOCS / SPD loaders decode it: ``mm = img[..., 1] * 256 + img[..., 2]``. Test use only:
    nocsforge never writes it."""
    img = np.zeros((*depth_mm.shape, 3), np.uint8)
    img[..., 1] = depth_mm // 256
    img[..., 2] = depth_mm % 256
    return img


def write_real275_dataset(root: Path, frames: list[FixtureFrame], split: str = "test", scene: int = 1,
                          gts: bool = True, legacy_depth: bool = False) -> Path:
    """``root/Real/{split}/scene_N/%04d_*`` (meta ``inst_id cls_id model_name``), models
    ``root/obj_models/real_{split}/<name>.obj`` in metres + ``<name>.txt`` metric extents, and
    NOCS ``gts/real_{split}/results_real_{split}_scene_N_%04d.pkl`` when ``gts``."""
    root = Path(root)
    scales: dict[str, float] = {}
    for i, fr in enumerate(frames):
        prefix = root / "Real" / split / f"scene_{scene}" / f"{i:04d}"
        mm = to_mm(fr.depth_m)
        _write_images(prefix, fr, legacy_depth_encoding(mm) if legacy_depth else mm)
        Path(f"{prefix}_meta.txt").write_text("".join(f"{o.inst_id} {o.cls_id} {o.model_id}\n" for o in fr.objects))
        cats = [o for o in fr.objects if o.cls_id > 0 and fr.pixels[o.inst_id] > 0]
        if gts:
            _write_gts(root / "gts" / f"real_{split}" / f"results_real_{split}_scene_{scene}_{i:04d}.pkl", fr, cats)
        for o in fr.objects:
            if scales.setdefault(o.model_id, o.s) != o.s:
                raise ValueError(f"REAL model {o.model_id} is one physical object with one scale, "
                                 f"got {scales[o.model_id]} and {o.s}")
            d = root / "obj_models" / f"real_{split}"
            d.mkdir(parents=True, exist_ok=True)
            mesh = o.mesh()
            mesh.vertices = mesh.vertices * o.s
            mesh.export(d / f"{o.model_id}.obj")
            np.savetxt(d / f"{o.model_id}.txt", (o.s * o.extents)[None], fmt="%.8f")
    return root


def write_real275_release_extras(root: Path, frames: list[FixtureFrame], split: str = "train", scene: int = 1,
                                 n_points: int = 1024) -> dict[str, tuple[np.ndarray, float]]:
    """What SPD's preprocessing and the HS-Pose / GPV-Pose loaders open beside the REAL275
    frames (write those with ``write_real275_dataset``): ``obj_models/real_{split}.pkl``
    (model name -> ``n_points`` surface points in NOCS units, mugs re-centred on the body),
    ``obj_models/mug_meta.pkl`` (mug name -> ``[shift, scale]``) by SPD's rule for scanned
    mugs (``shift_x = (min z - max z) / 2 - min x``, ``scale = 1 / ||2 max|p + shift|||``),
    and ``Real/{split}/mug_handle.pkl`` (``scene_N_res`` -> frame id -> 0 / 1, the handle's
    visibility), pickled as numpy 1.x reads them (the public code runs on numpy 1.23).
    Returns the mug_meta written."""
    root = Path(root)
    rng = np.random.default_rng(7)
    points, mug_meta, handles = {}, {}, {}
    for i, fr in enumerate(frames):
        for o in fr.objects:
            if o.cls_id == 0 or o.model_id in points:
                continue
            p = trimesh.sample.sample_surface(o.mesh(), n_points, seed=int(rng.integers(1 << 31)))[0]
            if o.cls_id == 6:
                shift = np.array([(p[:, 2].min() - p[:, 2].max()) / 2 - p[:, 0].min(), 0.0, 0.0])
                scale = 1 / np.linalg.norm(2 * np.abs(p + shift).max(0))
                p = (p + shift) * scale
                mug_meta[o.model_id] = [shift, float(scale)]
            points[o.model_id] = p.astype(np.float32)
        mug = [o for o in fr.objects if o.cls_id == 6]
        if mug:
            handles.setdefault(f"scene_{scene}_res", {})[i] = int(mug[0].handle_visible)
    (root / "obj_models").mkdir(parents=True, exist_ok=True)
    (root / "obj_models" / f"real_{split}.pkl").write_bytes(portable_pickle(points))
    (root / "obj_models" / "mug_meta.pkl").write_bytes(portable_pickle(mug_meta))
    (root / "Real" / split).mkdir(parents=True, exist_ok=True)
    (root / "Real" / split / "mug_handle.pkl").write_bytes(portable_pickle(handles))
    return mug_meta
