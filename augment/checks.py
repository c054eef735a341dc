"""Argument checks shared by the torch-free modules (:mod:`augment.depth`) and the torch ones
(:mod:`augment.step` re-exports them); numpy only."""
from __future__ import annotations

from typing import Any

import numpy as np


def check_rng(rng: Any, op: str) -> None:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"{op}: rng must be a numpy.random.Generator (np.random.default_rng(seed)), got {type(rng).__name__}")
