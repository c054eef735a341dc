"""The scale-blind oracle: the ceiling of any estimator that sees one image and no depth.

A pinhole image does not change when the whole scene is scaled about the camera centre: an
object of metric diagonal ``s`` at translation ``t`` looks exactly like one of diagonal ``k s``
at ``k t``. So an RGB-only estimator (FAP-Net) can at best recover the pose and shape of an
instance and must guess its metric size from the category; its depth error is then the error
of that guess. This predictor is that best case: it returns each instance's ground truth with
the scale replaced by the category's mean training diagonal (times ``gain``), about the camera
centre: rotation exact, ``t' = k t`` and ``size' = k size`` with ``k = gain d_c / ||size||``
(metres, OpenCV camera frame). Every box it predicts projects onto the ground truth's pixels.

Where object sizes are drawn independently of appearance (nocsforge's ``objects.diagonal_m``
ranges), nothing in a crop tells the scale, so a model's IoU, which compares metric boxes,
can at most reach about this oracle's at the best ``d_c`` (a model with a better size guess
than the mean may pass the oracle at gain 1): ``nocsforge predict --model scale-blind
--scale-gain G`` sweeps it. It reads the batch's labels (``R``, ``t``, ``size``, ``cls_id``), so
it is a diagnostic, never a model to train.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from training.models.base import N_CLASSES, default_mean_sizes


class ScaleBlindOracle(nn.Module):
    """Ground truth at the category's mean training diagonal (see the module docstring)."""

    needs_rgb = needs_intrinsics = False

    def __init__(self, gain: float = 1.0) -> None:
        super().__init__()
        if not np.isfinite(gain) or gain <= 0:
            raise ValueError(f"scale gain must be a positive number, got {gain!r}")
        self.gain = float(gain)
        self.register_buffer("diagonal", default_mean_sizes().norm(dim=1))

    def fit(self, cls_ids: np.ndarray, sizes: np.ndarray) -> "ScaleBlindOracle":
        """Set ``d_c`` (metres) to the mean diagonal ``||size||`` of each category's training
        instances: cls_ids (K,) 1-based, sizes (K, 3) metric extents. A category without
        instances keeps the default mean size's diagonal."""
        cls_ids = np.asarray(cls_ids, np.int64).reshape(-1)
        diag = np.linalg.norm(np.asarray(sizes, np.float64).reshape(-1, 3), axis=1)
        if len(cls_ids) != len(diag):
            raise ValueError(f"ScaleBlindOracle.fit: {len(cls_ids)} class ids but {len(diag)} sizes")
        table = self.diagonal.double().numpy().copy()
        for c in np.unique(cls_ids):
            if not 1 <= c <= N_CLASSES:
                raise ValueError(f"ScaleBlindOracle.fit: class ids must lie in 1..{N_CLASSES}, got {c}")
            table[c] = diag[cls_ids == c].mean()
        self.diagonal.copy_(torch.as_tensor(table, dtype=self.diagonal.dtype))
        return self

    def forward(self, batch: dict) -> dict:
        """R (B, 3, 3), t (B, 3) m, size (B, 3) m, cls_id (B,) labels -> the same keys with
        ``t`` and ``size`` scaled by ``k = gain d_c / ||size||`` (B,)."""
        size = batch["size"]
        k = (self.gain * self.diagonal[batch["cls_id"]].to(size.dtype) / size.norm(dim=1).clamp_min(1e-9))[:, None]
        return {"R": batch["R"], "t": batch["t"] * k, "size": size * k}
