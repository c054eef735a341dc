"""nocsforge: CAMERA25-style mixed-reality data generation, exact-label augmentation and
synthetic-to-real studies for category-level 6D object pose estimation.

This package is the top layer: the ``nocsforge`` command (:mod:`nocsforge.cli`) and the Python
API of :mod:`nocsforge.api`, re-exported here for notebooks::

    import nocsforge
    summary = nocsforge.generate("scenes/default.yaml", out="out/demo", frames=20)
    frames = nocsforge.read_dataset("out/demo", split="train")
    pipeline = nocsforge.build_pipeline([{"name": "box_scale", "p": 0.3}])
    metrics = nocsforge.evaluate("out/runs/quick/predictions")

The names are resolved on first use, so ``import nocsforge`` imports neither torch nor
pyrender. Layers below, bottom to top (``ARCHITECTURE.md``): ``nocsforge_core`` <- ``augment``
<- ``nocsforge_readers`` <- ``datagen`` <- ``training`` <- ``studies`` <- ``nocsforge``.
"""
from __future__ import annotations

import importlib

__all__ = ["generate", "load_scene", "Pipeline", "build_pipeline", "read_dataset", "evaluate", "train"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("nocsforge.api"), name)
    raise AttributeError(f"module 'nocsforge' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
