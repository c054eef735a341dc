"""The trivial predictor and the per-category label statistics it (and training) start from.

The trivial predictor is the floor a learned estimator must clear: size = the category's mean
training size, translation = the centroid of the observed points, rotation = a constant per
category (the chordal L2 mean of the category's training rotations, Hartley et al., IJCV
2013, via scipy; or the identity).

``translation="box"`` is the floor of an RGB-only estimator (FAP-Net), which sees no depth at
test time: the instance's box and the intrinsics only. Depth is the category's apparent size
over the box: ``z = a_c f / side`` with ``side`` the box's longer edge (pixels), ``f = (fx +
fy) / 2`` and ``a_c`` the median of ``z side / f`` over the category's training instances
(metres); x and y back-project the box centre at that depth (OpenCV camera frame; the
geometry is :mod:`training.boxes`). Comparing
an RGB-only model with the depth centroid would measure the depth it is denied, not the
model. It takes the same batch dict as a model and returns the
same prediction keys, so ``nocsforge predict --model trivial`` goes through the same writer
and evaluator.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from training.boxes import box_translation
from training.models.base import N_CLASSES, default_mean_sizes


def category_means(cls_ids: np.ndarray, sizes: np.ndarray, rotations: np.ndarray | None = None,
                   fallback: np.ndarray | None = None, n_classes: int = N_CLASSES) -> tuple[np.ndarray, np.ndarray]:
    """Per-category mean size and mean rotation of labelled instances.

    cls_ids: (K,) 1-based; sizes: (K, 3) metric extents (m); rotations: (K, 3, 3) or None.
    Returns ``(mean_size (n_classes + 1, 3) m, mean_R (n_classes + 1, 3, 3))`` (``n_classes``:
    of the category set, NOCS's six by default); a category
    without instances keeps ``fallback`` (default: training.models.base.default_mean_sizes) and
    the identity.
    """
    cls_ids = np.asarray(cls_ids, dtype=np.int64).reshape(-1)
    sizes = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    if len(cls_ids) != len(sizes):
        raise ValueError(f"category_means: {len(cls_ids)} class ids but {len(sizes)} sizes")
    if len(cls_ids) and (cls_ids.min() < 1 or cls_ids.max() > n_classes):
        raise ValueError(f"category_means: class ids must lie in 1..{n_classes}, got {sorted(set(cls_ids))}")
    mean_size = (default_mean_sizes().numpy() if fallback is None else np.asarray(fallback)).astype(np.float64)
    mean_R = np.tile(np.eye(3), (n_classes + 1, 1, 1))
    for c in np.unique(cls_ids):
        sel = cls_ids == c
        mean_size[c] = sizes[sel].mean(0)
        if rotations is not None:
            mean_R[c] = Rotation.from_matrix(np.asarray(rotations)[sel]).mean().as_matrix()
    return mean_size, mean_R


class TrivialPredictor(nn.Module):
    """Category-mean size, points' centroid, constant rotation (see the module docstring).

    Not trainable: :meth:`fit` sets its two tables from training labels. The tables are
    buffers, so ``state_dict`` saves and restores a fitted predictor.
    """

    def __init__(self, rotation: Literal["mean", "identity"] = "mean",
                 translation: Literal["centroid", "box"] = "centroid", categories=None) -> None:
        super().__init__()
        from nocsforge_core.categories import NOCS

        self.categories = NOCS if categories is None else categories  # the tables' rows: its ids
        n = self.categories.n_classes
        if rotation not in ("mean", "identity"):
            raise ValueError(f"rotation must be 'mean' or 'identity', got {rotation!r}")
        if translation not in TRANSLATIONS:
            raise ValueError(f"translation must be one of {list(TRANSLATIONS)}, got {translation!r}")
        self.rotation, self.translation = rotation, translation
        # What `nocsforge predict` must put in the batch (as a model's declarations do).
        self.needs_rgb = self.needs_intrinsics = translation == "box"
        self.register_buffer("mean_size", default_mean_sizes(self.categories))
        self.register_buffer("mean_R", torch.eye(3).repeat(n + 1, 1, 1))
        self.register_buffer("apparent_size", torch.zeros(n + 1))

    def fit(self, cls_ids: np.ndarray, sizes: np.ndarray, rotations: np.ndarray,
            apparent: np.ndarray | None = None) -> "TrivialPredictor":
        """Set the tables from training instances: cls_ids (K,), sizes (K, 3) m, rotations
        (K, 3, 3); apparent (K,) ``z side / f`` in metres (:func:`training.boxes.box_apparent_size`), needed
        for ``translation="box"``."""
        n = self.categories.n_classes
        mean_size, mean_R = category_means(cls_ids, sizes, rotations if self.rotation == "mean" else None,
                                           fallback=default_mean_sizes(self.categories).numpy(), n_classes=n)
        self.mean_size.copy_(torch.as_tensor(mean_size, dtype=torch.float32))
        self.mean_R.copy_(torch.as_tensor(mean_R, dtype=torch.float32))
        if self.translation == "box":
            if apparent is None:
                raise ValueError("TrivialPredictor(translation='box').fit needs the instances' apparent sizes")
            cls_ids, apparent = np.asarray(cls_ids).reshape(-1), np.asarray(apparent, np.float64).reshape(-1)
            table = np.full(n + 1, np.median(apparent) if len(apparent) else 0.0)
            for c in np.unique(cls_ids):
                table[c] = np.median(apparent[cls_ids == c])  # median: truncated boxes skew a mean
            self.apparent_size.copy_(torch.as_tensor(table, dtype=torch.float32))
        return self

    def forward(self, batch: dict) -> dict:
        """points (B, N, 3) m, cls_id (B,) [translation "box": crop_box (B, 4) y1 x1 y2 x2 pixel
        edges, the square around the mask's box; K (B, 3, 3)] -> {R (B, 3, 3), t (B, 3) m in
        the OpenCV camera frame, size (B, 3) m}."""
        cls = batch["cls_id"]
        if self.translation == "box":
            t = box_translation(batch["crop_box"], batch["K"], self.apparent_size[cls])
        else:
            t = batch["points"].mean(dim=1)
        return {"R": self.mean_R[cls], "t": t, "size": self.mean_size[cls]}


TRANSLATIONS = ("centroid", "box")
