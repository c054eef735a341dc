"""Missing measurements: random pixel dropout and dropout at depth discontinuities."""
from __future__ import annotations

import numpy as np

from augment.checks import check_rng
from augment.depth.pixels import check_depth, check_range, valid_min_max


def random_dropout(depth_m: np.ndarray, rng: np.random.Generator, p: float = 0.01) -> np.ndarray:
    """Invalidate each pixel independently with probability ``p``."""
    check_depth(depth_m, "random_dropout")
    check_rng(rng, "random_dropout")
    p = check_range(p, "p", "random_dropout", 0.0, 1.0)
    out = depth_m.copy()
    if p > 0:
        out[rng.random(depth_m.shape, dtype=np.float32) < p] = 0
    return out


def edge_dropout(
    depth_m: np.ndarray, rng: np.random.Generator, grad_threshold_m: float = 0.03, p: float = 0.8, width_px: int = 1
) -> np.ndarray:
    """Invalidate, with probability ``p`` each, the pixels within ``width_px`` of a depth
    discontinuity: where the valid depths in the ``(2 width_px + 1)^2`` window around the
    pixel spread by more than ``grad_threshold_m``. Borders of holes are not edges."""
    check_depth(depth_m, "edge_dropout")
    check_rng(rng, "edge_dropout")
    grad_threshold_m = check_range(grad_threshold_m, "grad_threshold_m", "edge_dropout")
    p = check_range(p, "p", "edge_dropout", 0.0, 1.0)
    if int(width_px) != width_px or width_px < 1:
        raise ValueError(f"edge_dropout: width_px must be an integer >= 1, got {width_px}")
    out = depth_m.copy()
    if p == 0:
        return out
    valid = depth_m > 0
    lo, hi = valid_min_max(depth_m, valid, 2 * int(width_px) + 1)
    edge = valid & (hi - lo > grad_threshold_m)
    out[edge & (rng.random(depth_m.shape, dtype=np.float32) < p)] = 0
    return out
