"""Users' mesh folders as a model library, parallel to the built-in procedural meshes.

:mod:`datagen.assets.mesh_index` finds the meshes of each ``objects.folders`` entry (layouts
``shapenet``, ``nocs``, ``plain``, ``auto``; model ids; train / val splits); its public names
are re-exported here. Every mesh is prepared by :mod:`datagen.assets.mesh_clean` and cached by
content (:class:`datagen.assets.cache.DiskCache`): the key covers the bytes of the mesh file,
of the ``.mtl`` and texture files it references, the up / front settings, the category, the
face / texture / thickness limits, the handle fit's seed and a digest of the preparing code.
Validation checks every mesh of the requested categories before the seeded train / val split
is drawn over the usable ones (:func:`datagen.assets.mesh_index.assign_splits`).
"""
from __future__ import annotations

import json
import logging
import os
import re
from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from datagen.assets import mesh_clean
from nocsforge_core import mesh_orient
from datagen.assets.base import ObjectModel
from datagen.assets.cache import DiskCache, StampedManifest, code_digest
from datagen.assets.mesh_index import (MESH_SUFFIXES, PLAIN_DISTRACTOR_SYNSET, SPLITS, MeshEntry, MeshFolderConfig,
                                       MeshOverride, assign_splits, detect_mesh_layout, index_folder, sanitise,
                                       seeded_val_ids)
from nocsforge_core.categories import DISTRACTOR_NAME, NOCS, CategorySet
from nocsforge_core.files import content_key, file_stamp, sha256_bytes, sha256_file
from nocsforge_core.skips import Skipped

__all__ = ["MeshFolderConfig", "MeshOverride", "MeshLibrary", "MeshEntry", "SkipReport", "NoUsableMeshError",
           "MESH_SUFFIXES", "PLAIN_DISTRACTOR_SYNSET", "detect_mesh_layout", "sanitise", "seeded_val_ids"]

log = logging.getLogger(__name__)

CACHE_VERSION = "nocsforge-mesh-2"  # with the code digest below: an edit never serves stale meshes


@lru_cache(maxsize=1)
def _code_version() -> str:
    """The code that prepares meshes (its digest is part of every mesh cache key)."""
    from datagen.assets import mesh_handles, mesh_load, mesh_simplify
    from nocsforge_core import mesh_orient

    return content_key(CACHE_VERSION, code_digest(mesh_clean, mesh_load, mesh_handles, mesh_orient, mesh_simplify))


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

    def add_skip(self, err: Skipped) -> None:
        self.skipped[err.reason] += 1
        self.files.append((err.path, err.reason, err.detail))

    def summary(self) -> str:
        reasons = ", ".join(f"{r}: {n}" for r, n in sorted(self.skipped.items()))
        return f"meshes: {self.loaded} loaded, {self.total_skipped} skipped" + (f" ({reasons})" if reasons else "")


class NoUsableMeshError(ValueError):
    """A requested category has no usable mesh in a split (raised before any rendering)."""


def _info(arrays: dict) -> dict:
    return json.loads(np.asarray(arrays["info_json"], np.uint8).tobytes().decode())


class MeshLibrary:
    """Meshes of some folders, by category and split, loaded lazily and cached by content.

    ``model_ids(category, split)`` / ``load(model_id)`` mirror the built-in
    ``builtin_model_ids`` / ``builtin_model``; ``validate`` loads everything a run needs up
    front, and the meshes it finds unusable are left out of ``model_ids`` from then on.

    cache_dir: where prepared meshes are kept (``<cache_dir>/meshes``); None keeps only the
    last ``memory_items`` in memory. rng_seed: seeds the surface sampling of the mug-handle
    fit (so it is part of a mug's cache key). categories: the category set whose folders,
    synsets, ids and orientation rules are read (default NOCS).
    """

    def __init__(self, folders: list[MeshFolderConfig], cache_dir: Path | None = None, rng_seed: int = 0,
                 memory_items: int = 16, categories: CategorySet = NOCS):
        self.categories = categories
        self.folders = [f if isinstance(f, MeshFolderConfig) else MeshFolderConfig.model_validate(f)
                        for f in folders]
        self.cache = DiskCache(cache_dir, "meshes") if cache_dir is not None else None
        self.rng_seed = int(rng_seed)
        self.report = SkipReport()  # everything loaded or skipped by this library so far
        self._entries: dict[str, MeshEntry] = {}
        self._skipped: dict[str, Skipped] = {}
        self._loaded: set[str] = set()
        self._keys: dict[str, str] = {}
        self._excluded: set[str] = set()  # found unusable by a validation: not in model_ids
        self._manifest = None if self.cache is None else StampedManifest(self.cache.root / "skips.json")
        # the last ``memory_items`` prepared meshes, by id (a miss: the disk cache or processing)
        self._in_memory = lru_cache(maxsize=max(int(memory_items), 0))(self._read_prepared)
        self._layouts = []
        for i, cfg in enumerate(self.folders):
            root = Path(cfg.path).expanduser()
            self._layouts.append(cfg.layout if cfg.layout != "auto" or not root.is_dir() else detect_mesh_layout(root))
            for entry in index_folder(i, cfg, set(self._entries), categories):
                self._add(entry)
        self._by_key: dict[tuple[str, str], list[str]] = {}
        self._apply_skip_manifest()
        self._split()

    def _split(self) -> None:
        """Seeded splits over the meshes not known to be unusable (re-run after a validation:
        broken meshes never fill a split while good ones exist), then the sorted id lists."""
        for i, cfg in enumerate(self.folders):
            mine = [e for e in self._entries.values() if e.folder == i]
            for e in assign_splits(mine, cfg, self._layouts[i], self._excluded):
                self._entries[e.model_id] = e
        self._by_key = {}
        for e in self._entries.values():
            self._by_key.setdefault((e.category, e.split), []).append(e.model_id)
        for ids in self._by_key.values():
            ids.sort()

    def _add(self, entry: MeshEntry) -> None:
        old = self._entries.get(entry.model_id)
        if old is not None:
            log.warning("model %s found again at %s; keeping %s", entry.model_id, entry.path, old.path)
            return
        self._entries[entry.model_id] = entry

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
                err = Skipped.mesh(rec["reason"], entry.path, rec.get("detail", ""))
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
    def _check_query(self, category: str, split: str) -> None:
        names = self.categories.names
        if category not in (*names, DISTRACTOR_NAME):
            raise KeyError(f"unknown category {category!r}; expected one of {[*names, DISTRACTOR_NAME]}")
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
        settings = {"up": entry.up, "front": entry.front, "category": entry.category, "handle": detect_handle,
                    "seed": self.rng_seed if detect_handle else None, "face_budget": cfg.face_budget,
                    "max_texture_px": cfg.max_texture_px, "min_thickness": cfg.min_thickness,
                    "check_frame": cfg.check_frame,
                    "rule": mesh_orient.OrientRule.of(entry.category, self.categories).key(), "how": entry.how}
        key = self._keys[entry.model_id] = content_key(_code_version(), sha256_bytes(data), deps, settings)
        return key

    def _arrays(self, entry: MeshEntry) -> dict:
        cfg = self.folders[entry.folder]
        detect_handle = entry.cls_id in self.categories.part_ids
        if entry.override is not None and entry.override.skip:
            why = entry.override.skip if isinstance(entry.override.skip, str) else "skip: true"
            raise Skipped.mesh("override", entry.path, f"per-file override: {why}")
        key = None
        if self.cache is not None:
            try:
                key = self._key(entry, cfg, detect_handle)
            except OSError as e:
                raise Skipped.mesh("unreadable", entry.path, f"{type(e).__name__}: {e}") from None
            verdict = self.cache.load_json(key, ".skip.json")
            if verdict is not None and not (verdict["reason"] == "too_many_faces"
                                            and verdict.get("source_faces", 0) <= cfg.max_faces):
                raise Skipped.mesh(verdict["reason"], entry.path, verdict.get("detail", ""))
            arrays = self.cache.load_npz(key)
            if arrays is not None:
                return arrays
        rng = np.random.default_rng(self.rng_seed)
        try:
            arrays = mesh_clean.prepare_mesh(entry.path, entry.up, entry.front, cfg.max_faces, detect_handle, rng,
                                             sandbox=Path(cfg.path).expanduser(), category=entry.category,
                                             face_budget=cfg.face_budget, max_texture_px=cfg.max_texture_px,
                                             min_thickness=cfg.min_thickness, check_frame=cfg.check_frame,
                                             rule=mesh_orient.OrientRule.of(entry.category, self.categories),
                                             up_source=entry.how)
        except Skipped as err:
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

        Raises a mesh :class:`~nocsforge_core.skips.Skipped` (logged once, counted in
        ``report``) for unusable files.
        """
        entry = self.entry(model_id)
        # A fresh mesh object per call: callers may deform or recolour theirs.
        mesh, handle, info = mesh_clean.mesh_from_arrays(self._prepared(entry))
        mesh.metadata.update({"model_id": model_id, "source": str(entry.path), **info})
        return ObjectModel(model_id=model_id, category=entry.category, cls_id=entry.cls_id,
                           synset=entry.synset, mesh=mesh,
                           handle_faces=handle if entry.cls_id in self.categories.part_ids else None,
                           source=str(entry.path))

    @property
    def memory_hits(self) -> int:
        """Lookups answered by the in-memory cache of prepared meshes."""
        return self._in_memory.cache_info().hits

    def _prepared(self, entry: MeshEntry) -> dict:
        """The prepared arrays of a mesh: from memory, the disk cache, or processing."""
        model_id = entry.model_id
        if model_id in self._skipped:
            raise self._skipped[model_id]
        try:
            return self._in_memory(model_id)
        except Skipped as err:
            log.warning("skipping mesh %s: %s%s", err.path, err.reason, f" ({err.detail})" if err.detail else "")
            self._skipped[model_id] = err
            self.report.add_skip(err)
            raise

    def _read_prepared(self, model_id: str) -> dict:
        entry = self._entries[model_id]
        max_faces = self.folders[entry.folder].max_faces
        arrays = self._arrays(entry)
        n = _info(arrays)["source_faces"]
        if n > max_faces:  # cached under a larger limit
            raise Skipped.mesh("too_many_faces", entry.path, f"{n} faces > max_faces={max_faces}")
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
        # Every mesh of the categories, whatever its split: the seeded split is drawn after.
        checked = sorted(m for m, e in self._entries.items() if e.category in categories)
        for model_id in checked:
            try:
                self._prepared(self._entries[model_id])
                report.loaded += 1
            except Skipped as err:
                report.add_skip(err)
        self._excluded.update(m for m in checked if m in self._skipped)
        self._split()
        empty = []
        for c in categories:
            for s in splits:
                ids = self._by_key.get((c, s), [])
                skipped = Counter(self._skipped[m].reason for m in ids if m in self._skipped)
                usable = len(ids) - sum(skipped.values())
                report.usable.setdefault(c, {})[s] = usable
                if usable == 0:
                    reasons = ", ".join(f"{r}: {n}" for r, n in sorted(skipped.items()))
                    why = f"{len(ids)} indexed, all skipped ({reasons})" if ids else "none indexed"
                    empty.append(f"{c!r} ({s}: {why})")
        self._write_manifest(checked)
        if empty:
            folders = [f"{f.path} [{f.layout}]" for f in self.folders]
            raise NoUsableMeshError(f"no usable mesh for {'; '.join(empty)} in mesh folders {folders}; check "
                                    "the folder layout, its categories mapping and split, or drop the category")
        log.info("%s", report.summary())
        return report
