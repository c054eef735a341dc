"""Asset sources: where a library's object models and backgrounds come from.

Two small interfaces, each implemented by the built-in procedural assets and by users' folders:

- :class:`MeshSource`: ``model_ids(category, split)`` (sorted ids), ``load(model_id)`` (an
  :class:`~datagen.assets.base.ObjectModel`, or a mesh :class:`~nocsforge_core.skips.Skipped`
  for an unusable file) and ``validate(categories)`` (check everything up front; a report
  with ``summary()``, or None when there is nothing to check). Implemented by
  :class:`BuiltinMeshes` and :class:`datagen.assets.mesh_folders.MeshLibrary`.
- :class:`BackgroundSource`: ``ids(split)``, ``load(bg_id)`` (a
  :class:`~datagen.assets.base.Background`, or
  background :class:`~nocsforge_core.skips.Skipped`), ``content_key(bg_id)`` (a
  digest of everything its pixels depend on, for caches of results derived from it, such as
  its support plane) and ``validate()``. Implemented by :class:`BuiltinBackgrounds` and
  :class:`datagen.assets.background_folders.BackgroundLibrary`.

Sources know nothing of scenes or frames: :class:`datagen.assets.library.AssetLibrary` picks
them from a scene config and adds what frames need (deformed instances, support planes,
background statistics, the size check, counted skips).
"""
from __future__ import annotations

import dataclasses
import gzip
import json
from collections.abc import Sequence
from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np

import augment.depth
from datagen.assets import procedural_backgrounds, procedural_meshes
from datagen.assets.base import Background, ObjectModel
from datagen.assets.cache import DiskCache, code_digest
from nocsforge_core.categories import CATEGORY_NAMES, DISTRACTOR_NAME, NOCS, CategorySet
from nocsforge_core.files import atomic_write_bytes, content_key, to_jsonable

__all__ = ["MeshSource", "BackgroundSource", "Report", "BuiltinMeshes", "BuiltinBackgrounds",
           "parse_builtin_model_id", "parse_builtin_background_id"]


@runtime_checkable
class Report(Protocol):
    """What a validation returns: counts, printable as one line."""

    def summary(self) -> str: ...


@runtime_checkable
class MeshSource(Protocol):
    """Object models by category and split (see the module docstring)."""

    def model_ids(self, category: str, split: str) -> Sequence[str]: ...

    def load(self, model_id: str) -> ObjectModel: ...

    def validate(self, categories: list[str], splits: list[str]) -> Report | None:
        """Check every model of ``categories`` in ``splits`` once; a report of the skips."""
        ...


@runtime_checkable
class BackgroundSource(Protocol):
    """RGB-D backgrounds by split (see the module docstring)."""

    def ids(self, split: str) -> Sequence[str]: ...

    def load(self, bg_id: str) -> Background: ...

    def content_key(self, bg_id: str) -> str: ...

    def validate(self) -> Report | None: ...


# -- built-in meshes ----------------------------------------------------------------------------

def parse_builtin_model_id(model_id: str) -> tuple[str, str, int]:
    """``"nf-<category>-<split>-<index>"`` (as :func:`procedural_meshes.builtin_model_ids`
    makes them) -> (category, split, index); KeyError for any other id."""
    parts = model_id.split("-")
    if len(parts) != 4 or parts[0] != "nf" or parts[1] not in (*CATEGORY_NAMES, DISTRACTOR_NAME):
        raise KeyError(f"not a built-in model id: {model_id!r}")
    return parts[1], parts[2], int(parts[3])


@lru_cache(maxsize=1)
def _mesh_generator_digest() -> str:
    """The code that makes built-in meshes, and the trimesh that exports their OBJ text."""
    import trimesh

    from datagen.assets import mesh_parts

    return content_key(code_digest(procedural_meshes, mesh_parts), trimesh.__version__)


class BuiltinMeshes:
    """The procedural pools of :mod:`datagen.assets.procedural_meshes` (nothing to validate).

    With a ``cache`` (namespace ``meshes``) a model is built once per machine: its arrays go
    to ``<key>.npz`` and its ``model.obj`` text (trimesh's export, as :func:`datagen.write.write_model`
    writes it) to ``<key>.obj``; a cached and a fresh model have the same vertices, faces,
    colours and handle faces, so frames render the same pixels.

    ``categories``: the scene's set; its categories with ``builtin_meshes`` take the
    procedural meshes of the NOCS category of that name, with the set's id and synset."""

    def __init__(self, cache: DiskCache | None = None, categories: CategorySet = NOCS):
        self.cache = cache
        self.categories = categories
        self._remap = categories != NOCS  # by value: a set reaches workers pickled

    def model_ids(self, category: str, split: str) -> tuple[str, ...]:
        if self._remap and category != DISTRACTOR_NAME:
            c = self.categories.by_name.get(category)
            if c is None or not c.builtin_meshes or category not in CATEGORY_NAMES:
                return ()
        return tuple(procedural_meshes.builtin_model_ids(category, split))

    def load(self, model_id: str) -> ObjectModel:
        model = self._load(model_id)
        if not self._remap or model.category == DISTRACTOR_NAME:
            return model
        c = self.categories.by_name[model.category]
        return dataclasses.replace(model, cls_id=c.cls_id, synset=c.file_synset)

    def content_key(self, model_id: str) -> str:
        return content_key(_mesh_generator_digest(), model_id)

    def is_cached(self, model_id: str) -> bool:
        """Whether both cache entries of ``model_id`` exist (no cache: False)."""
        if self.cache is None:
            return False
        key = self.content_key(model_id)
        return self.cache.path(key, ".npz").is_file() and self.cache.path(key, _OBJ).is_file()

    def _load(self, model_id: str) -> ObjectModel:
        category, split, index = parse_builtin_model_id(model_id)
        if self.cache is None:
            return procedural_meshes.builtin_model(category, split, index)
        key = self.content_key(model_id)
        hit = self.cache.load_npz(key)
        if hit is not None and self.cache.path(key, _OBJ).is_file():
            return _model_from_arrays(model_id, category, hit)
        model = procedural_meshes.builtin_model(category, split, index)
        faces = model.mesh.faces  # int32 on disk (half the bytes), int64 again on load
        arrays = {"vertices": model.mesh.vertices,
                  "faces": faces.astype(np.int32) if faces.size and faces.max() < 2**31 else faces,
                  "vertex_colors": model.mesh.visual.vertex_colors, "cls_id": np.int64(model.cls_id),
                  "synset": np.frombuffer(model.synset.encode(), np.uint8),
                  "source": np.frombuffer(model.source.encode(), np.uint8)}
        if model.handle_faces is not None:
            arrays["handle_faces"] = np.asarray(model.handle_faces, dtype=bool)
        # The OBJ first: the npz entry is the one ``load`` looks for.
        atomic_write_bytes(self.cache.path(key, _OBJ), gzip.compress(_export_obj(model).encode(), 6))
        self.cache.save_npz(key, arrays)
        return model

    def obj_text(self, model_id: str) -> str | None:
        """The cached ``model.obj`` text of ``model_id``, or None (no cache, not cached)."""
        if self.cache is None or AUG_SEP_CHAR in model_id:
            return None
        try:
            return gzip.decompress(self.cache.path(self.content_key(model_id), _OBJ).read_bytes()).decode()
        except (OSError, KeyError, EOFError):
            return None

    def validate(self, categories: list[str], splits: list[str] | None = None) -> None:
        return None  # built-in meshes are valid by construction


_OBJ = ".obj.gz"
AUG_SEP_CHAR = "~"  # deformed-instance ids (datagen.assets.library.AUG_SEP) are never cached


def _export_obj(model: ObjectModel) -> str:
    """``model.obj`` text of a model: trimesh's OBJ export, no normals or texture."""
    obj = model.mesh.export(file_type="obj", include_normals=False, include_texture=False)
    return obj.decode() if isinstance(obj, bytes) else obj


def _model_from_arrays(model_id: str, category: str, a: dict) -> ObjectModel:
    import trimesh

    mesh = trimesh.Trimesh(vertices=a["vertices"], faces=a["faces"].astype(np.int64), vertex_colors=a["vertex_colors"], process=False)
    return ObjectModel(model_id=model_id, category=category, cls_id=int(a["cls_id"]),
                       synset=bytes(a["synset"]).decode(), mesh=mesh, handle_faces=a.get("handle_faces"),
                       source=bytes(a["source"]).decode())


# -- built-in backgrounds -----------------------------------------------------------------------

def parse_builtin_background_id(bg_id: str) -> tuple[str, int]:
    """``"nf-bg-<split>-<index>"`` -> (split, index); KeyError for any other id."""
    parts = bg_id.split("-")
    if len(parts) != 4 or parts[:2] != ["nf", "bg"]:
        raise KeyError(f"not a built-in background id: {bg_id!r}")
    return parts[2], int(parts[3])


@lru_cache(maxsize=1)
def _generator_digest() -> str:
    """The code that makes built-in backgrounds (generator and sensor model)."""
    return code_digest(procedural_backgrounds, augment.depth)


# These JSON-able facts of ``info`` travel through the disk cache, and the clean depth as an
# array beside the sensor depth: the compositor runs ``output.depth_sensor_on_background`` on
# it (without it, a cached background's sensor depth got a second sensor). The surface ids,
# ground truth for tests only, stay out.
_CACHED_INFO = ("light", "plane", "camera")


class BuiltinBackgrounds:
    """The procedural pools of :mod:`datagen.assets.procedural_backgrounds`, rendered at the
    scene's ``width`` x ``height`` through ``K``; kept in ``cache`` (namespace
    ``backgrounds``) when given. A cached and a fresh background have the same pixels."""

    def __init__(self, width: int, height: int, K: np.ndarray, cache: DiskCache | None = None):
        self.width, self.height = int(width), int(height)
        self.K = np.asarray(K, dtype=np.float64)
        self.cache = cache

    def ids(self, split: str) -> tuple[str, ...]:
        return tuple(f"nf-bg-{split}-{i:04d}" for i in range(procedural_backgrounds.POOL_SIZES[split]))

    def content_key(self, bg_id: str) -> str:
        """What makes the background: the generator's code, its id, the size and K (hashing
        the decoded pixels would cost more)."""
        return content_key(_generator_digest(), bg_id, self.width, self.height, self.K.tolist())

    def is_cached(self, bg_id: str) -> bool:
        """Whether the disk cache holds ``bg_id`` (no cache: False)."""
        return self.cache is not None and self.cache.path(self.content_key(bg_id), ".npz").is_file()

    def load(self, bg_id: str) -> Background:
        split, index = parse_builtin_background_id(bg_id)
        key = None
        if self.cache is not None:
            key = self.content_key(bg_id)
            hit = self.cache.load_npz(key)
            if hit is not None and "depth_clean" in hit:  # an entry without it (older code): made again
                info = {**json.loads(bytes(hit["info"]).decode()), "depth_clean": hit["depth_clean"]}
                return Background(bg_id, hit["rgb"], hit["depth"], hit["K"], f"builtin:{bg_id}", info)
        bg = procedural_backgrounds.builtin_background(split, index, width=self.width, height=self.height, K=self.K)
        if self.cache is None:
            return bg
        info = {k: v for k, v in bg.info.items() if k in _CACHED_INFO}
        self.cache.save_npz(key, {"rgb": bg.rgb, "depth": bg.depth, "K": np.asarray(bg.K),
                                  "depth_clean": bg.info["depth_clean"],
                                  "info": np.frombuffer(json.dumps(to_jsonable(info)).encode(), np.uint8)})
        return Background(bg.bg_id, bg.rgb, bg.depth, bg.K, bg.source, {**info, "depth_clean": bg.info["depth_clean"]})

    def validate(self) -> None:
        return None
