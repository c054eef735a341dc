"""The project's one configuration error, its one formatter of pydantic errors and its YAML reader
(the loader that validates into a model is :func:`nocsforge_core.config.load_model`)."""
from __future__ import annotations

import reprlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, get_args

from pydantic import BaseModel, ValidationError


from nocsforge_core import budgets
from nocsforge_core.budgets import MAX_YAML_NODES  # noqa: F401  (the default; budgets.yaml_nodes() applies)

# Longest shown value in an error line, characters; whatever is longer is cut with "...".
_MAX_SHOWN = 200
_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxstring = _SHORT_REPR.maxother = _MAX_SHOWN


def _shown(value: Any) -> str:
    """``repr(value)`` cut to :data:`_MAX_SHOWN` characters, without building the whole repr of
    a huge (or alias-shared) value first."""
    text = repr(value) if _walk_is_small(value, 2_000) else _SHORT_REPR.repr(value)
    return text if len(text) <= _MAX_SHOWN else text[: _MAX_SHOWN - 3] + "..."


def _walk_is_small(value: Any, budget: int) -> bool:
    """Whether ``value`` holds at most ``budget`` items, counted through nested containers."""
    stack = [value]
    while stack:
        v = stack.pop()
        budget -= 1
        if budget < 0:
            return False
        if isinstance(v, Mapping):
            stack.extend(v.keys())
            stack.extend(v.values())
        elif isinstance(v, (list, tuple, set, frozenset)):
            stack.extend(v)
    return True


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


def _step_types(block: Any) -> dict[str, type[BaseModel]]:
    """The step models of a block type ``list[Annotated[Union[...], discriminator]]``, by the
    default of their ``name`` field (the tag), in the union's order."""
    found: dict[str, type[BaseModel]] = {}

    def walk(tp):
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            found.setdefault(tp.model_fields["name"].default, tp)
            return
        for arg in get_args(tp):
            walk(arg)

    walk(block)
    return found


def _config_lines(err: ValidationError, model: type[BaseModel]) -> list[str]:
    lines = []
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
            lines.append(f"  - {key}: {msg} (got {_shown(e.get('input'))})")
    return lines


def _step_lines(err: ValidationError, block: Any, entries: Sequence[Any], where: str) -> list[str]:
    types = _step_types(block)
    lines = []
    for e in err.errors():
        loc = e["loc"]  # (entry index, step name, key...)
        i = loc[0] if loc and isinstance(loc[0], int) else None
        head = f"{where}[{i}]" if i is not None else where
        if i is not None and i < len(entries) and isinstance(entries[i], Mapping) and "name" in entries[i]:
            head += f" ({entries[i]['name']})"
        typ = e["type"]
        if typ == "union_tag_invalid":
            lines.append(f"{head}: unknown step name {e['ctx']['tag']!r}; allowed: {', '.join(types)}")
        elif typ == "union_tag_not_found":
            lines.append(f"{head}: missing 'name'; allowed names: {', '.join(types)}")
        elif typ == "extra_forbidden" and len(loc) >= 3:
            allowed = [f for f in types[loc[1]].model_fields if f != "name"]
            lines.append(f"{head}: unknown parameter {loc[2]!r}; allowed: {', '.join(allowed)}")
        else:
            key = ".".join(str(x) for x in loc[2:]) if len(loc) > 2 else ""
            lines.append(f"{head}{': ' + key if key else ''}: {e['msg']} (got {_shown(e.get('input'))})")
    return lines


def format_validation_error(err: ValidationError, model: Any, source: str, what: str = "configuration", *,
                            style: Literal["config", "steps", "inline"] = "config",
                            entries: Sequence[Any] = (), key: Callable[[tuple], str] | None = None) -> str:
    """The project's one formatter of a pydantic error: one line per bad key, naming the key and
    what is allowed. Three layouts, by where the error is shown:

    - ``config`` (a config or scene file): ``"SOURCE: invalid WHAT"``, then ``"  - KEY: ..."``
      per error, with the allowed keys of ``model`` for an unknown one;
    - ``steps`` (a block of steps tagged by ``name``, ``model`` its list type, ``entries`` the
      raw entries, ``source`` the block's key): ``"invalid WHAT:"``, then
      ``"  SOURCE[i] (name): ..."`` with the allowed step names or parameters;
    - ``inline`` (a nested model checked inside another's validator, so it must read as one
      value error, or a command's flags): ``"SOURCE KEY: msg; ..."`` on one line, ``source``
      prefixing each dotted key (e.g. ``"params."``); ``key`` turns a location into its name
      instead (e.g. the command-line flag).
    """
    if style == "inline":
        name = key or (lambda loc: ".".join(map(str, loc)))
        return "; ".join(f"{source}{name(e['loc'])}: {e['msg']}" for e in err.errors())
    if style == "steps":
        return f"invalid {what}:\n  " + "\n  ".join(_step_lines(err, model, entries, source))
    return "\n".join([f"{source}: invalid {what}", *_config_lines(err, model)])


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
        loader = _unique_key_loader(source)(text)  # the reader refuses control characters here
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            _check_expanded_size(node, source)
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(err).split())}") from None


def _check_expanded_size(root, source: str) -> None:
    """Refuse a composed YAML document whose nodes, with every alias expanded, number more than
    :func:`nocsforge_core.budgets.yaml_nodes` (:data:`MAX_YAML_NODES` by default), or that refers to itself. Sizes are memoised per node, so the check
    costs one visit of each distinct node however often it is aliased."""
    import yaml

    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()
    limit = _budget(budgets.yaml_nodes)

    def size(node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_nodes:
            raise ConfigError(f"{source}: refused: an alias refers to the node that contains it (recursive YAML)")
        open_nodes.add(key)
        n = 1
        if isinstance(node, yaml.MappingNode):
            children = [c for pair in node.value for c in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = node.value
        else:
            children = []
        for child in children:
            n += size(child)
            if n > limit:
                raise ConfigError(f"{source}: refused: the YAML expands to more than {limit} values "
                                  f"with its aliases (*name) expanded; an alias bomb? (NOCSFORGE_MAX_YAML_NODES "
                                  f"raises the limit)")
        open_nodes.discard(key)
        sizes[key] = n
        return n

    size(root)


def _budget(read: Callable[[], int]) -> int:
    try:
        return read()
    except ValueError as err:  # a bad override in the environment: one line as a config error
        raise ConfigError(str(err)) from None


def read_yaml(path, what: str = "config file", *, missing: str = "{what} not found: {path}"):
    """The data of a YAML file; a :class:`ConfigError` naming the file when it is missing
    (``missing``, formatted with ``what`` and ``path``), not text or not valid YAML. Relative
    ``scenes/...`` / ``configs/...`` paths fall back to the built-in files
    (:func:`nocsforge_core.resources.resolve_path`)."""
    from nocsforge_core.resources import resolve_path

    p = resolve_path(path)
    if not p.is_file():
        raise ConfigError(missing.format(what=what, path=p))
    try:
        limit, size = _budget(budgets.yaml_bytes), p.stat().st_size
        if size > limit:  # checked before reading: the parser's objects take ~500x the text
            raise ConfigError(f"{p}: refused: {size} bytes of YAML, more than the {limit} a {what} may have "
                              f"(NOCSFORGE_MAX_YAML_BYTES raises the limit)")
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (expected YAML)") from None
    except OSError as err:
        raise ConfigError(f"{p}: cannot be read ({err.strerror})") from None
    return parse_yaml(text, str(p))
