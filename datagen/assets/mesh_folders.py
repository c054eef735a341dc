"""Users' mesh folders as a model library, parallel to the built-in procedural meshes.

Layouts read (one :class:`MeshFolderConfig` each, the ``objects.folders`` entries of a scene):

- ``shapenet``: ShapeNetCore v2, ``<root>/<synset>/<id>/models/model_normalized.obj`` with
  its ``.mtl`` and ``../images`` textures (Chang et al., "ShapeNet", arXiv:1512.03012).
- ``nocs``: the NOCS release's ``obj_models/{train,val}/<synset>/<id>/model.obj`` (Wang et
  al., CVPR 2019); ``<root>`` may be ``obj_models`` or the folder holding it. These meshes
  are read as they are: like ShapeNet they are +y up, front -z (the z-flip of the CAMERA
  release concerns its poses, not ours).
- ``plain``: ``<root>/<category>/**/*.{obj,ply,stl,off,glb,gltf}``; the folder name is a
  category name or ``distractor`` unless ``categories`` maps it.
- ``auto``: ``nocs`` when ``<root>`` (or ``<root>/obj_models``) has ``train`` / ``val``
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

Every mesh is prepared by :mod:`datagen.assets.mesh_clean` and cached by content
(:mod:`datagen.assets.cache`): the key covers the bytes of the mesh file, of the ``.mtl`` and
texture files it references, the up / front axes, and the handle fit's seed.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from datagen.assets import mesh_clean
from datagen.assets.base import ObjectModel
from datagen.assets.cache import DiskCache, StampedManifest, content_key, file_stamp, sha256_bytes, sha256_file
from datagen.assets.mesh_clean import SKIP_REASONS, MeshSkipped, canonical_rotation
from nocsforge.categories import BY_NAME, BY_SYNSET, CATEGORY_NAMES, DISTRACTOR_ID, DISTRACTOR_NAME, MUG_ID

__all__ = ["MeshFolderConfig", "MeshLibrary", "MeshEntry", "MeshSkipped", "SkipReport",
           "NoUsableMeshError", "MESH_SUFFIXES", "detect_layout", "SKIP_REASONS"]

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
SPLITS = ("train", "val")
PLAIN_DISTRACTOR_SYNSET = "00000000"  # _meta.txt needs a synset; plain files have none
CACHE_VERSION = "nocsforge-mesh-1"  # bump when mesh_clean's output changes
_SYNSET = re.compile(r"^\d{8}$")
Axis = Literal["+x", "-x", "+y", "-y", "+z", "-z"]


class MeshFolderConfig(BaseModel):
    """One entry of the scene YAML's ``objects.folders`` list."""

    model_config = ConfigDict(extra="forbid")

    path: str
    layout: Literal["shapenet", "nocs", "plain", "auto"] = "auto"
    # synset ids (shapenet / nocs) or sub-folder names (plain) -> category name or
    # "distractor"; None: the six NOCS synsets / folders named like a category.
    categories: dict[str, str] | None = None
    up: Axis = "+y"  # the source's canonical up axis, mapped to NOCS +y
    front: Axis = "-z"  # the source's canonical front axis, mapped to NOCS -z
    split: Literal["auto", "train", "val", "seeded"] = "auto"
    val_fraction: float = Field(0.15, ge=0.0, le=1.0)
    split_seed: int = 0
    max_faces: int = Field(200_000, gt=0)  # more faces: skipped ("too_many_faces"), not simplified

    @field_validator("categories")
    @classmethod
    def _check_categories(cls, v):
        if v is not None:
            allowed = (*CATEGORY_NAMES, DISTRACTOR_NAME)
            bad = {k: c for k, c in v.items() if c not in allowed}
            if bad:
                raise ValueError(f"categories maps {bad} to unknown names; allowed: {list(allowed)}")
        return v

    @model_validator(mode="after")
    def _check_axes(self):
        canonical_rotation(self.up, self.front)  # raises for parallel axes
        return self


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


@dataclass
class SkipReport:
    """Counts of a validation or a run: meshes loaded, skipped by reason, usable per split."""

    loaded: int = 0
    skipped: Counter = field(default_factory=Counter)  # reason -> count
    files: list[tuple[str, str, str]] = field(default_factory=list)  # (path, reason, detail)
    usable: dict[str, dict[str, int]] = field(default_factory=dict)  # category -> split -> n

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())

    def add_skip(self, err: MeshSkipped) -> None:
        self.skipped[err.reason] += 1
        self.files.append((err.path, err.reason, err.detail))

    def summary(self) -> str:
        reasons = ", ".join(f"{r}: {n}" for r, n in sorted(self.skipped.items()))
        return f"meshes: {self.loaded} loaded, {self.total_skipped} skipped" + (f" ({reasons})" if reasons else "")


class NoUsableMeshError(ValueError):
    """A requested category has no usable mesh in a split (raised before any rendering)."""


def sanitise(text: str) -> str:
    """Filesystem-safe id text: runs of characters outside ``[A-Za-z0-9._-]`` become ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "model"


def _nocs_root(root: Path) -> Path:
    return root / "obj_models" if (root / "obj_models").is_dir() else root


def _synset_dirs(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir() and _SYNSET.match(p.name))


def detect_layout(root: Path) -> str:
    """``nocs``, ``shapenet`` or ``plain`` for a folder (see the module docstring)."""
    nroot = _nocs_root(root)
    if any((nroot / s).is_dir() and _synset_dirs(nroot / s) for s in SPLITS):
        return "nocs"
    for synset in _synset_dirs(root):
        if next(synset.glob("*/models/model_normalized.obj"), None) is not None:
            return "shapenet"
    return "plain"


def _rank_key(seed: int, model_id: str) -> bytes:
    return hashlib.sha256(f"{seed}/{model_id}".encode()).digest()


def seeded_val_ids(ids: list[str], val_fraction: float, seed: int) -> set[str]:
    """The ids sent to val by the seeded rule (module docstring)."""
    n = len(ids)
    k = int(round(val_fraction * n))
    if 0.0 < val_fraction < 1.0 and n >= 2:
        k = min(max(k, 1), n - 1)
    return set(sorted(ids, key=lambda i: _rank_key(seed, i))[:k])


def _info(arrays: dict) -> dict:
    return json.loads(np.asarray(arrays["info_json"], np.uint8).tobytes().decode())


class MeshLibrary:
    """Meshes of some folders, by category and split, loaded lazily and cached by content.

    ``model_ids(category, split)`` / ``load(model_id)`` mirror the built-in
    ``builtin_model_ids`` / ``builtin_model``; ``validate`` loads everything a run needs up
    front, and the meshes it finds unusable are left out of ``model_ids`` from then on.

    cache_dir: where prepared meshes are kept (``<cache_dir>/meshes``); None keeps only the
    last ``memory_items`` in memory. rng_seed: seeds the surface sampling of the mug-handle
    fit (so it is part of a mug's cache key).
    """

    def __init__(self, folders: list[MeshFolderConfig], cache_dir: Path | None = None, rng_seed: int = 0,
                 memory_items: int = 16):
        self.folders = [f if isinstance(f, MeshFolderConfig) else MeshFolderConfig.model_validate(f)
                        for f in folders]
        self.cache = DiskCache(cache_dir, "meshes") if cache_dir is not None else None
        self.rng_seed = int(rng_seed)
        self.report = SkipReport()  # everything loaded or skipped by this library so far
        self._entries: dict[str, MeshEntry] = {}
        self._skipped: dict[str, MeshSkipped] = {}
        self._loaded: set[str] = set()
        self._keys: dict[str, str] = {}
        self._excluded: set[str] = set()  # found unusable by a validation: not in model_ids
        self._manifest = None if self.cache is None else StampedManifest(self.cache.root / "skips.json")
        self._memory: OrderedDict[str, dict] = OrderedDict()
        self._memory_items = int(memory_items)
        self.memory_hits = 0
        for i, cfg in enumerate(self.folders):
            self._index_folder(i, cfg)
        self._by_key: dict[tuple[str, str], list[str]] = {}
        for e in self._entries.values():
            self._by_key.setdefault((e.category, e.split), []).append(e.model_id)
        for ids in self._by_key.values():
            ids.sort()
        self._apply_skip_manifest()

    # -- indexing ---------------------------------------------------------------------------
    def _index_folder(self, index: int, cfg: MeshFolderConfig) -> None:
        root = Path(cfg.path).expanduser()
        if not root.is_dir():
            raise FileNotFoundError(f"objects.folders[{index}].path: mesh folder {root} does not exist")
        layout = detect_layout(root) if cfg.layout == "auto" else cfg.layout
        if layout == "plain":
            found = self._scan_plain(root, cfg, index)
        else:
            found = self._scan_synsets(root, cfg, index, layout)
        if not found:
            log.warning("mesh folder %s (layout %s) holds no mesh of a mapped category", root, layout)
        by_cat: dict[str, list[tuple[str, str | None, Path, str]]] = {}
        for model_id, folder_split, path, category, synset in found:
            by_cat.setdefault(category, []).append((model_id, folder_split, path, synset))
        for category, items in sorted(by_cat.items()):
            if cfg.split in ("train", "val"):
                val = {m for m, *_ in items} if cfg.split == "val" else set()
            elif cfg.split == "auto" and layout == "nocs":
                val = {m for m, s, *_ in items if s == "val"}
            else:
                val = seeded_val_ids([m for m, *_ in items], cfg.val_fraction, cfg.split_seed)
            for model_id, _, path, synset in items:
                self._add(MeshEntry(model_id, category, BY_NAME[category].cls_id if category in BY_NAME
                                    else DISTRACTOR_ID, synset, "val" if model_id in val else "train",
                                    path, index))

    def _add(self, entry: MeshEntry) -> None:
        old = self._entries.get(entry.model_id)
        if old is not None:
            log.warning("model %s found again at %s; keeping %s", entry.model_id, entry.path, old.path)
            return
        self._entries[entry.model_id] = entry

    def _mapping(self, cfg: MeshFolderConfig, available: list[str], default: dict[str, str], root: Path,
                 what: str) -> dict[str, str]:
        if cfg.categories is None:
            return {k: v for k, v in default.items() if k in available}
        missing = sorted(set(cfg.categories) - set(available))
        if missing:
            raise ValueError(f"mesh folder {root}: categories names {what} {missing} that are not there; "
                             f"found {sorted(available)[:20]}")
        return dict(cfg.categories)

    def _scan_synsets(self, root: Path, cfg: MeshFolderConfig, index: int, layout: str):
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
        default = {s: c.name for s, c in BY_SYNSET.items()}
        mapping = self._mapping(cfg, synsets, default, root, "synsets")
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

    def _scan_plain(self, root: Path, cfg: MeshFolderConfig, index: int):
        subdirs = sorted(p.name for p in root.iterdir() if p.is_dir())
        default = {n: n for n in subdirs if n in (*CATEGORY_NAMES, DISTRACTOR_NAME)}
        mapping = self._mapping(cfg, subdirs, default, root, "folders")
        found, taken = [], set(self._entries)
        for folder, category in sorted(mapping.items()):
            files = sorted(p for p in (root / folder).rglob("*")
                           if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
            for f in files:
                rel = f.relative_to(root).with_suffix("").as_posix()
                model_id = sanitise(rel.replace("/", "-"))
                if model_id in taken:
                    digest = hashlib.sha1(f"{root.resolve()}/{f.relative_to(root).as_posix()}".encode()).hexdigest()
                    model_id = f"{model_id}-{digest[:8]}"
                taken.add(model_id)
                synset = BY_NAME[category].synset if category in BY_NAME else PLAIN_DISTRACTOR_SYNSET
                found.append((model_id, None, f, category, synset))
        return found

    # -- the skip manifest ------------------------------------------------------------------
    # ``validate`` records the files it found unusable in <cache>/meshes/skips.json with their
    # size and mtime; a library built later on the same cache (e.g. in each worker process)
    # leaves them out of ``model_ids`` without loading anything, so every process samples
    # from the same validated lists. A file changed since (other size or mtime) is retried.
    def _apply_skip_manifest(self) -> None:
        if self._manifest is None:
            return
        records = self._manifest.read()
        for entry in self._entries.values():
            rec = StampedManifest.valid(records, str(entry.path), file_stamp(entry.path))
            if rec is not None:
                err = MeshSkipped(rec["reason"], entry.path, rec.get("detail", ""))
                self._skipped[entry.model_id] = err
                self._excluded.add(entry.model_id)
                self.report.add_skip(err)

    def _write_manifest(self, checked: list[str]) -> None:
        if self._manifest is None:
            return
        changes: dict[str, dict | None] = {}
        for model_id in checked:
            path, err = self._entries[model_id].path, self._skipped.get(model_id)
            changes[str(path)] = None if err is None else {
                "reason": err.reason, "detail": err.detail, "stamp": file_stamp(path)}
        self._manifest.update(changes)

    # -- queries ----------------------------------------------------------------------------
    @staticmethod
    def _check_query(category: str, split: str) -> None:
        if category not in (*CATEGORY_NAMES, DISTRACTOR_NAME):
            raise KeyError(f"unknown category {category!r}; expected one of {[*CATEGORY_NAMES, DISTRACTOR_NAME]}")
        if split not in SPLITS:
            raise KeyError(f"unknown split {split!r}; expected one of {SPLITS}")

    def model_ids(self, category: str, split: str) -> list[str]:
        """Sorted ids of the category's meshes in the split, minus those a validation found
        unusable (this library's or, through the cache, an earlier one's). A mesh that fails
        only at ``load`` stays listed, so the lists never change during a run."""
        self._check_query(category, split)
        return [m for m in self._by_key.get((category, split), []) if m not in self._excluded]

    def model(self, category: str, split: str, index: int) -> ObjectModel:
        """``load(model_ids(category, split)[index])``, as ``builtin_model``."""
        return self.load(self.model_ids(category, split)[index])

    def entry(self, model_id: str) -> MeshEntry:
        try:
            return self._entries[model_id]
        except KeyError:
            raise KeyError(f"unknown model id {model_id!r} (not in any of the "
                           f"{len(self.folders)} mesh folders)") from None

    @property
    def entries(self) -> list[MeshEntry]:
        return [self._entries[k] for k in sorted(self._entries)]

    @property
    def cache_hits(self) -> int:
        return 0 if self.cache is None else self.cache.hits

    @property
    def cache_misses(self) -> int:
        return 0 if self.cache is None else self.cache.misses

    # -- loading ----------------------------------------------------------------------------
    def _key(self, entry: MeshEntry, cfg: MeshFolderConfig, detect_handle: bool) -> str:
        if entry.model_id in self._keys:  # hashed once per library (per worker)
            return self._keys[entry.model_id]
        data = entry.path.read_bytes()
        deps = [(os.path.relpath(d, entry.path.parent), sha256_file(d))
                for d in mesh_clean.referenced_files(entry.path, data)[0]]
        settings = {"up": cfg.up, "front": cfg.front, "handle": detect_handle,
                    "seed": self.rng_seed if detect_handle else None}
        key = self._keys[entry.model_id] = content_key(CACHE_VERSION, sha256_bytes(data), deps, settings)
        return key

    def _arrays(self, entry: MeshEntry) -> dict:
        cfg = self.folders[entry.folder]
        detect_handle = entry.cls_id == MUG_ID
        key = None
        if self.cache is not None:
            try:
                key = self._key(entry, cfg, detect_handle)
            except OSError as e:
                raise MeshSkipped("unreadable", entry.path, f"{type(e).__name__}: {e}") from None
            verdict = self.cache.load_json(key, ".skip.json")
            if verdict is not None and not (verdict["reason"] == "too_many_faces"
                                            and verdict.get("source_faces", 0) <= cfg.max_faces):
                raise MeshSkipped(verdict["reason"], entry.path, verdict.get("detail", ""))
            arrays = self.cache.load_npz(key)
            if arrays is not None:
                return arrays
        rng = np.random.default_rng(self.rng_seed)
        try:
            arrays = mesh_clean.prepare_mesh(entry.path, cfg.up, cfg.front, cfg.max_faces, detect_handle, rng,
                                             sandbox=Path(cfg.path).expanduser())
        except MeshSkipped as err:
            # Remember verdicts that depend on the bytes alone; "unreadable" may also mean a
            # missing optional package or a passing I/O error, so it is retried next run.
            if self.cache is not None and key is not None and err.reason != "unreadable":
                n = re.match(r"(\d+) faces", err.detail)
                self.cache.save_json(key, {"reason": err.reason, "detail": err.detail,
                                           "source_faces": int(n.group(1)) if n else 0}, ".skip.json")
            raise
        if self.cache is not None and key is not None:
            self.cache.save_npz(key, arrays)
        return arrays

    def load(self, model_id: str) -> ObjectModel:
        """The model of ``model_id``, NOCS-normalised and cleaned (cached when possible).

        Raises :class:`MeshSkipped` (logged once, counted in ``report``) for unusable files.
        """
        entry = self.entry(model_id)
        # A fresh mesh object per call: callers may deform or recolour theirs.
        mesh, handle, info = mesh_clean.mesh_from_arrays(self._prepared(entry))
        mesh.metadata.update({"model_id": model_id, "source": str(entry.path), **info})
        return ObjectModel(model_id=model_id, category=entry.category, cls_id=entry.cls_id,
                           synset=entry.synset, mesh=mesh,
                           handle_faces=handle if entry.cls_id == MUG_ID else None, source=str(entry.path))

    def _prepared(self, entry: MeshEntry) -> dict:
        """The prepared arrays of a mesh: from memory, the disk cache, or processing."""
        model_id = entry.model_id
        if model_id in self._skipped:
            raise self._skipped[model_id]
        arrays = self._memory.get(model_id)
        if arrays is not None:
            self._memory.move_to_end(model_id)
            self.memory_hits += 1
        else:
            max_faces = self.folders[entry.folder].max_faces
            try:
                arrays = self._arrays(entry)
                n = _info(arrays)["source_faces"]
                if n > max_faces:  # cached under a larger limit
                    raise MeshSkipped("too_many_faces", entry.path, f"{n} faces > max_faces={max_faces}")
            except MeshSkipped as err:
                log.warning("skipping mesh %s: %s%s", err.path, err.reason, f" ({err.detail})" if err.detail else "")
                self._skipped[model_id] = err
                self.report.add_skip(err)
                raise
            if self._memory_items > 0:
                self._memory[model_id] = arrays
                while len(self._memory) > self._memory_items:
                    self._memory.popitem(last=False)
            if model_id not in self._loaded:
                self._loaded.add(model_id)
                self.report.loaded += 1
        return arrays

    def validate(self, categories: list[str], splits: list[str] = SPLITS) -> SkipReport:
        """Load every mesh of ``categories`` x ``splits``; counts by reason.

        Run it once before rendering: with a cache, the unusable files are recorded for the
        libraries that later processes build (see the skip manifest above). Raises
        :class:`NoUsableMeshError` naming every (category, split) left without a usable mesh,
        with what was indexed and why it was skipped.
        """
        for c in categories:
            for s in splits:
                self._check_query(c, s)
        report = SkipReport()
        empty, checked = [], []
        for c in categories:
            for s in splits:
                ids = self._by_key.get((c, s), [])
                checked += ids
                skipped: Counter = Counter()
                for model_id in ids:
                    try:
                        self._prepared(self._entries[model_id])
                        report.loaded += 1
                    except MeshSkipped as err:
                        report.add_skip(err)
                        skipped[err.reason] += 1
                usable = len(ids) - sum(skipped.values())
                report.usable.setdefault(c, {})[s] = usable
                if usable == 0:
                    reasons = ", ".join(f"{r}: {n}" for r, n in sorted(skipped.items()))
                    why = f"{len(ids)} indexed, all skipped ({reasons})" if ids else "none indexed"
                    empty.append(f"{c!r} ({s}: {why})")
        self._excluded.update(m for m in checked if m in self._skipped)
        self._write_manifest(checked)
        if empty:
            folders = [f"{f.path} [{f.layout}]" for f in self.folders]
            raise NoUsableMeshError(f"no usable mesh for {'; '.join(empty)} in mesh folders {folders}; check "
                                    "the folder layout, its categories mapping and split, or drop the category")
        log.info("%s", report.summary())
        return report
