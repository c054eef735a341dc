"""The CAMERA25 / REAL275 on-disk format: one definition used by the writer, ``inspect``,
``preview`` and the training readers.

Layout (NOCS, Wang et al., CVPR 2019; SPD, Tian et al., ECCV 2020):
``FRAMES/{split}/%05d/%04d_{color,coord,depth,mask}.png``, ``_meta.txt``, SPD-style
``_label.pkl`` (nocsforge also writes its ``_label.json`` twin), 10 frames per folder, with
``FRAMES`` = ``ROOT`` in the nocsforge layout and ``ROOT/CAMERA`` in the camera25 layout (as
the release unpacks, :func:`frames_root`); ``ROOT/obj_models/{split}/<synset>/<model_id>/``
``model.obj`` + ``bbox.txt`` in both.

Two conventions (the camera25 layout is the one the field's code reads unchanged):
- nocsforge: ``model.obj`` in the NOCS frame (the map, the pose and the file agree directly),
  mug labels on the tight box, ``_label.pkl`` as this numpy pickles it.
- camera25: ``model.obj`` positions only and z-mirrored against the NOCS map and poses, as the
  released CAMERA (ShapeNet) models are (SPD flips z when it samples them); mug labels
  re-centred on the body as SPD's ``mug_meta`` does (:func:`mug_recentre`,
  ``obj_models/mug_meta.pkl``); label pickles typed as SPD writes them and readable by numpy 1.x
  and 2.x (:func:`portable_pickle`).

Encodings:
- ``_color.png``: 8-bit RGB (stored BGR by OpenCV).
- ``_coord.png``: NOCS map, ``(x + 0.5, y + 0.5, 0.5 - z) * 255`` in RGB order, background 0;
  the loaders decode ``img[:, :, ::-1] / 255``, third channel ``1 - c``, minus 0.5.
- ``_depth.png``: uint16 millimetres, 0 = no measurement (the legacy 3-channel encoding is
  read as the NOCS / SPD ``load_depth`` does: ``img[:, :, 1] * 256 + img[:, :, 2]`` on cv2's
  BGR array, 32001 -> 0; it is never written).
- ``_mask.png``: instance ids, 255 background, read as ``cv2.imread(p)[:, :, 2]``.
- ``_meta.txt``: ``inst_id cls_id synset model_id`` per placed object (REAL: ``inst_id cls_id
  model_name``); distractors have cls_id 0.
- labels: class_ids, bboxes (y1, x1, y2, x2, exclusive max), scales (box diagonal, m),
  rotations (NOCS -> OpenCV camera), translations (m), instance_ids, model_list, size (NOCS
  extents), poses (4x4 with s folded in), handle_visibility.
- ``bbox.txt``: the max corner row, then the min corner row of the model's NOCS box.

Past 500 lines on purpose: the format is one contract (naming, encodings, labels, both layouts'
model and mug conventions, the portable pickle), and a reader of either layout finds all of it
here.
"""
from __future__ import annotations

import io
import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core import safe_pickle
from nocsforge_core.files import to_jsonable
from nocsforge_core.geometry import make_RT, split_RT

MUG_CLASS_ID = 6
MUG_SYNSET = "03797390"
FRAMES_PER_FOLDER = 10  # CAMERA25: frame i -> folder i // 10, file i % 10
SPLITS = ("train", "val")
LABEL_KEYS = ("class_ids", "bboxes", "scales", "rotations", "translations", "instance_ids", "model_list",
              "size", "poses", "handle_visibility")


# -- naming ------------------------------------------------------------------------------

def frames_root(root: Path, layout: str = "nocsforge") -> Path:
    """The folder holding ``{split}/%05d/%04d_*``: ``root`` (nocsforge layout), ``root/CAMERA``
    (camera25 layout). A camera25 dataset written before the ``CAMERA/`` level (``root/train``
    or ``root/val`` there, no ``root/CAMERA``) keeps its frames at ``root``."""
    root = Path(root)
    if layout != "camera25":
        return root
    if not (root / "CAMERA").is_dir() and any((root / s).is_dir() for s in SPLITS):
        return root
    return root / "CAMERA"


def frame_prefix(root: Path, split: str, index: int, layout: str = "nocsforge") -> Path:
    """``FRAMES/split/%05d/%04d`` for frame ``index`` (``FRAMES``: :func:`frames_root`);
    files are ``f"{prefix}_color.png"`` etc."""
    return frames_root(root, layout) / split / f"{index // FRAMES_PER_FOLDER:05d}" / f"{index % FRAMES_PER_FOLDER:04d}"


def frame_done(root: Path, split: str, index: int, layout: str = "nocsforge") -> bool:
    """A frame is finished when its ``_meta.txt`` exists (the writer renames it last)."""
    return Path(f"{frame_prefix(root, split, index, layout)}_meta.txt").is_file()


def camera_convention(root: Path, layout: str) -> bool:
    """True when the dataset's models and mug labels follow the CAMERA release
    (z-mirrored ``model.obj``, SPD's mug labels): the camera25 layout with its ``CAMERA/``
    level. Older camera25 datasets (no ``CAMERA/``) kept nocsforge's conventions."""
    return layout == "camera25" and frames_root(root, layout).name == "CAMERA"


def composed_depth_path(root: Path, split: str, index: int) -> Path:
    """Where the original-release layout keeps composed depth (``camera_full_depths``)."""
    return (Path(root) / "camera_full_depths" / split / f"{index // FRAMES_PER_FOLDER:05d}"
            / f"{index % FRAMES_PER_FOLDER:04d}_composed.png")


def model_dir(root: Path, split: str, synset: str, model_id: str) -> Path:
    """``root/obj_models/split/synset/model_id``: holds ``model.obj`` and ``bbox.txt``."""
    return Path(root) / "obj_models" / split / synset / model_id


# -- image encodings ---------------------------------------------------------------------

def encode_coord(nocs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """NOCS (H, W, 3) in [-0.5, 0.5] -> the (H, W, 3) uint8 ``_coord.png`` image in RGB order:
    ``(x + 0.5, y + 0.5, 0.5 - z) * 255``, 0 where not ``valid``."""
    img = np.empty(nocs.shape, dtype=np.float64)
    img[..., 0] = nocs[..., 0] + 0.5
    img[..., 1] = nocs[..., 1] + 0.5
    img[..., 2] = 0.5 - nocs[..., 2]
    out = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    out[~valid] = 0
    return out


def decode_coord(img_rgb: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_coord` (the NOCS / SPD loader rule) for RGB-order (H, W, 3)
    uint8 input; float64 NOCS (background decodes to (-0.5, -0.5, 0.5))."""
    c = img_rgb.astype(np.float64) / 255.0
    c[..., 2] = 1.0 - c[..., 2]
    return c - 0.5


def to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres (rounded; 0 stays 0, beyond 65.535 m clipped)."""
    return np.clip(np.round(np.asarray(depth_m, dtype=np.float64) * 1000.0), 0, 65535).astype(np.uint16)


def decode_depth_mm(img: np.ndarray, where: str = "depth") -> np.ndarray:
    """(H, W) uint16 mm from a decoded ``_depth.png``: uint16 as is, or the legacy 3-channel
    8-bit encoding; ``where`` names the file in the error."""
    if img.ndim == 2 and img.dtype == np.uint16:
        return img
    if img.ndim == 3 and img.shape[2] >= 3 and img.dtype == np.uint8:
        mm = img[:, :, 1].astype(np.uint16) * 256 + img[:, :, 2].astype(np.uint16)
        mm[mm == 32001] = 0
        return mm
    raise ValueError(f"{where}: depth must be a uint16 single-channel PNG (millimetres) or the "
                     f"3-channel 8-bit encoding, got dtype {img.dtype} shape {img.shape}")


def _imread(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise ValueError(f"{path}: cannot be read as an image (missing or not a PNG)")
    return img


def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""
    return np.ascontiguousarray(_imread(path, cv2.IMREAD_COLOR)[:, :, ::-1])


def read_mask(path: Path) -> np.ndarray:
    """(H, W) uint8 instance ids, 255 background: ``cv2.imread(p)[:, :, 2]`` as the loaders."""
    return np.ascontiguousarray(_imread(path, cv2.IMREAD_COLOR)[:, :, 2])


def read_depth_mm(path: Path) -> np.ndarray:
    """(H, W) uint16 millimetres, 0 = no measurement."""
    return decode_depth_mm(_imread(path, cv2.IMREAD_UNCHANGED), str(path))


def read_depth_m(path: Path) -> np.ndarray:
    """(H, W) float32 metres, 0 = no measurement."""
    return read_depth_mm(path).astype(np.float32) / 1000.0


def read_nocs(path: Path) -> np.ndarray:
    """(H, W, 3) float32 NOCS map (background pixels decode to (-0.5, -0.5, 0.5))."""
    img = _imread(path, cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.float32) / 255.0
    img[..., 2] = 1.0 - img[..., 2]
    return img - 0.5


def mask_bbox(m: np.ndarray) -> np.ndarray | None:
    """(y1, x1, y2, x2) int64 of a boolean (H, W) mask, exclusive max (SPD); None when empty."""
    rows = np.flatnonzero(m.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(m.any(axis=0))
    return np.array([rows[0], cols[0], rows[-1] + 1, cols[-1] + 1], dtype=np.int64)


# -- _meta.txt ---------------------------------------------------------------------------

@dataclass
class MetaLine:
    """One ``_meta.txt`` line: ``synset`` is None in the REAL layout (3 fields)."""

    inst_id: int
    cls_id: int
    model_id: str
    synset: str | None


def parse_meta(text: str, where: str = "_meta.txt") -> list[MetaLine]:
    """``inst_id cls_id synset_id model_id`` (CAMERA, nocsforge) or ``inst_id cls_id
    model_name`` (REAL), one line per placed object, distractors (cls_id 0) included."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) not in (3, 4):
            raise ValueError(f"{where}:{n}: expected 'inst_id cls_id [synset_id] model_id', got {line!r}")
        try:
            inst_id, cls_id = int(f[0]), int(f[1])
        except ValueError:
            raise ValueError(f"{where}:{n}: inst_id and cls_id must be integers, got {line!r}") from None
        out.append(MetaLine(inst_id, cls_id, f[-1], f[2] if len(f) == 4 else None))
    return out


def read_meta(path: Path) -> list[MetaLine]:
    """The lines of a ``_meta.txt`` file (see :func:`parse_meta`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (expected 'inst_id cls_id [synset_id] model_id' lines)") from None
    return parse_meta(text, str(path))


def format_meta(lines: list[MetaLine]) -> str:
    """The text of a ``_meta.txt`` (4-field CAMERA form)."""
    return "".join(f"{m.inst_id} {m.cls_id} {m.synset} {m.model_id}\n" for m in lines)


# -- labels ------------------------------------------------------------------------------

def make_label(class_ids, instance_ids, model_list, bboxes, rotations, translations, scales, size,
               handle_visibility) -> dict:
    """SPD-style label arrays of N category instances (distractors excluded): bboxes (N, 4)
    int64, rotations (N, 3, 3), translations (N, 3) m, scales (N,) m, size (N, 3) NOCS extents,
    poses (N, 4, 4) = ``make_RT(R, t, s)``, handle_visibility (N,) int64."""
    n = len(class_ids)
    R = np.asarray(rotations, dtype=np.float64).reshape(n, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(n, 3)
    s = np.asarray(scales, dtype=np.float64).reshape(n)
    return {
        "class_ids": np.asarray(class_ids, dtype=np.int64).reshape(n),
        "bboxes": np.asarray(bboxes, dtype=np.int64).reshape(n, 4),
        "scales": s,
        "rotations": R,
        "translations": t,
        "instance_ids": np.asarray(instance_ids, dtype=np.int64).reshape(n),
        "model_list": [str(m) for m in model_list],
        "size": np.asarray(size, dtype=np.float64).reshape(n, 3),
        "poses": np.array([make_RT(R[k], t[k], s[k]) for k in range(n)], dtype=np.float64).reshape(n, 4, 4),
        "handle_visibility": np.asarray(handle_visibility, dtype=np.int64).reshape(n),
    }


def label_files(label: dict, portable: bool = False) -> dict[str, bytes]:
    """The bytes of ``label.pkl`` (SPD, protocol 4; ``portable``: :func:`portable_pickle`)
    and its ``label.json`` twin."""
    pkl = portable_pickle(label) if portable else pickle.dumps(label, protocol=4)
    return {"label.pkl": pkl, "label.json": json.dumps(to_jsonable(label), indent=1).encode()}


def spd_label(label: dict, mug_meta: dict[str, tuple[np.ndarray, float]]) -> dict:
    """A :func:`make_label` dict typed as SPD's ``pose_data.py`` writes it, for the camera25
    layout: class_ids, instance_ids and model_list plain Python lists; bboxes int32; scales,
    rotations, translations, size and poses float32; handle_visibility a list. Mugs are
    re-labelled to the body-centred frame of ``mug_meta[model_id] = (shift, scale)`` as SPD
    does: ``t' = t - s R shift``, ``s' = s / scale``, size = the re-centred box
    ``scale * 2 max|p + shift|`` (NOCS units)."""
    R = label["rotations"].astype(np.float64)
    t = label["translations"].astype(np.float64).copy()
    s = label["scales"].astype(np.float64).copy()
    size = label["size"].astype(np.float64).copy()
    cls = [int(c) for c in label["class_ids"]]
    for k, c in enumerate(cls):
        if c == MUG_CLASS_ID:
            shift, scale = mug_meta[label["model_list"][k]][:2]
            t[k] = t[k] - s[k] * R[k] @ np.asarray(shift, np.float64)
            s[k] = s[k] / scale
            size[k] = mug_meta[label["model_list"][k]][2]
    n = len(cls)
    return {
        "class_ids": cls,
        "bboxes": label["bboxes"].astype(np.int32),
        "scales": s.astype(np.float32),
        "rotations": R.astype(np.float32),
        "translations": t.astype(np.float32),
        "instance_ids": [int(i) for i in label["instance_ids"]],
        "model_list": [str(m) for m in label["model_list"]],
        "size": size.astype(np.float32),
        "poses": np.array([make_RT(R[k], t[k], s[k]) for k in range(n)], np.float64).reshape(n, 4, 4).astype(np.float32),
        "handle_visibility": [int(h) for h in label["handle_visibility"]],
    }


def undo_spd_mug(R: np.ndarray, t: np.ndarray, s: float, shift: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    """(t, s) of a mug's tight-box NOCS frame from its SPD (body-centred) label: the inverse
    of the re-labelling in :func:`spd_label`."""
    s0 = float(s) * float(scale)
    return np.asarray(t, np.float64) + s0 * np.asarray(R, np.float64) @ np.asarray(shift, np.float64), s0


_RECONSTRUCT = np.zeros(0).__reduce__()[0]  # numpy's array rebuilder, whatever its module


class _Numpy1Pickler(pickle._Pickler):
    """The pure-Python pickler, naming numpy's array rebuilder by its numpy 1 path: numpy 2
    writes ``numpy._core.multiarray._reconstruct``, which numpy < 1.26 cannot import, while
    numpy 2 still reads ``numpy.core.multiarray._reconstruct`` (kept for old pickles)."""

    def save_global(self, obj, name=None):
        if obj is _RECONSTRUCT:
            self.write(pickle.GLOBAL + b"numpy.core.multiarray\n_reconstruct\n")
            self.memoize(obj)
            return
        super().save_global(obj, name)


def portable_pickle(obj) -> bytes:
    """Pickle bytes of plain containers, Python numbers / strings and numpy arrays that numpy
    1.x and 2.x both read (protocol 3, the arrays through ``numpy.core.multiarray``). numpy
    scalars are refused: they pickle through ``numpy._core`` paths too; pass ``float(x)``."""
    def check(o):
        if isinstance(o, np.generic):
            raise TypeError(f"portable_pickle: numpy scalar {o!r} ({type(o).__name__}); pass a Python number")
        if isinstance(o, np.ndarray) and o.dtype.hasobject:
            raise TypeError("portable_pickle: object arrays are not portable")
        if isinstance(o, dict):
            for k, v in o.items():
                check(k), check(v)
        elif isinstance(o, (list, tuple)):
            for v in o:
                check(v)
    check(obj)
    buf = io.BytesIO()
    _Numpy1Pickler(buf, protocol=3).dump(obj)
    return buf.getvalue()


def load_pickle(path: Path):
    """Unpickle a ground-truth or results file of the field's formats through the data-only
    unpickler (:mod:`nocsforge_core.safe_pickle`): a pickle naming anything but numpy data is
    refused, never run."""
    return safe_pickle.load(path)


def _array(d: dict, key: str, path: Path, shape: tuple, dtype=np.float64) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: key {key!r} is not a numeric array ({err})") from None
    if a.size == 0 and shape[0] == 0:
        a = a.reshape(shape)
    if a.shape != shape:
        raise ValueError(f"{path}: key {key!r} has shape {a.shape}, expected {shape}")
    return a


def read_label_dict(path: Path) -> dict:
    """The raw dict of a ``_label.json`` or ``_label.pkl``; errors name the file."""
    path = Path(path)
    if path.suffix == ".json":
        try:
            d = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
    else:
        d = load_pickle(path)
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a dict of label arrays, got {type(d).__name__}")
    return d


def load_label(path: Path) -> dict:
    """A per-frame label (nocsforge JSON / pickle, SPD ``_label.pkl``) as validated arrays:
    class_ids, instance_ids (N,), model_list [str], R (N, 3, 3), t (N, 3), s (N,), and
    optional bboxes (N, 4), size (N, 3), handle_visibility (N,) (None when absent)."""
    path = Path(path)
    d = read_label_dict(path)
    for key in ("class_ids", "instance_ids", "model_list"):
        if key not in d:
            raise ValueError(f"{path}: missing key {key!r} (SPD label keys: class_ids, instance_ids, "
                             f"model_list, rotations, translations, scales)")
    n = len(np.atleast_1d(d["class_ids"]))
    out = {"class_ids": _array(d, "class_ids", path, (n,), np.int64),
           "instance_ids": _array(d, "instance_ids", path, (n,), np.int64)}
    models = [m.decode() if isinstance(m, bytes) else str(m) for m in list(d["model_list"])]
    if len(models) != n:
        raise ValueError(f"{path}: key 'model_list' has {len(models)} entries, expected {n}")
    out["model_list"] = models
    if all(k in d for k in ("rotations", "translations", "scales")):
        out["R"] = _array(d, "rotations", path, (n, 3, 3))
        out["t"] = _array(d, "translations", path, (n, 3))
        out["s"] = _array(d, "scales", path, (n,))
    elif "poses" in d:
        poses = _array(d, "poses", path, (n, 4, 4))
        parts = [split_RT(p) for p in poses]
        out["R"] = np.array([p[0] for p in parts]).reshape(n, 3, 3)
        out["t"] = np.array([p[1] for p in parts]).reshape(n, 3)
        out["s"] = np.array([p[2] for p in parts]).reshape(n)
    else:
        raise ValueError(f"{path}: needs 'rotations', 'translations' and 'scales' (or 'poses')")
    out["bboxes"] = _array(d, "bboxes", path, (n, 4), np.int64) if "bboxes" in d else None
    out["size"] = _array(d, "size", path, (n, 3)) if "size" in d else None
    hv = d.get("handle_visibility")
    out["handle_visibility"] = _array(d, "handle_visibility", path, (n,), np.int64) if hv is not None else None
    return out


def frame_label_path(prefix: Path) -> Path:
    """The label file of a frame: the JSON twin when present, else the SPD pickle."""
    j = Path(f"{prefix}_label.json")
    return j if j.is_file() else Path(f"{prefix}_label.pkl")


def load_gts(path: Path) -> dict:
    """A NOCS ``gts/*/results_*.pkl``: gt_class_ids (N,), gt_bboxes (N, 4), gt_RTs (N, 4, 4)
    with s folded in, gt_scales (N, 3) NOCS extents and gt_handle_visibility (N,) if present."""
    d = load_pickle(path)
    if not isinstance(d, dict) or "gt_class_ids" not in d or "gt_RTs" not in d:
        raise ValueError(f"{path}: expected a NOCS gts dict with 'gt_class_ids', 'gt_bboxes', 'gt_RTs'")
    n = len(np.atleast_1d(d["gt_class_ids"]))
    out = {"cls": _array(d, "gt_class_ids", path, (n,), np.int64),
           "bboxes": _array(d, "gt_bboxes", path, (n, 4), np.int64),
           "RTs": _array(d, "gt_RTs", path, (n, 4, 4))}
    out["scales"] = _array(d, "gt_scales", path, (n, 3)) if "gt_scales" in d else None
    hv = d.get("gt_handle_visibility")
    out["handle"] = _array(d, "gt_handle_visibility", path, (n,), np.int64) if hv is not None else None
    return out


# -- obj_models --------------------------------------------------------------------------

def format_bbox_txt(lo: np.ndarray, hi: np.ndarray) -> str:
    """``bbox.txt``: the max corner row, then the min corner row (NOCS frame)."""
    return f"{hi[0]:.6f} {hi[1]:.6f} {hi[2]:.6f}\n{lo[0]:.6f} {lo[1]:.6f} {lo[2]:.6f}\n"


def read_bbox_extents(path: Path) -> np.ndarray:
    """(3,) box extents from a ``bbox.txt`` (max row minus min row)."""
    try:
        b = np.loadtxt(path, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path}: expected two rows of 3 numbers ({err})") from None
    if b.shape != (2, 3):
        raise ValueError(f"{path}: expected two rows of 3 numbers, got shape {b.shape}")
    return b[0] - b[1]


# -- the CAMERA (ShapeNet) model convention, the camera25 layout -----------------------------

CAMERA_Z_FLIP = np.array([1.0, 1.0, -1.0])  # CAMERA model files vs NOCS map and poses

# SPD's shape_data.py places these six ShapeNet mugs by hand (NOCS units), not by the rule in
# mug_recentre: a dataset built from ShapeNet must agree with the shape data SPD makes of it.
SPD_MUG_SHIFTS = {
    "3a7439cfaa9af51faf1af397e14a566d": (0.115, 0.0, 0.0), "5b0c679eb8a2156c4314179664d18101": (0.083, 0.0, -0.044),
    "649a51c711dc7f3b32e150233fdd42e9": (0.0, 0.0, -0.017), "bf2b5e941b43d030138af902bc222a59": (0.0534, 0.0, 0.0),
    "ca198dc3f7dc0cacec6338171298c66b": (0.120, 0.0, 0.0), "f42a9784d165ad2f5e723252788c3d6e": (0.117, 0.0, -0.026),
}


def camera_obj_positions(vertices_nocs: np.ndarray) -> np.ndarray:
    """(N, 3) float64 positions as a camera25 ``model.obj`` holds them: z-mirrored and rounded
    to 1e-6 (so reading the file back gives these exact numbers)."""
    return np.round(np.asarray(vertices_nocs, np.float64) * CAMERA_Z_FLIP, 6) + 0.0  # + 0.0: no "-0.0"


def format_camera_obj(vertices_nocs: np.ndarray, faces: np.ndarray) -> str:
    """A camera25 ``model.obj``: ``v x y z`` lines (positions only, z-mirrored,
    :func:`camera_obj_positions`), then ``f a b c`` (1-based, winding reversed so the mirrored
    faces still point outwards)."""
    pos = camera_obj_positions(vertices_nocs)
    f = np.asarray(faces, np.int64)[:, ::-1] + 1
    return "".join([f"v {x!r} {y!r} {z!r}\n" for x, y, z in pos.tolist()]
                   + [f"f {a} {b} {c}\n" for a, b, c in f.tolist()])


def read_obj_positions(path: Path) -> np.ndarray:
    """(N, 3) float64 ``v`` positions of an OBJ file (the numbers as written)."""
    out = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            out.append([float(x) for x in line.split()[1:4]])
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def mug_recentre(points_nocs: np.ndarray, model_id: str) -> tuple[np.ndarray, float, np.ndarray]:
    """SPD's mug re-centring of a mug model, NOCS frame: (shift (3,), scale, size (3,)) with
    the body centred by ``shift`` along x, ``(min z - max z) / 2 - min x`` (the body is a
    cylinder as deep as it is wide, its far side at min x; SPD's hand-placed models use
    :data:`SPD_MUG_SHIFTS`), ``scale = 1 / ||2 max|p + shift|||`` and size the re-centred box
    ``scale * 2 max|p + shift|`` (unit norm). SPD applies the rule to 1024 sampled points, this
    to the model's vertices: its extremes, so SPD's own numbers differ by the sampling (well
    under 1 % of the size)."""
    p = np.asarray(points_nocs, np.float64)
    if model_id in SPD_MUG_SHIFTS:
        shift = np.array(SPD_MUG_SHIFTS[model_id], np.float64)
    else:
        shift = np.array([(p[:, 2].min() - p[:, 2].max()) / 2 - p[:, 0].min(), 0.0, 0.0])
    box = 2 * np.abs(p + shift).max(axis=0)
    scale = 1.0 / float(np.linalg.norm(box))
    return shift, scale, box * scale
