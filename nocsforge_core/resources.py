"""The built-in scenes and configs, shipped inside the package (``nocsforge_core/builtin/``).

The top-level ``scenes/`` and ``configs/`` folders of the repository are the user-facing
copies (a test keeps them identical to these). A relative path such as
``scenes/default.yaml`` that does not exist in the working directory resolves to the built-in
file of that name, so the README's commands also work from an installed wheel.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

BUILTIN_DIRS = ("scenes", "configs")


def builtin_root() -> Path:
    """The folder holding the built-in ``scenes/`` and ``configs/`` (a real directory:
    nocsforge is never imported from a zip)."""
    return Path(str(resources.files("nocsforge_core") / "builtin"))


def builtin_path(relative: str | Path) -> Path:
    """The built-in file at ``relative`` (e.g. ``scenes/default.yaml``)."""
    return builtin_root() / Path(relative)


def resolve_path(path: str | Path) -> Path:
    """``path`` if it exists; else, for a relative path under ``scenes/`` or ``configs/``, the
    built-in file of that name when there is one; else ``path`` unchanged (callers report it
    missing)."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    parts = p.parts
    if parts and parts[0] in BUILTIN_DIRS:
        b = builtin_path(p)
        if b.is_file():
            return b
    return p


DEFAULT_SCENE = builtin_path("scenes/default.yaml")
