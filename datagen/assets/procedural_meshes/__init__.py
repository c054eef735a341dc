"""Built-in procedural meshes: parametric families of the six NOCS categories and of
distractors (class 0), deterministic per (category, split, index), with disjoint train and
val instance pools as in CAMERA25 (Wang et al., "Normalized Object Coordinate Space for
Category-Level 6D Object Pose and Size Estimation", CVPR 2019).

Every mesh is in the NOCS frame: +y up with the object standing on its bottom at y = min,
front facing -z, tight box centred at the origin with space diagonal 1 (ShapeNetCore
alignment, Chang et al. 2015, and the NOCS normalisation). Conventions per category:
- bottle, can: closed solids; a label's logo (if any) faces -z.
- bowl, mug: open on top, walls with a thickness and an inside (closed as solids).
- mug: the handle is on the +x side, in the x-y plane; ``handle_faces`` marks its faces.
- laptop: keyboard base at the bottom, hinge at the back (+z), lid opened 70-130 degrees so
  the screen faces the front (-z-ish).
- camera: lens along -z; the grip (if any) on +x, the photographer's right hand.
Every part is a watertight shell with outward faces; parts may overlap (no boolean union).
Colours are RGBA vertex colours. Shapes are drawn from ranges of real objects (REAL275 and
ShapeNet proportions: bottle height/diameter 2-5, bowl depth/diameter 0.25-0.6, can
height/diameter 1.1-2.2, laptop lid 70-130 degrees, ...).

The families live in :mod:`.containers` (bottle, bowl, can, mug), :mod:`.devices` (laptop,
camera) and :mod:`.distractors`, on the palettes of :mod:`.common` and the building blocks of
:mod:`datagen.assets.mesh_parts`. Run ``python -m datagen.assets.procedural_meshes sheet.png``
for a contact sheet (:mod:`.sheet`).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from datagen.assets import mesh_parts as mp
from datagen.assets.base import ObjectModel
from datagen.assets.procedural_meshes.palettes import pick
from datagen.assets.procedural_meshes.containers import make_bottle, make_bowl, make_can, make_mug
from datagen.assets.procedural_meshes.devices import make_camera, make_laptop
from datagen.assets.procedural_meshes.distractors import make_distractor
from nocsforge_core.categories import BY_NAME, CATEGORY_NAMES, DISTRACTOR_ID, DISTRACTOR_NAME
from nocsforge_core.seeds import hash_int, make_rng

POOL_SIZES: dict[str, dict[str, int]] = {name: {"train": 400, "val": 60} for name in CATEGORY_NAMES}
POOL_SIZES[DISTRACTOR_NAME] = {"train": 480, "val": 80}
SPLITS = ("train", "val")
_SEED_TAG = "nocsforge/procedural_meshes/v1"  # change it and every instance changes

STYLES: dict[str, tuple[str, ...]] = {
    "bottle": ("wine", "beer", "water", "soda", "shampoo"),
    "bowl": ("round", "conical", "straight", "flared"),
    "camera": ("compact", "dslr", "mirrorless", "instant"),
    "can": ("beverage", "food", "stubby"),
    "laptop": ("ultrabook", "classic", "netbook"),
    "mug": ("cylinder", "tapered", "barrel", "bell"),
    DISTRACTOR_NAME: ("box", "book", "torus", "cone", "ball", "teapot", "remote", "blocks"),
}
MUG_HANDLES = ("round", "D", "square", "ear")
# Real ShapeNetCore synsets of non-NOCS objects that each distractor kind resembles.
DISTRACTOR_SYNSETS: dict[str, tuple[str, ...]] = {
    "box": ("03691459", "04004475", "03761084"),  # loudspeaker, printer, microwave
    "book": ("02871439",),  # bookshelf
    "torus": ("03938244", "02773838"),  # pillow, bag
    "cone": ("03636649", "03991062"),  # lamp, pot
    "ball": ("03513137", "03046257"),  # helmet, clock
    "teapot": ("03593526", "03991062"),  # jar, pot
    "remote": ("04074963", "02992529", "04401088"),  # remote control, cellphone, telephone
    "blocks": ("04460130", "03337140"),  # tower, file cabinet
}


class BuiltInstance(NamedTuple):
    """An instance with its construction facts (for tests and debugging)."""

    model: ObjectModel
    face_part: np.ndarray  # (F,) index into part_names
    part_names: list[str]
    params: dict


def _check(category: str, split: str, index=None) -> None:
    if category not in POOL_SIZES:
        raise ValueError(f"unknown category {category!r}; expected one of {list(POOL_SIZES)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    if index is None:
        return
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise ValueError(f"index must be an int, got {index!r} ({type(index).__name__})")
    n = POOL_SIZES[category][split]
    if not 0 <= int(index) < n:
        raise ValueError(f"index {index} out of range for {category}/{split}: expected 0 <= index < {n}")


def _rng(category: str, split: str, index: int) -> np.random.Generator:
    """The instance's generator, from a stable digest (never Python's salted hash())."""
    return make_rng(hash_int(f"{_SEED_TAG}/{category}/{split}", 16), index)


def _model_id(category: str, split: str, index: int) -> str:
    return f"nf-{category}-{split}-{int(index):04d}"


def build_instance(category: str, split: str, index: int) -> BuiltInstance:
    """Like :func:`builtin_model`, with the parts and sampled parameters kept."""
    _check(category, split, index)
    rng = _rng(category, split, index)
    styles = STYLES[category]
    style = styles[int(index) % len(styles)]  # cycled, so every style is in every pool
    if category == "bottle":
        parts, params = make_bottle(rng, style)
    elif category == "bowl":
        parts, params = make_bowl(rng, style)
    elif category == "can":
        parts, params = make_can(rng, style)
    elif category == "mug":
        parts, params = make_mug(rng, style, MUG_HANDLES[(int(index) // len(styles)) % len(MUG_HANDLES)])
    elif category == "laptop":
        parts, params = make_laptop(rng, style)
    elif category == "camera":
        parts, params = make_camera(rng, style)
    else:
        parts, params = make_distractor(rng, style)
    mesh, face_part = mp.assemble(parts)
    names = [p.name for p in parts]
    if category == DISTRACTOR_NAME:
        cls_id, synset = DISTRACTOR_ID, pick(rng, DISTRACTOR_SYNSETS[style])
    else:
        cls_id, synset = BY_NAME[category].cls_id, BY_NAME[category].synset
    handle = np.isin(face_part, [i for i, n in enumerate(names) if n == "handle"]) if category == "mug" else None
    model = ObjectModel(
        model_id=_model_id(category, split, index),
        category=category,
        cls_id=cls_id,
        synset=synset,
        mesh=mesh,
        handle_faces=handle,
        source=f"builtin:{category}/{split}/{int(index)}",
    )
    return BuiltInstance(model, face_part, names, {"style": style, **params})


def builtin_model(category: str, split: str, index: int) -> ObjectModel:
    """Instance ``index`` of the built-in ``category`` pool of ``split``.

    category: one of nocsforge_core.categories.CATEGORY_NAMES or "distractor"; split: "train" or
    "val"; 0 <= index < POOL_SIZES[category][split]. Deterministic: the same arguments give
    byte-identical vertices, faces and colours; train and val instances are distinct shapes
    (their generators are seeded from (category, split, index)). ValueError on bad arguments.
    """
    return build_instance(category, split, index).model


def builtin_model_ids(category: str, split: str) -> list[str]:
    """The model ids of a pool, in index order ("nf-mug-train-0042", ...)."""
    _check(category, split)
    return [_model_id(category, split, i) for i in range(POOL_SIZES[category][split])]
