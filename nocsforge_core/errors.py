"""The project's one configuration error and its one formatter of pydantic errors."""
from __future__ import annotations

from typing import get_args

from pydantic import BaseModel, ValidationError


class ConfigError(ValueError):
    """A config or scene file that does not validate; the message names the file and each bad key."""


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str] | None:
    """The field names of the sub-model at ``loc`` (for 'unknown key' errors); list indices
    in ``loc`` step into the list's item model."""
    def as_model(tp):
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            return tp
        for arg in get_args(tp):  # list[Model], Model | None, ...
            m = as_model(arg)
            if m is not None:
                return m
        return None

    cur = as_model(model)
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        if cur is None or part not in cur.model_fields:
            return None
        cur = as_model(cur.model_fields[part].annotation)
    return list(cur.model_fields) if cur is not None else None


def format_validation_error(err: ValidationError, model: type[BaseModel], source: str, what: str = "configuration") -> str:
    """One line per bad key of a pydantic error: the dotted key and what is allowed (the
    allowed keys for an unknown one). Shared by every config of the project."""
    lines = [f"{source}: invalid {what}"]
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if not key:  # a check across keys: its message names them
            lines.append(f"  - {msg}")
        elif e["type"] == "extra_forbidden":
            allowed = _allowed_keys(model, e["loc"])
            hint = f"; allowed keys: {allowed}" if allowed else ""
            lines.append(f"  - unknown key '{key}'{hint}")
        elif e["type"] == "missing":
            lines.append(f"  - {key}: required key is missing")
        else:
            lines.append(f"  - {key}: {msg} (got {e.get('input')!r})")
    return "\n".join(lines)


def _unique_key_loader(source: str):
    """A yaml SafeLoader that refuses a key repeated in one mapping (PyYAML keeps the last one
    silently, so a second block with the same name would replace the first). Keys brought in
    by a merge (``<<: *anchor``) may be overridden, as YAML intends."""
    import yaml

    class Loader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            if isinstance(node, yaml.MappingNode):
                seen = {}
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        continue
                    key = self.construct_object(key_node, deep=True)
                    line = key_node.start_mark.line + 1
                    try:
                        first = seen.setdefault(key, line)
                    except TypeError:  # an unhashable key: PyYAML reports it below
                        continue
                    if first != line:
                        raise ConfigError(f"{source}:{line}: duplicate key {key!r} (first at line {first})")
            return super().construct_mapping(node, deep=deep)

    return Loader


def parse_yaml(text: str, source: str = "<text>"):
    """The data of YAML ``text``; :class:`ConfigError` naming ``source`` for invalid YAML or a
    duplicate key."""
    import yaml

    try:
        return yaml.load(text, Loader=_unique_key_loader(source))  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(err).split())}") from None


def read_yaml(path, what: str = "config file"):
    """The data of a YAML file; a :class:`ConfigError` naming the file when it is missing, not
    text or not valid YAML. Relative ``scenes/...`` / ``configs/...`` paths fall back to the
    built-in files (:func:`nocsforge_core.resources.resolve_path`)."""
    from nocsforge_core.resources import resolve_path

    p = resolve_path(path)
    if not p.is_file():
        raise ConfigError(f"{what} not found: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (expected YAML)") from None
    except OSError as err:
        raise ConfigError(f"{p}: cannot be read ({err.strerror})") from None
    return parse_yaml(text, str(p))
