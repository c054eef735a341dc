"""The BOP dataset format (Hodan et al., ECCV 2018; bop_toolkit ``docs/bop_datasets_format.md``):
its files read and checked, and the category map that turns its instance-level objects into
NOCS categories.

Tree (BOP-scenewise): ``ROOT/models[_TYPE]/{models_info.json, obj_%06d.ply}``,
``ROOT/{test,val,train_real,train_pbr,...}/%06d/`` with ``scene_camera.json`` (``cam_K``
row-major, ``depth_scale``: depth PNG x depth_scale = mm), ``scene_gt.json`` (per image a list of
``obj_id``, ``cam_R_m2c`` row-major, ``cam_t_m2c`` mm: ``X_cam = R X_model + t``),
``scene_gt_info.json``, ``rgb/`` or ``gray/`` (png / jpg), ``depth/`` (uint16 png),
``mask_visib/%06d_%06d.png`` (image id, index in scene_gt); ``ROOT/test_targets_bop19.json``.
Units: models and translations in mm; model frame z up, origin at the box centre (not relied on:
every model is re-centred and oriented here).

The category map (:class:`BopMap`): ``obj_id -> category`` (one of the NOCS categories or
``distractor``), per object an ``up`` / ``front`` (axes or ``auto``, as mesh folders), the model
unit and which test images to read. Found, first that exists: ``ROOT/nocsforge_bop.yaml`` (the
user's, and what ``nocsforge export --format bop`` writes), then the built-in
``configs/bop/<name>.yaml`` for a dataset folder named ``ycbv`` / ``hope`` (``base: ycbv`` in the
user's file starts from a built-in map and overrides its objects).
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import field_validator

from nocsforge_core.categories import BY_NAME, CATEGORY_NAMES, DISTRACTOR_NAME
from nocsforge_core.config import StrictModel, load_model
from nocsforge_core.files import inside_dataset
from nocsforge_core.resources import builtin_path

MAP_NAME = "nocsforge_bop.yaml"
BUILTIN_MAPS = ("ycbv", "hope")
MAX_JSON_BYTES = 512 * 1024 * 1024  # a scene_gt.json of a large train_pbr scene is ~10 MB
SCENE_RE = re.compile(r"^\d{6}$")
Axis = Literal["+x", "-x", "+y", "-y", "+z", "-z", "auto"]


class BopObject(StrictModel):
    """One BOP object: its NOCS category (or ``distractor``), a name (for people), and the
    axes of its model that are the category's up / front (``auto``: found from the geometry,
    :mod:`nocsforge_core.mesh_orient`, exactly as for mesh folders)."""

    category: str
    name: str = ""
    up: Axis = "auto"
    front: Axis = "auto"
    handle_visible: bool = True  # mugs: BOP has no handle visibility; the symmetry rule needs one

    @field_validator("category")
    @classmethod
    def _known(cls, v: str) -> str:
        if v != DISTRACTOR_NAME and v not in BY_NAME:
            raise ValueError(f"category {v!r} is not one of {list(CATEGORY_NAMES) + [DISTRACTOR_NAME]}")
        return v


class BopMap(StrictModel):
    """A BOP dataset's category map (module docstring). ``model_unit``: the unit of the ``.ply``
    coordinates; ``auto`` compares each model with ``models_info.json``'s ``diameter`` (mm by the
    format) and picks mm, cm or m. ``targets``: ``bop19`` reads only the images listed in
    ``test_targets_bop19.json`` for a ``test*`` split (when the file exists), ``all`` every image."""

    base: Literal["ycbv", "hope"] | None = None
    dataset: str = ""
    models: str = "models"
    model_unit: Literal["auto", "mm", "cm", "m"] = "auto"
    targets: Literal["bop19", "all"] = "bop19"
    objects: dict[int, BopObject] = {}

    @field_validator("models")
    @classmethod
    def _plain(cls, v: str) -> str:
        if not re.fullmatch(r"models[A-Za-z0-9_]*", v):
            raise ValueError(f"models {v!r} must be a folder name of ROOT such as 'models' or 'models_cad'")
        return v

    def category_of(self, obj_id: int) -> str:
        o = self.objects.get(int(obj_id))
        return o.category if o is not None else DISTRACTOR_NAME


UNIT_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def load_map(root: Path) -> tuple[BopMap, Path | None]:
    """The category map of the BOP dataset at ``root`` and the file it came from (None: no
    map, every object a distractor, e.g. for backgrounds)."""
    user = root / MAP_NAME
    if user.is_file():
        m = load_model(BopMap, user, "BOP category map", file_kind="BOP category map")
        if m.base is not None:
            base = load_model(BopMap, builtin_path(f"configs/bop/{m.base}.yaml"), "BOP category map")
            merged = base.model_dump(exclude={"base"})
            merged.update(m.model_dump(exclude={"base", "objects"}, exclude_unset=True))
            merged["objects"] = {**base.objects, **m.objects}
            m = BopMap.model_validate(merged)
        return m, user
    name = root.resolve().name.lower()
    if name in BUILTIN_MAPS:
        p = builtin_path(f"configs/bop/{name}.yaml")
        return load_model(BopMap, p, "BOP category map"), p
    return BopMap(), None


def no_map_error(root: Path) -> str:
    return (f"{root}: no BOP category map: write {root / MAP_NAME} (objects: {{OBJ_ID: {{category: "
            f"one of {list(CATEGORY_NAMES)} or distractor}}}}; or 'base: ycbv' / 'base: hope' to start from a "
            f"built-in map); see docs/bop.md")


# -- JSON files ---------------------------------------------------------------------------

def read_json(path: Path, what: str) -> object:
    """A BOP JSON file, bounded in size; a ValueError naming the file."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing ({what})") from None
    if size > MAX_JSON_BYTES:
        raise ValueError(f"{path}: {size} bytes is more than the {MAX_JSON_BYTES} a {what} may have")
    try:
        return json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None


def _numbers(v, n: int, where: str, key: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.size != n or not np.isfinite(a).all():
        raise ValueError(f"{where}: key {key!r} must be {n} finite numbers, got {str(v)[:80]}")
    return a


def _image_dict(data, path: Path, what: str) -> dict[int, object]:
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of image ids to {what}, got {type(data).__name__}")
    out = {}
    for k, v in data.items():
        if not (isinstance(k, str) and k.isdigit()):
            raise ValueError(f"{path}: key {k!r} is not an image id (digits)")
        out[int(k)] = v
    return out


def read_scene_camera(path: Path) -> dict[int, tuple[np.ndarray, float]]:
    """``scene_camera.json`` -> image id -> (K (3, 3), depth_scale: depth PNG units to mm)."""
    out = {}
    for im, cam in _image_dict(read_json(path, "scene_camera.json"), path, "cameras").items():
        where = f"{path} image {im}"
        if not isinstance(cam, dict):
            raise ValueError(f"{where}: expected a mapping with cam_K and depth_scale")
        K = _numbers(cam.get("cam_K"), 9, where, "cam_K").reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != [0, 0, 1]):
            raise ValueError(f"{where}: cam_K {K.ravel().tolist()} is not an intrinsic matrix (fx, fy > 0, last row 0 0 1)")
        ds = cam.get("depth_scale", None)
        if not isinstance(ds, (int, float)) or isinstance(ds, bool) or not (np.isfinite(ds) and ds > 0):
            raise ValueError(f"{where}: key 'depth_scale' must be a positive number (depth x depth_scale = mm), got {ds!r}")
        out[im] = (K, float(ds))
    return out


def read_scene_gt(path: Path) -> dict[int, list[dict]]:
    """``scene_gt.json`` -> image id -> [{obj_id, R (3, 3), t (3,) mm, inst_id?, handle_visible?}]
    (``nocsforge`` in an entry: the extension :mod:`datagen.export_bop` writes, ignored by other tools)."""
    out = {}
    for im, gts in _image_dict(read_json(path, "scene_gt.json"), path, "annotation lists").items():
        if not isinstance(gts, list):
            raise ValueError(f"{path} image {im}: expected a list of annotations, got {type(gts).__name__}")
        rows = []
        for k, g in enumerate(gts):
            where = f"{path} image {im} annotation {k}"
            if not isinstance(g, dict) or not isinstance(g.get("obj_id"), int) or isinstance(g.get("obj_id"), bool):
                raise ValueError(f"{where}: expected a mapping with an integer obj_id")
            R = _numbers(g.get("cam_R_m2c"), 9, where, "cam_R_m2c").reshape(3, 3)
            if abs(np.linalg.det(R) - 1) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
                raise ValueError(f"{where}: cam_R_m2c is not a rotation matrix")
            row = {"obj_id": g["obj_id"], "R": R, "t": _numbers(g.get("cam_t_m2c"), 3, where, "cam_t_m2c")}
            ext = g.get("nocsforge")
            if isinstance(ext, dict):
                if isinstance(ext.get("inst_id"), int) and 1 <= ext["inst_id"] <= 254:
                    row["inst_id"] = ext["inst_id"]
                if isinstance(ext.get("handle_visible"), bool):
                    row["handle_visible"] = ext["handle_visible"]
            rows.append(row)
        out[im] = rows
    return out


def read_models_info(path: Path) -> dict[int, dict]:
    """``models_info.json`` -> obj_id -> {diameter (mm), symmetries_continuous [(axis (3,), offset
    (3,) mm)], symmetries_discrete [(4, 4) mm]} (the keys a model may lack: empty lists), and
    ``min`` / ``size`` (3,) mm of the model's box when ``min_x`` ... ``size_z`` are given."""
    data = read_json(path, "models_info.json")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of object ids to model infos")
    out = {}
    for k, info in data.items():
        if not (isinstance(k, str) and k.isdigit()) or not isinstance(info, dict):
            raise ValueError(f"{path}: entry {k!r} must be an object id (digits) mapping to a model info")
        where = f"{path} object {k}"
        d = info.get("diameter")
        if not isinstance(d, (int, float)) or isinstance(d, bool) or not (np.isfinite(d) and d > 0):
            raise ValueError(f"{where}: key 'diameter' must be a positive number (mm), got {d!r}")
        cont = []
        for s in info.get("symmetries_continuous", []) or []:
            if not isinstance(s, dict):
                raise ValueError(f"{where}: symmetries_continuous entries must be mappings with axis and offset")
            a = _numbers(s.get("axis"), 3, where, "symmetries_continuous.axis")
            if np.linalg.norm(a) <= 0:
                raise ValueError(f"{where}: a continuous symmetry axis is zero")
            cont.append((a / np.linalg.norm(a), _numbers(s.get("offset", [0, 0, 0]), 3, where, "symmetries_continuous.offset")))
        disc = [_numbers(s, 16, where, "symmetries_discrete").reshape(4, 4) for s in info.get("symmetries_discrete", []) or []]
        out[int(k)] = {"diameter": float(d), "symmetries_continuous": cont, "symmetries_discrete": disc}
        box = [info.get(f"{a}_{x}") for a in ("min", "size") for x in "xyz"]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in box) and min(box[3:]) > 0:
            out[int(k)]["min"], out[int(k)]["size"] = np.array(box[:3], float), np.array(box[3:], float)
    return out


def read_targets(path: Path) -> set[tuple[int, int]]:
    """``test_targets_bop19.json`` -> the (scene_id, im_id) it lists."""
    data = read_json(path, "test_targets_bop19.json")
    if not isinstance(data, list) or not all(isinstance(t, dict) and isinstance(t.get("scene_id"), int)
                                             and isinstance(t.get("im_id"), int) for t in data):
        raise ValueError(f"{path}: expected a list of {{scene_id, im_id, obj_id, inst_count}} entries")
    return {(t["scene_id"], t["im_id"]) for t in data}


def inside(root: Path, path: Path) -> Path:
    """``path`` (listed under the BOP dataset ``root``), refused unless it resolves inside
    ``root`` (a symlinked scene folder must not send a reader elsewhere): the one containment
    check of every reader, :func:`nocsforge_core.files.inside_dataset`."""
    return inside_dataset(root, *Path(path).relative_to(root).parts, source=root, what="entry")


def looks_like_bop(root: Path, split: str) -> bool:
    """A BOP tree: ``ROOT/models*/models_info.json`` and ``ROOT/<split>/`` with 6-digit scene folders."""
    try:
        has_models = any(d.is_dir() and d.name.startswith("models") and (d / "models_info.json").is_file()
                         for d in root.iterdir())
        d = root / split
        return has_models and d.is_dir() and any(SCENE_RE.match(s.name) for s in d.iterdir())
    except OSError:
        return False

