"""Box geometry of RGB-only estimation: an instance's 2D box and the intrinsics, no depth.

Boxes are ``y1 x1 y2 x2`` pixel edges (the square crop around the instance's mask box that
:mod:`nocsforge_readers.instances` cuts); ``side`` is a box's longer edge (pixels) and ``f =
(fx + fy) / 2`` the focal length of K (pixels). An object of apparent size ``a = z side / f``
(metres) spans ``side`` at depth ``z``; the box centre's ray, times a depth, gives the camera
point (OpenCV camera frame, metres) that projects to the centre. Used by the trivial
predictor's ``translation="box"`` (:mod:`training.models.trivial`), FAP-Net's depth anchor and
box ray (:mod:`training.models.fapnet`) and the apparent sizes of training labels
(:func:`training.inference.apparent_sizes`).
"""
from __future__ import annotations

import numpy as np
import torch


def box_apparent_size(z: np.ndarray, side: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``z side / f`` (metres): an instance's depth z (K,) m times its box's longer edge side
    (K,) pixels over the focal length ``f = (fx + fy) / 2`` of K (3, 3) or (K, 3, 3)."""
    K = np.asarray(K, np.float64)
    f = (K[..., 0, 0] + K[..., 1, 1]) / 2.0
    return np.asarray(z, np.float64) * np.asarray(side, np.float64) / f


def box_depth(crop_box: torch.Tensor, K: torch.Tensor, apparent: torch.Tensor) -> torch.Tensor:
    """(B,) m: ``apparent f / side``, the depth at which an apparent size (B,) m (the inverse of
    :func:`box_apparent_size`) spans the longer edge ``side`` (pixels) of crop_box (B, 4)
    (y1 x1 y2 x2), with ``f = (fx + fy) / 2`` of K (B, 3, 3)."""
    y1, x1, y2, x2 = crop_box.unbind(dim=1)
    side = torch.maximum(y2 - y1, x2 - x1).clamp_min(1.0)
    return apparent * (K[:, 0, 0] + K[:, 1, 1]) / 2.0 / side


def box_translation(crop_box: torch.Tensor, K: torch.Tensor, apparent: torch.Tensor) -> torch.Tensor:
    """(B, 3) m: the centre of crop_box (B, 4) (y1 x1 y2 x2, pixel edges) back-projected with K
    (B, 3, 3) at :func:`box_depth` (apparent (B,) m)."""
    return box_ray(crop_box, K) * box_depth(crop_box, K, apparent)[:, None]


def box_ray(crop_box: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(B, 3): the ray ``((u - cx) / fx, (v - cy) / fy, 1)`` through the centre (u, v) of
    crop_box (B, 4) (y1 x1 y2 x2, pixel edges) with K (B, 3, 3); times a depth z (m) it is the
    camera point (OpenCV camera frame) that projects to the box centre."""
    y1, x1, y2, x2 = crop_box.unbind(dim=1)
    # Pixel edges -> OpenCV's pixel-centre coordinates: the centre of pixel c is at c + 0.5.
    u, v = (x1 + x2) / 2.0 - 0.5, (y1 + y2) / 2.0 - 0.5
    return torch.stack([(u - K[:, 0, 2]) / K[:, 0, 0], (v - K[:, 1, 2]) / K[:, 1, 1], torch.ones_like(u)], dim=1)
