"""A generate job: what every worker of a run needs to make and write its frames.

Built once by :func:`datagen.generate.generate` from its arguments and handed down whole: to
the in-process worker, pickled to each local worker process (the validated scene travels as
it is, not as JSON to validate again) and to each Ray actor. A frame's bytes depend only on
the job and the frame's (split, index).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from datagen.config import SceneConfig


@dataclass(frozen=True)
class GenerateJob:
    """scene: the validated scene. seed: the run's seed. out: the dataset folder. cache_dir:
    the asset cache folder (every worker must read the same validated lists), None for no
    disk cache. layout: ``nocsforge`` or ``camera25``. float_maps: also write float32 EXR
    depth (metres) and NOCS maps."""

    scene: SceneConfig
    seed: int
    out: Path
    cache_dir: str | None = None
    layout: str = "nocsforge"
    float_maps: bool = False
