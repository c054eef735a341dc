"""Rotation (degrees) and translation (cm) errors between predicted and ground-truth poses,
the y axes only for symmetric instances (NOCS / SPD), the minimum over each category's discrete
symmetry group where its set gives one (:mod:`nocsforge_core.symmetry`)."""
from __future__ import annotations

import numpy as np

from nocsforge_core.categories import NOCS, CategorySet
from nocsforge_core.symmetry import rotation_error_deg
from training.metrics.frames import as_shape


def rot_trans_error_batch(RT1: np.ndarray, RT2: np.ndarray, symmetric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (N,) in degrees and translation error (N,) in cm.

    RT1, RT2: (N, 4, 4) s R | t (metres). ``R = sR / cbrt(det(sR))``; symmetric pairs compare
    the y axes ``R e_y``, others use ``arccos((trace(R1 R2^T) - 1) / 2)``; the cosine is
    clipped to [-1, 1] (as SPD; NOCS did not clip and got NaN from rounding).
    """
    RT1, RT2 = np.asarray(RT1, np.float64), np.asarray(RT2, np.float64)
    symmetric = np.asarray(symmetric, dtype=bool).reshape(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        R1 = RT1[:, :3, :3] / np.cbrt(np.linalg.det(RT1[:, :3, :3]))[:, None, None]
        R2 = RT2[:, :3, :3] / np.cbrt(np.linalg.det(RT2[:, :3, :3]))[:, None, None]
        y1, y2 = R1[:, :, 1], R2[:, :, 1]
        cos_sym = np.sum(y1 * y2, axis=1) / (np.linalg.norm(y1, axis=1) * np.linalg.norm(y2, axis=1))
        cos_full = (np.einsum("nij,nij->n", R1, R2) - 1.0) / 2.0  # trace(R1 R2^T)
    cos = np.where(symmetric, cos_sym, cos_full)
    degrees = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    cm = np.linalg.norm(RT1[:, :3, 3] - RT2[:, :3, 3], axis=1) * 100.0
    return degrees, cm


def rot_trans_error_groups(RT1: np.ndarray, RT2: np.ndarray, cls_id: np.ndarray, part_visible: np.ndarray,
                           categories: CategorySet = NOCS) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rot_trans_error_batch` under each ground truth's symmetry group in ``categories``:
    (N,) class ids and part (handle) visibilities of the ground truths. The rotation error is
    ``min over S in G of angle(R1, R2 S)`` (continuous about y: between the y axes of R1 and
    R2 S). Pairs whose group has one element take :func:`rot_trans_error_batch`'s numbers."""
    cls_id = np.asarray(cls_id, np.int64).reshape(-1)
    visible = np.ones(cls_id.shape, bool) if part_visible is None else np.asarray(part_visible, bool).reshape(-1)
    deg, cm = rot_trans_error_batch(RT1, RT2, categories.symmetric_mask(cls_id, visible))
    for c in np.unique(cls_id):
        for v in (False, True):
            sel = np.nonzero((cls_id == c) & (visible == v))[0]
            if not len(sel):
                continue
            continuous, elements = categories.group(int(c), v)
            if len(elements) == 1:
                continue
            A = np.asarray(RT1, np.float64)[sel, :3, :3]
            B = np.asarray(RT2, np.float64)[sel, :3, :3]
            with np.errstate(invalid="ignore", divide="ignore"):
                A = A / np.cbrt(np.linalg.det(A))[:, None, None]
                B = B / np.cbrt(np.linalg.det(B))[:, None, None]
            deg[sel] = rotation_error_deg(A, B, continuous, elements)
    return deg, cm


def rot_trans_error(RT1: np.ndarray, RT2: np.ndarray, cls_id: int,
                    handle_visible: bool | int = True, categories: CategorySet = NOCS) -> tuple[float, float]:
    """(degrees, cm) between prediction 1 and ground truth 2 of class ``cls_id`` (1-based in
    ``categories``); RT: (4, 4) s R | t in metres; the minimum over the class's symmetry group
    (continuous about y: only the y axes are compared)."""
    RT1, RT2 = as_shape(RT1, (4, 4), "RT1"), as_shape(RT2, (4, 4), "RT2")
    deg, cm = rot_trans_error_groups(RT1[None], RT2[None], np.array([int(cls_id)]),
                                     np.array([bool(handle_visible)]), categories)
    return float(deg[0]), float(cm[0])
