"""Package faces that re-export names from their owners on first use (PEP 562), so importing a
face costs nothing: ``import nocsforge`` or ``import augment`` does not import torch until a
name that needs it is read."""
from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping


def lazy_exports(package: str, exports: Mapping[str, str]) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for the package ``package`` whose public names ``exports``
    maps to the modules that own them."""

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted([*exports, "__doc__", "__name__"])

    return __getattr__, __dir__
