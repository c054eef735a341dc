"""Indexing users' mesh folders: layouts, model ids and splits (nothing is loaded here).

Layouts read (one :class:`MeshFolderConfig` each, the ``objects.folders`` entries of a scene):

- ``shapenet``: ShapeNetCore v2, ``<root>/<synset>/<id>/models/model_normalized.obj`` with
  its ``.mtl`` and ``../images`` textures (Chang et al., "ShapeNet", arXiv:1512.03012).
- ``nocs``: the NOCS release's ``obj_models/{train,val}/<synset>/<id>/model.obj`` (Wang et
  al., CVPR 2019); ``<root>`` may be ``obj_models`` or the folder holding it. These meshes
  are read as they are: like ShapeNet they are +y up, front -z (the z-flip of the CAMERA
  release concerns its poses, not ours).
- ``plain``: ``<root>/<category>/**/*.{obj,ply,stl,off,glb,gltf}``; the folder name is a
  category name or ``distractor`` unless ``categories`` maps it.
- ``bop``: a BOP dataset's ``<root>/models/obj_%06d.ply`` (the ``models`` folder of its category
  map, :mod:`nocsforge_readers.bop_format`): each object's category and ``up`` / ``front`` from
  the map (``categories`` keyed by object id overrides it); unmapped objects are distractors.
  Model ids ``<root name>-obj_%06d``.
- ``auto``: ``bop`` for a BOP dataset root (``models*/models_info.json``), ``nocs`` when
  ``<root>`` (or ``<root>/obj_models``) has ``train`` / ``val``
  folders of synset folders, ``shapenet`` when synset folders hold
  ``*/models/model_normalized.obj``, ``plain`` otherwise.

Model ids: the ShapeNet id for ``shapenet`` / ``nocs`` (the same id found again in a later
folder is the same model: the first one is kept, with a warning); for ``plain``
``<category-folder>-<relative path without suffix>`` sanitised to ``[A-Za-z0-9._-]``, with a
short hash appended where two files would get one id.

Splits: ``seeded`` ranks a folder's models of one category by ``sha256(split_seed, id)`` and
sends the first ``round(val_fraction * n)`` to val (at least one and at most n - 1 when
0 < val_fraction < 1 and n >= 2). A hash rank rather than a shuffle: listing order does not
matter, and adding a model to a folder moves at most one other model across the split.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from datagen.assets.mesh_clean import canonical_rotation
from nocsforge_core.categories import DISTRACTOR_ID, DISTRACTOR_NAME, NOCS, CategorySet
from nocsforge_core.config import StrictModel
from nocsforge_core.errors import ConfigError, format_validation_error, read_yaml
from nocsforge_core.seeds import digest as seed_digest
from nocsforge_readers.bop_format import load_map

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
SPLITS = ("train", "val")
PLAIN_DISTRACTOR_SYNSET = "00000000"  # _meta.txt needs a synset; plain files have none
_SYNSET = re.compile(r"^\d{8}$")
Axis = Literal["+x", "-x", "+y", "-y", "+z", "-z"]


class MeshFolderConfig(StrictModel):
    """One entry of the scene YAML's ``objects.folders`` list."""

    path: str
    layout: Literal["shapenet", "nocs", "plain", "bop", "auto"] = "auto"
    # synset ids (shapenet / nocs) or sub-folder names (plain) -> category name or
    # "distractor"; None: the category set's synsets / folders named like a category.
    categories: dict[str, str] | None = None
    # The source's up axis (mapped to NOCS +y), or "auto": found per mesh from its geometry
    # (nocsforge_core.mesh_orient). None: "auto" for the plain layout, "+z" for bop (objects the
    # category map does not orient), "+y" for shapenet / nocs.
    up: Axis | Literal["auto"] | None = None
    # The source's front axis (mapped to NOCS -z); "auto" = "-z" for the categories whose front
    # comes from the folder (camera, laptop, distractors). Under up "auto" the symmetric
    # categories ignore it (a mug's handle is turned to +x instead).
    front: Axis | Literal["auto"] = "-z"
    split: Literal["auto", "train", "val", "seeded"] = "auto"
    val_fraction: float = Field(0.15, ge=0.0, le=1.0)
    split_seed: int = 0
    # more faces: decimated to this many (at 640 x 480 an object covers a few 10k pixels; on a CPU
    # rasteriser the colour pass is geometry-bound: 10k faces render about 1.5x the built-ins)
    face_budget: int = Field(10_000, gt=0)
    max_faces: int = Field(5_000_000, gt=0)  # more faces: skipped ("too_many_faces"), too big to read
    max_texture_px: int = Field(2048, ge=16)  # larger textures: downscaled (once, into the cache)
    # thinner meshes (smallest box extent / largest) are skipped ("flat"): one triangle, a plane
    min_thickness: float = Field(0.01, ge=0.0, lt=1.0)
    # the canonical-frame check (symmetry axis on NOCS y) of bottle / bowl / can / mug meshes;
    # failures are skipped ("orientation"). Off only for folders known to be canonical.
    check_frame: bool = True

    def resolved_up(self, layout: str) -> str:
        """``up`` with None resolved for the folder's (detected) layout."""
        if self.up is not None:
            return self.up
        return {"plain": "auto", "bop": "+z"}.get(layout, "+y")  # BOP models stand z up

    @model_validator(mode="after")
    def _check_axes(self):
        if self.up not in (None, "auto") and self.front != "auto":
            canonical_rotation(self.up, self.front)  # raises for parallel axes
        return self


class MeshOverride(StrictModel):
    """Per-file settings: ``<mesh stem>.nocs.yaml`` next to the mesh, or an entry (keyed by
    the mesh's file name) of ``orientation.yaml`` in its folder. The sidecar wins."""

    up: Axis | Literal["auto"] | None = None
    front: Axis | Literal["auto"] | None = None
    unit: Literal["mm", "cm", "m", "in"] | None = None  # reported (NOCS normalises the size away)
    category: str | None = None
    skip: bool | str = False  # true or a reason: left out (counted as "override")

    @model_validator(mode="after")
    def _check_axes(self):
        if self.up not in (None, "auto") and self.front not in (None, "auto"):
            canonical_rotation(self.up, self.front)
        return self


def read_override(mesh: Path) -> MeshOverride | None:
    """The overrides of one mesh file (see :class:`MeshOverride`); ConfigError when invalid."""
    found = {}
    folder_file = mesh.parent / "orientation.yaml"
    if folder_file.is_file():
        data = read_yaml(folder_file) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"{folder_file}: expected a mapping of mesh file names to settings")
        if mesh.name in data:
            found = data[mesh.name] or {}
            where = f"{folder_file} [{mesh.name}]"
    side = mesh.with_name(mesh.stem + ".nocs.yaml")
    if side.is_file():
        found, where = {**found, **(read_yaml(side) or {})}, str(side)
    if not found:
        return None
    if not isinstance(found, dict):
        raise ConfigError(f"{where}: expected a mapping of up / front / unit / category / skip")
    try:
        return MeshOverride.model_validate(found)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, MeshOverride, where, "mesh override")) from None


@dataclass(frozen=True)
class MeshEntry:
    """One indexed mesh file (nothing loaded yet)."""

    model_id: str
    category: str
    cls_id: int
    synset: str
    split: str
    path: Path
    folder: int  # index into the library's folders
    up: str = "+y"  # resolved: an axis or "auto"
    front: str = "-z"
    how: str = "folder"  # where up / front come from: "folder" or "override"
    override: MeshOverride | None = None
    folder_split: str | None = None  # the split the layout gives (nocs train / val), if any



def sanitise(text: str) -> str:
    """Filesystem-safe id text: runs of characters outside ``[A-Za-z0-9._-]`` become ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "model"


def _nocs_root(root: Path) -> Path:
    return root / "obj_models" if (root / "obj_models").is_dir() else root


def _synset_dirs(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir() and _SYNSET.match(p.name))


def detect_mesh_layout(root: Path) -> str:
    """``bop``, ``nocs``, ``shapenet`` or ``plain`` for a folder (see the module docstring)."""
    if any(d.is_dir() and (d / "models_info.json").is_file() for d in root.glob("models*")):
        return "bop"
    nroot = _nocs_root(root)
    if any((nroot / s).is_dir() and _synset_dirs(nroot / s) for s in SPLITS):
        return "nocs"
    for synset in _synset_dirs(root):
        if next(synset.glob("*/models/model_normalized.obj"), None) is not None:
            return "shapenet"
    return "plain"


def _rank_key(seed: int, model_id: str) -> bytes:
    return seed_digest(f"{seed}/{model_id}")


def seeded_val_ids(ids: list[str], val_fraction: float, seed: int) -> set[str]:
    """The ids sent to val by the seeded rule (module docstring)."""
    n = len(ids)
    k = int(round(val_fraction * n))
    if 0.0 < val_fraction < 1.0 and n >= 2:
        k = min(max(k, 1), n - 1)
    return set(sorted(ids, key=lambda i: _rank_key(seed, i))[:k])



def check_folder_categories(index: int, cfg: MeshFolderConfig, cats: CategorySet) -> None:
    """ValueError when the folder's ``categories`` map to names outside ``cats``."""
    allowed = (*cats.names, DISTRACTOR_NAME)
    bad = {k: c for k, c in (cfg.categories or {}).items() if c not in allowed}
    if bad:
        raise ValueError(f"objects.folders[{index}].categories maps {bad} to unknown names; allowed (category set "
                         f"{cats.name!r}): {list(allowed)}")


def index_folder(index: int, cfg: MeshFolderConfig, taken: set[str], cats: CategorySet = NOCS) -> list[MeshEntry]:
    """The meshes of folder ``index`` of a library, with their splits (nothing loaded).
    ``taken``: ids of earlier folders (a plain file whose id is taken gets a hash suffix);
    ``cats``: the category set whose folders / synsets are read and whose ids are given."""
    root = Path(cfg.path).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(f"objects.folders[{index}].path: mesh folder {root} does not exist")
    check_folder_categories(index, cfg, cats)
    layout = detect_mesh_layout(root) if cfg.layout == "auto" else cfg.layout
    axes: dict[str, tuple[str, str]] = {}
    if layout == "plain":
        found = _scan_plain(root, cfg, taken, cats)
    elif layout == "bop":
        found, axes = _scan_bop(root, cfg, cats)
    else:
        found = _scan_synsets(root, cfg, layout, cats)
    if not found:
        log.warning("mesh folder %s (layout %s) holds no mesh of a mapped category", root, layout)
    up_default = cfg.resolved_up(layout)
    entries = []
    for model_id, folder_split, path, category, synset in found:
        ov = read_override(path)
        if ov is not None and ov.category is not None and ov.category != category:
            if ov.category not in (*cats.names, DISTRACTOR_NAME):
                raise ConfigError(f"{path}: override category {ov.category!r} is not in category set {cats.name!r}; "
                                  f"allowed: {[*cats.names, DISTRACTOR_NAME]}")
            category = ov.category
            synset = cats.by_name[category].file_synset if category in cats.by_name else PLAIN_DISTRACTOR_SYNSET
        up, front, how = up_default, cfg.front, "folder"
        if model_id in axes:  # a BOP object's axes from its category map
            up, front, how = *axes[model_id], "bop map"
        if ov is not None and (ov.up is not None or ov.front is not None):
            up, front, how = ov.up or up, ov.front or front, "override"
        cls_id = cats.by_name[category].cls_id if category in cats.by_name else DISTRACTOR_ID
        entries.append(MeshEntry(model_id, category, cls_id, synset, folder_split or "train", path, index,
                                 up, front, how, ov, folder_split))
    return assign_splits(entries, cfg, layout)


def assign_splits(entries: list[MeshEntry], cfg: MeshFolderConfig, layout: str,
                  exclude: set[str] = frozenset()) -> list[MeshEntry]:
    """``entries`` (one folder's) with their splits; a seeded split ranks only the ids not in
    ``exclude`` (the meshes a validation found unusable), so broken meshes never fill val."""
    by_cat: dict[str, list[MeshEntry]] = {}
    for e in entries:
        by_cat.setdefault(e.category, []).append(e)
    out = []
    for category, items in sorted(by_cat.items()):
        if cfg.split in ("train", "val"):
            val = {e.model_id for e in items} if cfg.split == "val" else set()
        elif cfg.split == "auto" and layout == "nocs":
            val = {e.model_id for e in items if e.folder_split == "val"}
        else:
            val = seeded_val_ids([e.model_id for e in items if e.model_id not in exclude],
                                 cfg.val_fraction, cfg.split_seed)
        out += [dataclasses.replace(e, split="val" if e.model_id in val else "train") for e in items]
    return out


def _mapping(cfg: MeshFolderConfig, available: list[str], default: dict[str, str], root: Path,
             what: str) -> dict[str, str]:
    if cfg.categories is None:
        return {k: v for k, v in default.items() if k in available}
    missing = sorted(set(cfg.categories) - set(available))
    if missing:
        raise ValueError(f"mesh folder {root}: categories names {what} {missing} that are not there; "
                         f"found {sorted(available)[:20]}")
    return dict(cfg.categories)


def _scan_synsets(root: Path, cfg: MeshFolderConfig, layout: str, cats: CategorySet = NOCS):
    found = []
    if layout == "nocs":
        nroot = _nocs_root(root)
        bases = [(nroot / s, s) for s in SPLITS if (nroot / s).is_dir()]
        if not bases:
            raise ValueError(f"mesh folder {root}: layout 'nocs' needs obj_models/train or "
                             f"obj_models/val folders of <synset>/<id>/model.obj")
        pattern = "model.obj"
    else:
        bases, pattern = [(root, None)], "models/model_normalized.obj"
    synsets = sorted({d.name for base, _ in bases for d in _synset_dirs(base)})
    default = {s: c.name for s, c in cats.by_synset.items()}
    mapping = _mapping(cfg, synsets, default, root, "synsets")
    for base, folder_split in bases:
        for synset, category in sorted(mapping.items()):
            sdir = base / synset
            if not sdir.is_dir():
                continue
            for model_dir in sorted(p for p in sdir.iterdir() if p.is_dir()):
                f = model_dir / pattern
                if f.is_file():
                    found.append((sanitise(model_dir.name), folder_split, f, category, synset))
                else:
                    log.info("no %s in %s; not indexed", pattern, model_dir)
    return found


def walk_files(top: Path) -> list[Path]:
    """Every file under ``top``, following directory symlinks (datasets on shared storage are
    often folders of links) but entering each real directory once (no symlink loops)."""
    seen: set[str] = set()
    out: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(top, followlinks=True):
        real = os.path.realpath(dirpath)
        if real in seen:
            dirnames[:] = []
            continue
        seen.add(real)
        dirnames.sort()
        out += [Path(dirpath) / f for f in filenames]
    return out


def _scan_plain(root: Path, cfg: MeshFolderConfig, taken: set[str], cats: CategorySet = NOCS):
    subdirs = sorted(p.name for p in root.iterdir() if p.is_dir())
    default = {n: n for n in subdirs if n in (*cats.names, DISTRACTOR_NAME)}
    mapping = _mapping(cfg, subdirs, default, root, "folders")
    found, taken = [], set(taken)
    for folder, category in sorted(mapping.items()):
        files = sorted(p for p in walk_files(root / folder)
                       if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
        for f in files:
            rel = f.relative_to(root).with_suffix("").as_posix()
            model_id = sanitise(rel.replace("/", "-"))
            if model_id in taken:
                digest = hashlib.sha1(f"{root.resolve()}/{f.relative_to(root).as_posix()}".encode()).hexdigest()
                model_id = f"{model_id}-{digest[:8]}"
            taken.add(model_id)
            synset = cats.by_name[category].file_synset if category in cats.by_name else PLAIN_DISTRACTOR_SYNSET
            found.append((model_id, None, f, category, synset))
    return found


def _scan_bop(root: Path, cfg: MeshFolderConfig, cats: CategorySet = NOCS):
    """The models of a BOP dataset (module docstring), and each one's (up, front) from the map;
    ``cats``: the category set the map's names belong to."""
    bop_map, _ = load_map(root)
    mdir = root / bop_map.models
    ids = sorted(int(p.stem[4:]) for p in mdir.glob("obj_*.ply") if p.stem[4:].isdigit())
    if cfg.categories is not None:
        bad = sorted(set(cfg.categories) - {str(i) for i in ids})
        if bad:
            raise ValueError(f"mesh folder {root}: categories names objects {bad} that have no {mdir}/obj_%06d.ply")
    found, axes, name = [], {}, sanitise(root.resolve().name)
    for i in ids:
        obj = bop_map.objects.get(i)
        category = (cfg.categories or {}).get(str(i)) or (obj.category if obj is not None else DISTRACTOR_NAME)
        model_id = f"{name}-obj_{i:06d}"
        synset = cats.by_name[category].file_synset if category in cats.by_name else PLAIN_DISTRACTOR_SYNSET
        found.append((model_id, None, mdir / f"obj_{i:06d}.ply", category, synset))
        if obj is not None:
            axes[model_id] = (obj.up, obj.front)
    return found, axes
