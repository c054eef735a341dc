"""Scene files read once per process by a study: a study names one scene file in many generate
blocks and asks for its scene at every step (validation, completeness checks, generation), so
each file is read once and each (file, overrides) validated once, keyed by the file's stamp
(path, mtime, size): an edited or rewritten file (a fit writing its ``scene.yaml``) is read
again."""
from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from nocsforge_core.config import deep_merge
from nocsforge_core.errors import read_yaml
from nocsforge_core.files import file_stamp
from nocsforge_core.resources import resolve_path

_YAML_FILES: dict[tuple, Any] = {}
_SCENES: dict[tuple, Any] = {}


def read_yaml_once(path: str | Path, what: str) -> Any:
    """The data of a YAML file (:func:`nocsforge_core.errors.read_yaml`), read once per process
    and file stamp; each caller gets its own copy."""
    p = resolve_path(path)
    if not p.is_file():
        return read_yaml(path, what)  # its error names the missing file
    key = (tuple(file_stamp(p)[0]), what)
    if key not in _YAML_FILES:
        _YAML_FILES[key] = read_yaml(path, what)
    return copy.deepcopy(_YAML_FILES[key])


def scene_once(path: Path, overrides: dict | None, source: str):
    """The validated datagen SceneConfig of scene file ``path`` with ``overrides`` merged in
    (None: the file as it is), validated once per process and file stamp (a SceneConfig is
    frozen, so callers share it). datagen.config.ConfigError naming ``source`` when it does
    not validate."""
    from datagen.config import scene_from_dict

    over = None if overrides is None else json.dumps(overrides, sort_keys=True)
    key = (tuple(file_stamp(resolve_path(path))[0]), over, source)
    if key not in _SCENES:
        data = read_yaml_once(path, "scene file")
        if overrides is None:
            _SCENES[key] = scene_from_dict({} if data is None else data, source)
        else:
            _SCENES[key] = scene_from_dict(deep_merge(data or {}, overrides), source)
    return _SCENES[key]
