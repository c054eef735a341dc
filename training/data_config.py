"""Validated description of the data a training run reads.

A :class:`SourceConfig` names one set of frames (a layout, a root folder, a split) and how
much of the training mix it should make up (the ``data.train`` / ``data.val`` entries of a
training config). Unknown keys are refused (``extra="forbid"``) so a typo fails at load time,
naming the key.

Layouts (the readers are in :mod:`nocsforge_readers`):
- ``nocsforge``: what ``nocsforge generate --out DIR`` writes (``DIR/manifest.json``).
- ``camera25``: ``ROOT/CAMERA/{train,val}`` (+ ``camera_full_depths``, ``obj_models``,
  ``gts/val``), NOCS (Wang et al., CVPR 2019) with SPD's labels (Tian et al., ECCV 2020).
- ``real275``: ``ROOT/Real/{train,test}`` (+ ``obj_models/real_*``, ``gts/real_test``).
- ``bop``: a BOP dataset ``ROOT/{test,val,train_real,...}/%06d/`` + ``ROOT/models`` and its category
  map (``nocsforge_readers.bop``).
- ``auto``: detected from the folder; an error says why when it cannot be.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator

from nocsforge_core.config import StrictModel

from augment.pipeline import AugmentBlock, BlockKey

Layout = Literal["auto", "nocsforge", "camera25", "real275", "bop"]
DepthMode = Literal["auto", "composed", "object_only"]


class SourceConfig(StrictModel):
    """One source of training (or validation) frames.

    weight: relative share of the drawn samples (synthetic 3 : real 1 -> weights 3 and 1),
        independent of how many instances each source holds.
    max_frames: keep only the first ``max_frames`` frames of the split (in frame order).
    depth: which depth image to read. CAMERA25 ships object-only ``_depth.png`` and, later,
        the composed ``camera_full_depths``; ``auto`` takes composed when that folder is there.
        nocsforge writes composed depth (``object_only`` masks it to the object pixels), or,
        made with ``--layout camera25``, CAMERA's two files (read as for CAMERA25);
        REAL275 and BOP have only sensor depth (``object_only`` is refused).
    """

    layout: Layout = "auto"
    root: Path
    split: str = "train"
    weight: float = Field(1.0, gt=0)
    max_frames: int | None = Field(None, ge=1)
    depth: DepthMode = "auto"
    # Depth-sensor augmentation of this source's depth images before back-projection: an
    # augment block of depth steps (augment/depth/ models), drawn once per frame from a
    # seed of the frame id and cached with the extracted instances (a sensor-like copy of the
    # source, e.g. clean synthetic depth made to look like a structured-light camera's).
    # Built once at load (``depth_augment.pipeline``).
    depth_augment: Annotated[AugmentBlock, BlockKey("depth_augment")] = Field(default_factory=AugmentBlock)

    @field_validator("depth_augment")
    @classmethod
    def _depth_steps(cls, block: AugmentBlock) -> AugmentBlock:
        bad = [s.name for s in block.pipeline.steps if s.kind != "depth"]
        if bad:
            raise ValueError(f"depth_augment takes depth steps only ({{name: depth, model: ...}}), got {bad}")
        return block

    @field_validator("weight")
    @classmethod
    def _finite(cls, w: float) -> float:
        if not math.isfinite(w):
            raise ValueError(f"weight must be a finite positive number, got {w}")
        return w

    @field_validator("split")
    @classmethod
    def _split_name(cls, s: str) -> str:
        if not s or "/" in s or s.startswith("."):
            raise ValueError(f"split must be a plain folder name such as 'train', got {s!r}")
        return s
