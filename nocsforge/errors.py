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


def read_yaml(path, what: str = "config file"):
    """The data of a YAML file; a :class:`ConfigError` naming the file when it is missing, not
    text or not valid YAML. Relative ``scenes/...`` / ``configs/...`` paths fall back to the
    built-in files (:func:`nocsforge.resources.resolve_path`)."""
    import yaml

    from nocsforge.resources import resolve_path

    p = resolve_path(path)
    if not p.is_file():
        raise ConfigError(f"{what} not found: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (expected YAML)") from None
    except OSError as err:
        raise ConfigError(f"{p}: cannot be read ({err.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML: {' '.join(str(err).split())}") from None
