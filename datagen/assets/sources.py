"""Asset sources: where a library's object models and backgrounds come from.

Two small interfaces, each implemented by the built-in procedural assets and by users' folders:

- :class:`MeshSource`: ``model_ids(category, split)`` (sorted ids), ``load(model_id)`` (an
  :class:`~datagen.assets.base.ObjectModel`, or :class:`~datagen.assets.mesh_clean.MeshSkipped`
  for an unusable file) and ``validate(categories)`` (check everything up front; a report
  with ``summary()``, or None when there is nothing to check). Implemented by
  :class:`BuiltinMeshes` and :class:`datagen.assets.mesh_folders.MeshLibrary`.
- :class:`BackgroundSource`: ``ids(split)``, ``load(bg_id)`` (a
  :class:`~datagen.assets.base.Background`, or
  :class:`~datagen.assets.background_readers.BackgroundSkipped`), ``content_key(bg_id)`` (a
  digest of everything its pixels depend on, for caches of results derived from it, such as
  its support plane) and ``validate()``. Implemented by :class:`BuiltinBackgrounds` and
  :class:`datagen.assets.background_folders.BackgroundLibrary`.

Sources know nothing of scenes or frames: :class:`datagen.assets.library.AssetLibrary` picks
them from a scene config and adds what frames need (deformed instances, support planes,
background statistics, the size check, counted skips).
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np

import augment.depth
from datagen.assets import procedural_backgrounds, procedural_meshes
from datagen.assets.base import Background, ObjectModel
from datagen.assets.cache import DiskCache, code_digest
from nocsforge.categories import CATEGORY_NAMES, DISTRACTOR_NAME
from nocsforge.files import content_key, to_jsonable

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

    def validate(self, categories: list[str]) -> Report | None: ...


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


class BuiltinMeshes:
    """The procedural pools of :mod:`datagen.assets.procedural_meshes` (nothing to validate)."""

    def model_ids(self, category: str, split: str) -> tuple[str, ...]:
        return tuple(procedural_meshes.builtin_model_ids(category, split))

    def load(self, model_id: str) -> ObjectModel:
        return procedural_meshes.builtin_model(*parse_builtin_model_id(model_id))

    def validate(self, categories: list[str]) -> None:
        return None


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


# Only these JSON-able facts of ``info`` travel through the disk cache (the clean depth and
# the surface ids, ground truth for tests, stay out of it).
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

    def load(self, bg_id: str) -> Background:
        split, index = parse_builtin_background_id(bg_id)
        key = None
        if self.cache is not None:
            key = self.content_key(bg_id)
            hit = self.cache.load_npz(key)
            if hit is not None:
                info = json.loads(bytes(hit["info"]).decode())
                return Background(bg_id, hit["rgb"], hit["depth"], hit["K"], f"builtin:{bg_id}", info)
        bg = procedural_backgrounds.builtin_background(split, index, width=self.width, height=self.height, K=self.K)
        if self.cache is None:
            return bg
        info = {k: v for k, v in bg.info.items() if k in _CACHED_INFO}
        self.cache.save_npz(key, {"rgb": bg.rgb, "depth": bg.depth, "K": np.asarray(bg.K),
                                  "info": np.frombuffer(json.dumps(to_jsonable(info)).encode(), np.uint8)})
        return Background(bg.bg_id, bg.rgb, bg.depth, bg.K, bg.source, info)

    def validate(self) -> None:
        return None
