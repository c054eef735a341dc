"""The detected support planes of backgrounds, cached: in memory per process and, with a disk
cache, by content (the background's :meth:`~datagen.assets.sources.BackgroundSource.content_key`,
the detection code and its parameters), so a plane is detected once per background ever.

A background without a usable plane is remembered too (in memory and on disk) and raises
a frame :class:`~nocsforge_core.skips.Skipped` ``("no_plane", ...)`` at every later request.
"""
from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np

from datagen import support_plane as plane_detection
from datagen.assets.base import Background
from datagen.assets.cache import DiskCache, code_digest
from datagen.assets.sources import BackgroundSource
from datagen.support_plane import NoSupportPlaneError, SupportPlane, detect_support_plane
from nocsforge_core.skips import Skipped
from nocsforge_core.files import content_key
from nocsforge_core.seeds import hash_int

_FIELDS = ("normal", "d", "inlier_mask", "origin", "axes", "polygon")


def _plane_seed(bg_id: str) -> int:
    # The id's own hash, not nocsforge_core.seeds.stable_seed (which hashes repr(parts)): that
    # would seed RANSAC differently and so move placements on every background.
    return hash_int(bg_id)


@lru_cache(maxsize=1)
def _detector_digest() -> str:
    return code_digest(plane_detection)


class PlaneCache:
    """Support planes of the backgrounds of ``source``, detected with the scene's
    ``inlier_threshold_m`` and ``max_angle_deg``; ``cache``: a disk cache (namespace
    ``planes``) or None."""

    def __init__(self, source: BackgroundSource, inlier_threshold_m: float, max_angle_deg: float,
                 cache: DiskCache | None = None):
        self.source = source
        self.params = {"inlier_threshold_m": inlier_threshold_m, "max_angle_deg": max_angle_deg}
        self.cache = cache
        self._planes: dict[str, SupportPlane] = {}
        self._errors: dict[str, str] = {}

    def is_cached(self, bg_id: str) -> bool:
        """Whether the disk cache holds the plane (or the no-plane verdict) of ``bg_id``."""
        if self.cache is None:
            return False
        key = content_key(_detector_digest(), self.source.content_key(bg_id), self.params)
        return self.cache.path(key, ".npz").is_file()

    def get(self, bg_id: str, background: Callable[[str], Background]) -> SupportPlane:
        """The plane of ``bg_id``; ``background(bg_id)`` gives its pixels when they are needed
        (a miss). Raises Skipped("no_plane") for a background without one."""
        if bg_id in self._planes:
            return self._planes[bg_id]
        if bg_id in self._errors:
            raise Skipped("no_plane", self._errors[bg_id])
        bg = background(bg_id)  # first: its own skips (unreadable, wrong size) take precedence
        key = None
        if self.cache is not None:
            key = content_key(_detector_digest(), self.source.content_key(bg_id), self.params)
            hit = self.cache.load_npz(key)
            if hit is not None:
                if "error" in hit:
                    self._errors[bg_id] = bytes(hit["error"]).decode()
                    raise Skipped("no_plane", self._errors[bg_id])
                plane = SupportPlane(hit["normal"], float(hit["d"]), hit["inlier_mask"], hit["origin"], hit["axes"],
                                     hit["polygon"])
                self._planes[bg_id] = plane
                return plane
        try:
            plane = detect_support_plane(bg.depth, bg.K, np.random.default_rng(_plane_seed(bg_id)), **self.params)
        except NoSupportPlaneError as err:
            self._errors[bg_id] = f"{bg_id}: {err}"
            if self.cache is not None:
                self.cache.save_npz(key, {"error": np.frombuffer(self._errors[bg_id].encode(), np.uint8)})
            raise Skipped("no_plane", self._errors[bg_id]) from None
        if self.cache is not None:
            self.cache.save_npz(key, {f: np.float64(plane.d) if f == "d" else getattr(plane, f) for f in _FIELDS})
        self._planes[bg_id] = plane
        return plane
