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

from nocsforge_core.lazy import lazy_exports

# name -> the module that owns it (the face holds no code of its own)
_EXPORTS = {
    "generate": "nocsforge.api", "read_dataset": "nocsforge.api", "train": "nocsforge.api",
    "evaluate": "nocsforge.api", "load_scene": "datagen.config", "Pipeline": "augment.pipeline",
    "build_pipeline": "augment.pipeline",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
