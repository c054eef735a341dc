"""A category set as validated data: the categories a dataset holds, their 1-based class ids,
synsets, symmetries, size ranges and how a plain mesh folder's meshes are oriented.

A set is a YAML file (``name``, ``description``, ``categories: [...]``) loaded by
:func:`load_category_set`; the built-in sets ship as data in ``nocsforge_core/builtin/
categories/`` (``nocs``, the default and the six NOCS categories of Wang et al. CVPR 2019;
``housecat6d``, the ten of HouseCat6D, Jung et al. CVPR 2024; ``boxes``, a set showing discrete
symmetries). Class id 0 is always a distractor / background object and ids are 1..N in file
order, so per-category tables (AP rows, mean sizes, heads) have one row per id.

Each category (:class:`CategoryDef`): ``name`` (a folder name in a plain mesh folder),
``id``, optional ``synset`` (8 digits, ShapeNet's; a category without one gets ``9`` followed by
its id on 7 digits in ``_meta.txt``), ``symmetry`` (:class:`nocsforge_core.symmetry.Symmetry`),
``diagonal_range_m`` (metres, the tight box diagonal drawn at placement), ``orient`` (how ``up:
auto`` finds a folder mesh's NOCS frame: ``neck_up`` a symmetry axis with the narrower end up,
``opening_up`` with the open end up, ``heavier_down`` with the heavier half down, ``resting``
trimesh's most probable stable pose with the folder's front), and ``builtin_meshes`` (whether
the procedural meshes of :mod:`datagen.assets.procedural_meshes` make it).
"""
from __future__ import annotations

import hashlib
import json
import re
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import ConfigDict, Field, field_validator, model_validator

from nocsforge_core.config import StrictModel, load_model, validate_model
from nocsforge_core.errors import ConfigError
from nocsforge_core.symmetry import Symmetry

DISTRACTOR_NAME = "distractor"
DISTRACTOR_ID = 0
MAX_ID = 255  # class ids are written into uint8 maps
BUILTIN_SETS = ("nocs", "housecat6d", "boxes")
# The set of a dataset (beside its manifest.json) or of a results folder (beside the pickles).
CATEGORIES_FILE = "categories.yaml"
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


class CategoryDef(StrictModel):
    """One category of a set (module docstring)."""

    model_config = ConfigDict(frozen=True)
    name: str
    id: int = Field(ge=1, le=MAX_ID)
    synset: str | None = None
    symmetry: Symmetry = Symmetry()
    diagonal_range_m: tuple[float, float] = (0.10, 0.30)
    orient: Literal["neck_up", "opening_up", "heavier_down", "resting"] | None = None
    builtin_meshes: bool = False

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        if not _NAME.match(v) or v == DISTRACTOR_NAME:
            raise ValueError(f"a category name is lower-case letters, digits, '_' or '-' (a folder name) "
                             f"and not {DISTRACTOR_NAME!r}, got {v!r}")
        return v

    @field_validator("synset")
    @classmethod
    def _synset(cls, v):
        if v is not None and not re.fullmatch(r"\d{8}", v):
            raise ValueError(f"synset must be 8 digits (a ShapeNet / WordNet offset), got {v!r}")
        return v

    @field_validator("diagonal_range_m")
    @classmethod
    def _diag(cls, v):
        lo, hi = v
        if not (0 < lo <= hi < 10):
            raise ValueError(f"diagonal_range_m must be [low, high] metres with 0 < low <= high < 10, got {list(v)}")
        return v

    # the names of nocsforge_core.categories.Category, which the six NOCS categories were
    @property
    def cls_id(self) -> int:
        return self.id

    @property
    def symmetric(self) -> bool:
        """Continuous symmetry about NOCS +y always (the mug rule's only when the part is hidden)."""
        return self.symmetry.kind == "continuous_y"

    @property
    def file_synset(self) -> str:
        """The synset written to ``_meta.txt`` and the model folders."""
        return self.synset if self.synset is not None else f"9{self.id:07d}"

    @property
    def orientation_rule(self) -> str:
        """``orient``, or from the symmetry when unset: rotationally symmetric categories find
        a symmetry axis (``heavier_down``; the mug rule ``opening_up``), others rest."""
        if self.orient is not None:
            return self.orient
        kind = self.symmetry.kind
        return {"continuous_y": "heavier_down", "mug_rule": "opening_up"}.get(kind, "resting")


class CategorySet(StrictModel):
    """The categories of a dataset, ids 1..N in order (module docstring)."""

    model_config = ConfigDict(frozen=True)
    name: str = "custom"
    description: str = ""
    categories: tuple[CategoryDef, ...]

    @model_validator(mode="after")
    def _ids(self):
        if not self.categories:
            raise ValueError("categories must list at least one category")
        ids = [c.id for c in self.categories]
        if ids != list(range(1, len(ids) + 1)):
            raise ValueError(f"category ids must be 1..N in file order (0 is the distractor), got {ids}")
        for what, values in (("names", [c.name for c in self.categories]),
                             ("synsets", [c.synset for c in self.categories if c.synset is not None])):
            dup = sorted({v for v in values if values.count(v) > 1})
            if dup:
                raise ValueError(f"category {what} must be unique, repeated: {dup}")
        return self

    # A set is a value: equal when its fields are (the cached look-ups below live in __dict__,
    # which pydantic's own __eq__ would compare, arrays included).
    def __eq__(self, other) -> bool:
        if not isinstance(other, CategorySet):
            return NotImplemented
        return (self.name, self.description, self.categories) == (other.name, other.description, other.categories)

    def __hash__(self) -> int:
        return hash((self.name, self.categories))

    # ---- look-ups (cached: a set is a frozen value) ----
    @cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.categories)

    @cached_property
    def by_name(self) -> dict[str, CategoryDef]:
        return {c.name: c for c in self.categories}

    @cached_property
    def by_id(self) -> dict[int, CategoryDef]:
        return {c.id: c for c in self.categories}

    @cached_property
    def by_synset(self) -> dict[str, CategoryDef]:
        return {c.file_synset: c for c in self.categories}

    @property
    def n_classes(self) -> int:
        return len(self.categories)

    def category(self, name_or_id: str | int) -> CategoryDef:
        """Look up by name or 1-based id; KeyError naming the allowed ones otherwise."""
        table = self.by_id if isinstance(name_or_id, (int, np.integer)) else self.by_name
        try:
            return table[name_or_id]  # type: ignore[index]
        except KeyError:
            raise KeyError(f"unknown category {name_or_id!r} in set {self.name!r}; expected one of "
                           f"{list(self.names)} or ids 1..{self.n_classes}") from None

    # ---- the symmetry rule ----
    def is_symmetric(self, cls_id: int, part_visible: bool | int = True) -> bool:
        """Whether rotation about NOCS +y is unobservable for this instance: continuous
        symmetry about y, or the mug rule with its part hidden. Distractors / unknown ids: no."""
        c = self.by_id.get(int(cls_id))
        if c is None:
            return False
        if c.symmetry.kind == "mug_rule":
            return not bool(part_visible)
        return c.symmetry.kind == "continuous_y"

    @cached_property
    def symmetry_table(self) -> np.ndarray:
        """:meth:`is_symmetric` for every class id 0..255: ``table[part_visible, cls_id]``."""
        t = np.array([[self.is_symmetric(c, v) for c in range(MAX_ID + 1)] for v in (False, True)])
        t.setflags(write=False)
        return t

    def symmetric_mask(self, cls_id, part_visible=None) -> np.ndarray:
        """:meth:`is_symmetric` per instance: (K,) ids and (K,) visibilities -> (K,) bool."""
        ids = np.asarray(cls_id, dtype=np.int64)
        vis = np.ones(ids.shape, bool) if part_visible is None else np.asarray(part_visible, dtype=bool)
        return self.symmetry_table[vis.astype(np.int64), ids]

    def group(self, cls_id: int, part_visible: bool | int = True) -> tuple[bool, np.ndarray]:
        """(continuous about y, discrete elements (M, 3, 3)) of an instance; a distractor or
        unknown id has only the identity."""
        c = self.by_id.get(int(cls_id))
        if c is None:
            return False, np.eye(3)[None]
        return c.symmetry.group(bool(part_visible))

    @cached_property
    def part_ids(self) -> dict[int, str]:
        """Ids of the mug-rule categories and their part (whose visibility a frame records)."""
        return {c.id: c.symmetry.part for c in self.categories if c.symmetry.kind == "mug_rule"}

    # ---- files ----
    def to_dict(self) -> dict:
        return self.model_dump(mode="json", exclude_defaults=False)

    @cached_property
    def digest(self) -> str:
        """A content key of the set (sha256 of its canonical JSON, 16 hex)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_yaml(self) -> str:
        import yaml

        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)


def builtin_set_path(name: str) -> Path:
    from nocsforge_core.resources import builtin_path

    return builtin_path(f"categories/{name}.yaml")


def category_set_from_dict(data, source: str = "<dict>") -> CategorySet:
    return validate_model(CategorySet, data, source, "category set",
                          not_mapping="a category set file holds a mapping with a 'categories' list")


def load_category_set(spec: str | Path | CategorySet | None = None) -> CategorySet:
    """A set by built-in name (:data:`BUILTIN_SETS`; None is ``nocs``) or YAML path; a
    ConfigError naming the file and the bad key otherwise."""
    if isinstance(spec, CategorySet):
        return spec
    spec = "nocs" if spec is None else spec
    if str(spec) in BUILTIN_SETS:
        return _builtin(str(spec))
    p = Path(spec).expanduser()
    if not p.is_file():
        raise ConfigError(f"category set {str(spec)!r}: not a built-in set ({', '.join(BUILTIN_SETS)}) and no "
                          f"such file")
    return load_model(CategorySet, p, "category set", file_kind="category set file",
                      not_mapping="a category set file holds a mapping with a 'categories' list")


MAX_SET_BYTES = 4 << 20  # a set file of a dataset is untrusted: bound what is read


def dataset_category_set(root: str | Path) -> CategorySet:
    """The set of a dataset or results folder: its ``categories.yaml`` (validated; a
    ConfigError naming the file when it is bad), NOCS's six categories when it has none (every
    dataset made before sets were data, CAMERA25, REAL275)."""
    f = Path(root) / CATEGORIES_FILE
    if not f.is_file():
        return _builtin("nocs")
    if f.stat().st_size > MAX_SET_BYTES:
        raise ConfigError(f"{f}: {f.stat().st_size} bytes, more than a category set file holds "
                          f"({MAX_SET_BYTES >> 20} MB at most)")
    return load_category_set(f)


_CACHE: dict[str, CategorySet] = {}


def _builtin(name: str) -> CategorySet:
    if name not in _CACHE:
        _CACHE[name] = load_model(CategorySet, builtin_set_path(name), "category set",
                                  file_kind="category set file", source=f"built-in category set {name!r}")
    return _CACHE[name]
