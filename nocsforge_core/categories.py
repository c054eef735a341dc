"""The categories of the NOCS benchmarks (the built-in default category set) and the camera intrinsics of CAMERA25 / REAL275.

Ids are the 1-based class ids written to files (``_meta.txt``, ``_label.pkl``): 0 is a
distractor / background object, 1..6 the six categories (NOCS, Wang et al., CVPR 2019).
Symmetry: bottle, bowl and can are rotationally symmetric about the NOCS y axis; a mug only
when its handle is not visible in the frame. :func:`is_symmetric` is the one home of that rule;
:data:`SYMMETRY_TABLE` and :func:`symmetric_mask` are its batch form (the torch form,
``augment.step.symmetric_tensor``, indexes the same table). Any other set of categories, its
symmetries included: :mod:`nocsforge_core.category_set` (this module is its NOCS view).
"""
from __future__ import annotations

import numpy as np

from nocsforge_core.category_set import (  # noqa: F401  (re-exported)
    DISTRACTOR_ID,
    DISTRACTOR_NAME,
    CategoryDef,
    CategorySet,
    load_category_set,
)

Category = CategoryDef  # the name this module's categories had; ``cls_id`` / ``symmetric`` kept

# The built-in NOCS set (nocsforge_core/builtin/categories/nocs.yaml): the module-level names
# below are its view, so code that knows only the six categories keeps working unchanged.
NOCS: CategorySet = load_category_set("nocs")
CATEGORIES: tuple[Category, ...] = NOCS.categories
CATEGORY_NAMES: tuple[str, ...] = NOCS.names
BY_NAME: dict[str, Category] = NOCS.by_name
BY_ID: dict[int, Category] = NOCS.by_id
BY_SYNSET: dict[str, Category] = NOCS.by_synset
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
    always; a mug only when its handle is hidden (``handle_visible`` false). The rule of any
    set: :meth:`CategorySet.is_symmetric`."""
    return NOCS.is_symmetric(cls_id, handle_visible)


# is_symmetric for every class id 0..255 (the range of a uint8 class map): row 0 with the
# handle hidden, row 1 visible; index ``SYMMETRY_TABLE[handle_visible, cls_id]``.
SYMMETRY_TABLE = NOCS.symmetry_table


def symmetric_mask(cls_id, handle_visible=None) -> np.ndarray:
    """:func:`is_symmetric` per instance: ``cls_id`` (K,) 1-based ids, ``handle_visible`` (K,)
    bools (None: all visible) -> (K,) bool."""
    return NOCS.symmetric_mask(cls_id, handle_visible)


# Intrinsics, OpenCV convention (pixel centres at integer coordinates), 640x480.
CAMERA_K = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])
REAL_K = np.array([[591.0125, 0.0, 322.525], [0.0, 590.16775, 244.11084], [0.0, 0.0, 1.0]])
IMAGE_WIDTH = 640
IMAGE_HEIGHT = 480
