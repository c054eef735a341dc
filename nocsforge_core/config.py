"""The one strict base of every config model, the one validator of loaded data and the one
loader of a YAML config file.

Every config of the project (scene, training, study, mesh folders, augment steps) refuses
unknown keys, so a typo fails at load time instead of being ignored. A model that is frozen
today adds ``frozen=True`` in its own ``model_config`` (pydantic merges it with this one).
Errors are :class:`~nocsforge_core.errors.ConfigError` with the message of
:func:`~nocsforge_core.errors.format_validation_error`.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from nocsforge_core.errors import ConfigError, format_validation_error, read_yaml

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """A pydantic model that refuses unknown keys (``extra="forbid"``)."""

    model_config = ConfigDict(extra="forbid")


def validate_model(model: type[M], data: Any, source: str, what: str = "configuration",
                   not_mapping: str = "expected a mapping") -> M:
    """``data`` (a loaded mapping) validated as ``model``; a :class:`ConfigError` naming
    ``source``: ``"SOURCE: NOT_MAPPING, got TYPE"`` when ``data`` is no mapping, else one line
    per bad key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {not_mapping}, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, model, source, what)) from None


def load_model(model: type[M], path: str | os.PathLike, what: str = "configuration", *,
               file_kind: str = "config file", not_mapping: str = "expected a mapping", source: str | None = None,
               empty: Mapping[str, Any] | None = None) -> M:
    """Read the YAML file ``path`` and validate it as ``model``.

    A relative ``scenes/...`` / ``configs/...`` path falls back to the built-in file
    (:func:`nocsforge_core.errors.read_yaml`). ``file_kind`` names the file in 'not found'
    errors; ``source`` names it in validation errors (default: ``path`` as given); ``empty``:
    the data of an empty file (None: an empty file is no mapping, an error)."""
    data = read_yaml(path, file_kind)
    if data is None and empty is not None:
        data = dict(empty)
    return validate_model(model, data, str(path) if source is None else source, what, not_mapping)


def deep_merge(base: Mapping, over: Mapping) -> dict:
    """``over`` merged into a copy of ``base``: mappings recursively, anything else replaced
    (recipes over their shared blocks, overrides over a scene file)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
