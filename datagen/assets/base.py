"""The two asset types every source produces: :class:`ObjectModel` and :class:`Background`.

Both are frozen records compared and hashed by identity: a library caches one instance per id
and hands the same object to every frame, so nothing downstream may rebind their fields
(statistics derived from them, such as a background's brightness or noise level, are cached
beside them, not written into them).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One object instance, ready to place.

    mesh: in the NOCS frame: +y up, front -z, tight axis-aligned box centred at the origin,
        space diagonal 1 (so vertices lie in [-0.5, 0.5]). Coloured with vertex colours
        (``mesh.visual.vertex_colors``, RGBA uint8) or a texture (``TextureVisuals``).
    handle_faces: for mugs, a (F,) bool array marking the faces of the handle (used for the
        per-frame handle visibility label); None for every other category.
    """

    model_id: str  # unique and filesystem-safe: becomes obj_models/<split>/<synset>/<model_id>/
    category: str  # one of nocsforge_core.categories.CATEGORY_NAMES, or "distractor"
    cls_id: int  # 1-based class id; 0 for distractors
    synset: str  # ShapeNet synset id written to _meta.txt
    mesh: trimesh.Trimesh
    handle_faces: np.ndarray | None = None
    source: str = ""  # where it came from, for error messages and the manifest

    @property
    def extents(self) -> np.ndarray:
        """Tight box extents in NOCS units (norm 1 for a normalised mesh)."""
        return np.asarray(self.mesh.extents, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Background:
    """One real or simulated RGB-D view of a table top.

    rgb: (H, W, 3) uint8, RGB order. depth: (H, W) float32 metres along the optical axis
    (z in the OpenCV camera frame), 0 = no measurement. K: (3, 3) OpenCV intrinsics
    (pixel centres at integer coordinates).
    """

    bg_id: str  # unique and filesystem-safe
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    source: str = ""
    info: dict = field(default_factory=dict)  # free-form facts (e.g. the simulated light); read only

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[0])
