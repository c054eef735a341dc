"""The categories of the NOCS benchmarks and the camera intrinsics of CAMERA25 / REAL275.

Ids are the 1-based class ids written to files (``_meta.txt``, ``_label.pkl``): 0 is a
distractor / background object, 1..6 the six categories (NOCS, Wang et al., CVPR 2019).
Symmetry: bottle, bowl and can are rotationally symmetric about the NOCS y axis; a mug only
when its handle is not visible in the frame. :func:`is_symmetric` is the one home of that rule;
:data:`SYMMETRY_TABLE` and :func:`symmetric_mask` are its batch form (the torch form,
``augment.step.symmetric_tensor``, indexes the same table).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Category:
    cls_id: int
    name: str
    synset: str
    symmetric: bool  # rotational symmetry about NOCS +y (mug: only with hidden handle)
    # Default metric size range of the tight box diagonal, metres (from real objects in
    # REAL275 / ShapeNet-sized household objects). Sampling draws the diagonal from here.
    diagonal_range_m: tuple[float, float]


CATEGORIES: tuple[Category, ...] = (
    Category(1, "bottle", "02876657", True, (0.16, 0.32)),
    Category(2, "bowl", "02880940", True, (0.13, 0.24)),
    Category(3, "camera", "02942699", False, (0.12, 0.20)),
    Category(4, "can", "02946921", True, (0.12, 0.20)),
    Category(5, "laptop", "03642806", False, (0.30, 0.48)),
    Category(6, "mug", "03797390", False, (0.12, 0.18)),
)
CATEGORY_NAMES: tuple[str, ...] = tuple(c.name for c in CATEGORIES)
BY_NAME: dict[str, Category] = {c.name: c for c in CATEGORIES}
BY_ID: dict[int, Category] = {c.cls_id: c for c in CATEGORIES}
BY_SYNSET: dict[str, Category] = {c.synset: c for c in CATEGORIES}
DISTRACTOR_NAME = "distractor"
DISTRACTOR_ID = 0
SYMMETRIC_IDS = frozenset(c.cls_id for c in CATEGORIES if c.symmetric)
MUG_ID = BY_NAME["mug"].cls_id


def category(name_or_id: str | int) -> Category:
    """Look a category up by name ('mug') or 1-based id (6); a clear error otherwise."""
    table = BY_ID if isinstance(name_or_id, (int, np.integer)) else BY_NAME
    try:
        return table[name_or_id]  # type: ignore[index]
    except KeyError:
        raise KeyError(
            f"unknown category {name_or_id!r}; expected one of {list(CATEGORY_NAMES)} "
            f"or ids 1..{len(CATEGORIES)}"
        ) from None


def is_symmetric(cls_id: int, handle_visible: bool | int = True) -> bool:
    """Whether rotation about NOCS +y is unobservable for this instance: bottle, bowl, can
    always; a mug only when its handle is hidden (``handle_visible`` false)."""
    if cls_id == MUG_ID:
        return not bool(handle_visible)
    return cls_id in SYMMETRIC_IDS


# is_symmetric for every class id 0..255 (the range of a uint8 class map): row 0 with the
# handle hidden, row 1 visible; index ``SYMMETRY_TABLE[handle_visible, cls_id]``.
SYMMETRY_TABLE = np.array([[is_symmetric(c, visible) for c in range(256)] for visible in (False, True)])
SYMMETRY_TABLE.setflags(write=False)


def symmetric_mask(cls_id, handle_visible=None) -> np.ndarray:
    """:func:`is_symmetric` per instance: ``cls_id`` (K,) 1-based ids, ``handle_visible`` (K,)
    bools (None: all visible) -> (K,) bool."""
    ids = np.asarray(cls_id, dtype=np.int64)
    visible = np.ones(ids.shape, bool) if handle_visible is None else np.asarray(handle_visible, dtype=bool)
    return SYMMETRY_TABLE[visible.astype(np.int64), ids]


# Intrinsics, OpenCV convention (pixel centres at integer coordinates), 640x480.
CAMERA_K = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])
REAL_K = np.array([[591.0125, 0.0, 322.525], [0.0, 590.16775, 244.11084], [0.0, 0.0, 1.0]])
IMAGE_WIDTH = 640
IMAGE_HEIGHT = 480
