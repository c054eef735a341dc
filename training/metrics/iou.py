"""3D IoU of predicted and ground-truth boxes, three methods (see :mod:`training.metrics`):
``legacy`` (NOCS ``compute_3d_iou_new`` with its bug), ``aligned`` (CATRE's corrected IoU) and
``oriented`` (exact), each with the max over rotations about y for symmetric instances."""
from __future__ import annotations

import math
from typing import Literal

import numpy as np

from nocsforge_core.categories import is_symmetric
from nocsforge_core.geometry import rotation_y
from training.metrics.box_intersection import BOX_SIGNS, intersection_volume
from training.metrics.frames import as_shape, valid_similarity

IoUMethod = Literal["legacy", "aligned", "oriented"]
IOU_METHODS: tuple[str, ...] = ("legacy", "aligned", "oriented")
IOU_METHOD_LABELS: dict[str, str] = {
    "legacy": "legacy IoU (NOCS compute_3d_iou_new, 8-D box bug; the published tables)",
    "aligned": "corrected IoU (axis-aligned boxes of the transformed corners, CATRE)",
    "oriented": "exact oriented-box IoU (convex polytope intersection)",
}
N_SYMMETRY_ROTATIONS = 20  # rotations of the prediction about its y axis for symmetric classes


def box_corners_cam(RTs: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Camera-frame corners (N, 8, 3) of the boxes of extents ``scales`` (N, 3) under ``RTs``
    (N, 4, 4); corner order of :func:`nocsforge_core.geometry.box_corners`."""
    local = BOX_SIGNS[None] * (scales[:, None, :] / 2.0)
    return local @ np.swapaxes(RTs[:, :3, :3], 1, 2) + RTs[:, None, :3, 3]


def _iou_legacy(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """NOCS ``compute_3d_iou_new`` on corners (N, 8, 3): min / max over x, y, z *per corner*
    (the published bug), then the IoU of the two resulting "8-D boxes". 0 / 0 gives NaN."""
    max1, min1 = c1.max(axis=2), c1.min(axis=2)  # (N, 8): the wrong axis, kept on purpose
    max2, min2 = c2.max(axis=2), c2.min(axis=2)
    overlap = np.minimum(max1, max2) - np.maximum(min1, min2)
    with np.errstate(invalid="ignore", divide="ignore"):
        inter = np.where(overlap.min(axis=1) < 0, 0.0, np.prod(overlap, axis=1))
        union = np.prod(max1 - min1, axis=1) + np.prod(max2 - min2, axis=1) - inter
        return inter / union


def _iou_aligned(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Corrected IoU: axis-aligned camera-frame boxes of the corners (N, 8, 3)."""
    max1, min1 = c1.max(axis=1), c1.min(axis=1)  # (N, 3): reduction over the points
    max2, min2 = c2.max(axis=1), c2.min(axis=1)
    inter = np.prod(np.clip(np.minimum(max1, max2) - np.maximum(min1, min2), 0.0, None), axis=1)
    union = np.prod(max1 - min1, axis=1) + np.prod(max2 - min2, axis=1) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _iou_oriented(RT1: np.ndarray, scales1: np.ndarray, RT2: np.ndarray, scales2: np.ndarray) -> np.ndarray:
    """Exact IoU (N,) of the oriented boxes (parallelepipeds if a 3x3 block is not a scaled
    rotation)."""
    c1, E1 = RT1[:, :3, 3], RT1[:, :3, :3] * (scales1[:, None, :] / 2.0)
    c2, E2 = RT2[:, :3, 3], RT2[:, :3, :3] * (scales2[:, None, :] / 2.0)
    vol1 = 8.0 * np.abs(np.linalg.det(E1))
    vol2 = 8.0 * np.abs(np.linalg.det(E2))
    inter = intersection_volume(c1, E1, c2, E2)
    union = vol1 + vol2 - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


_PAIR_IOU = {"legacy": _iou_legacy, "aligned": _iou_aligned}


def check_iou_method(method: str) -> None:
    if method not in IOU_METHODS:
        raise ValueError(f"unknown IoU method {method!r}; expected one of {list(IOU_METHODS)}")


def iou_3d_batch(RT1: np.ndarray, RT2: np.ndarray, scales1: np.ndarray, scales2: np.ndarray,
                 symmetric: np.ndarray, method: IoUMethod = "legacy") -> np.ndarray:
    """3D IoU (N,) of predictions 1 and ground truths 2.

    RT1, RT2: (N, 4, 4) s R | t; scales1, scales2: (N, 3) NOCS extents; symmetric: (N,) bool
    (see :func:`nocsforge_core.categories.is_symmetric`). For symmetric pairs the IoU is the max over
    ``RT1 @ Ry(2 pi i / 20)``, i = 0..19. Legacy keeps NOCS's quirks: a NaN rotation is
    ignored by the max (which starts at 0, as Python's ``max`` does there), a NaN of an
    asymmetric pair is returned. A prediction that is not a similarity gets NaN.
    """
    check_iou_method(method)
    RT1, RT2 = np.asarray(RT1, np.float64), np.asarray(RT2, np.float64)
    scales1, scales2 = np.asarray(scales1, np.float64), np.asarray(scales2, np.float64)
    symmetric = np.asarray(symmetric, dtype=bool).reshape(-1)
    N = len(RT1)
    out = np.full(N, np.nan)
    valid = valid_similarity(RT1) & valid_similarity(RT2) & np.all(np.isfinite(scales1), axis=1)
    asym, sym = np.nonzero(valid & ~symmetric)[0], np.nonzero(valid & symmetric)[0]
    if len(asym):
        out[asym] = _iou_pairs(RT1[asym], RT2[asym], scales1[asym], scales2[asym], method)
    if len(sym):
        # Ry(theta + pi) maps a centred box onto itself, so the corrected IoUs repeat after 10
        # rotations; legacy pairs corners by index, which the half-turn permutes: all 20.
        n_rot = N_SYMMETRY_ROTATIONS if method == "legacy" else N_SYMMETRY_ROTATIONS // 2
        Ry = np.zeros((n_rot, 4, 4))
        Ry[:, 3, 3] = 1.0
        Ry[:, :3, :3] = [rotation_y(2 * math.pi * i / N_SYMMETRY_ROTATIONS) for i in range(n_rot)]
        rot_RT1 = (RT1[sym][:, None] @ Ry[None]).reshape(-1, 4, 4)  # (n * n_rot, 4, 4)
        rep = lambda a: np.repeat(a[sym], n_rot, axis=0)  # noqa: E731
        iou = _iou_pairs(rot_RT1, rep(RT2), rep(scales1), rep(scales2), method).reshape(-1, n_rot)
        # fmax skips NaN and the initial 0 mirrors NOCS's ``max_iou = 0`` loop.
        out[sym] = np.fmax.reduce(iou, axis=1, initial=0.0) if method == "legacy" else iou.max(axis=1)
    return out


def _iou_pairs(RT1, RT2, scales1, scales2, method: str) -> np.ndarray:
    if method == "oriented":
        return _iou_oriented(RT1, scales1, RT2, scales2)
    return _PAIR_IOU[method](box_corners_cam(RT1, scales1), box_corners_cam(RT2, scales2))


def iou_3d(RT1: np.ndarray, RT2: np.ndarray, scales1: np.ndarray, scales2: np.ndarray, cls_id: int,
           handle_visible: bool | int = True, method: IoUMethod = "legacy") -> float:
    """3D IoU of prediction 1 and ground truth 2 of class ``cls_id`` (1-based).

    RT1, RT2: (4, 4) s R | t (metres); scales1, scales2: (3,) NOCS extents; handle_visible:
    the ground-truth mug's handle visibility (a mug without visible handle is symmetric).
    method: "legacy" | "aligned" | "oriented" (module docstring). Legacy can return NaN.
    """
    RT1, RT2 = as_shape(RT1, (4, 4), "RT1"), as_shape(RT2, (4, 4), "RT2")
    s1, s2 = as_shape(scales1, (3,), "scales1"), as_shape(scales2, (3,), "scales2")
    sym = is_symmetric(int(cls_id), handle_visible)
    return float(iou_3d_batch(RT1[None], RT2[None], s1[None], s2[None], np.array([sym]), method)[0])

