"""The NOCS results of one frame (:class:`FrameResult`), checked on construction, in the
conventions of :mod:`training.metrics`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nocsforge_core.categories import CATEGORIES, NOCS, CategorySet

N_CLASSES = len(CATEGORIES)  # of the default (NOCS) set; a frame of another set reads its own


@dataclass(frozen=True)
class FrameResult:
    """Ground truth and predictions of one frame, in the NOCS results format.

    gt_class_ids: (G,) int, 1-based. gt_RTs: (G, 4, 4) s R | t (metres). gt_scales: (G, 3)
    NOCS extents. gt_handle_visibility: (G,) 0/1, only read for mugs (None: all visible).
    pred_class_ids: (P,) int, 1-based. pred_RTs: (P, 4, 4). pred_scales: (P, 3).
    pred_scores: (P,) detection confidences. source: where the frame came from (errors).
    categories: the category set the ids belong to (None: the six NOCS categories).

    Arrays are converted and checked on construction; a bad one raises ``ValueError`` naming
    ``source`` and the key. Prediction poses that are not similarities (non-finite, last row
    not [0, 0, 0, 1], ``det(s R) <= 0``) are allowed: they never match (``valid_pred``).
    """

    gt_class_ids: np.ndarray
    gt_RTs: np.ndarray
    gt_scales: np.ndarray
    pred_class_ids: np.ndarray
    pred_RTs: np.ndarray
    pred_scales: np.ndarray
    pred_scores: np.ndarray
    gt_handle_visibility: np.ndarray | None = None
    source: str = ""
    categories: CategorySet | None = None
    valid_pred: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        where = self.source or "frame"
        cats = self.category_set
        G = _check_ids(self.gt_class_ids, "gt_class_ids", where, cats)
        P = _check_ids(self.pred_class_ids, "pred_class_ids", where, cats)
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("gt_class_ids", np.asarray(self.gt_class_ids, dtype=np.int64).reshape(-1))
        set_("pred_class_ids", np.asarray(self.pred_class_ids, dtype=np.int64).reshape(-1))
        set_("gt_RTs", _check_array(self.gt_RTs, "gt_RTs", (G, 4, 4), where))
        set_("gt_scales", _check_array(self.gt_scales, "gt_scales", (G, 3), where))
        set_("pred_RTs", _check_array(self.pred_RTs, "pred_RTs", (P, 4, 4), where))
        set_("pred_scales", _check_array(self.pred_scales, "pred_scales", (P, 3), where))
        set_("pred_scores", _check_array(self.pred_scores, "pred_scores", (P,), where))
        hv = np.ones(G) if self.gt_handle_visibility is None else self.gt_handle_visibility
        set_("gt_handle_visibility", _check_array(hv, "gt_handle_visibility", (G,), where).astype(bool))
        if not np.all(np.isfinite(self.pred_scores)):
            raise ValueError(f"{where}: 'pred_scores' must be finite, got {self.pred_scores}")
        bad_gt = np.nonzero(~valid_similarity(self.gt_RTs))[0]
        if len(bad_gt):
            raise ValueError(f"{where}: 'gt_RTs'[{int(bad_gt[0])}] is not a similarity transform "
                             f"(expected finite s R | t with last row [0, 0, 0, 1] and det > 0): "
                             f"{self.gt_RTs[bad_gt[0]].tolist()}")
        if not np.all(np.isfinite(self.gt_scales)) or np.any(self.gt_scales <= 0):
            raise ValueError(f"{where}: 'gt_scales' must be finite and positive (NOCS extents), got "
                             f"{self.gt_scales.tolist()}")
        set_("valid_pred", valid_similarity(self.pred_RTs) & np.all(np.isfinite(self.pred_scales), axis=1))


    @property
    def category_set(self) -> CategorySet:
        return NOCS if self.categories is None else self.categories


def _check_ids(ids, key: str, where: str, cats: CategorySet = NOCS) -> int:
    a = np.asarray(ids)
    if a.ndim > 1 or (a.size and not np.issubdtype(a.dtype, np.number)):
        raise ValueError(f"{where}: '{key}' must be a 1-D array of class ids, got shape {a.shape} dtype {a.dtype}")
    a = a.reshape(-1)
    if a.size and (np.any(a != np.round(a)) or a.min() < 1 or a.max() > cats.n_classes):
        named = ", ".join(f"{c.cls_id}={c.name}" for c in cats.categories[:12]) + (", ..." if cats.n_classes > 12 else "")
        raise ValueError(f"{where}: '{key}' holds {sorted(set(a.tolist()))}; expected 1-based class ids "
                         f"1..{cats.n_classes} of category set {cats.name!r} ({named})")
    return int(a.size)


def _check_array(value, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: '{key}' is not a numeric array ({e})") from None
    if a.size == 0 and shape[0] == 0:
        return a.reshape(shape)  # empty lists / (0,) arrays stand for "no instances"
    if a.shape != shape:
        raise ValueError(f"{where}: '{key}' has shape {a.shape}; expected {shape} "
                         f"(N = number of class ids)")
    return a


def valid_similarity(RTs: np.ndarray) -> np.ndarray:
    """(N,) bool: finite 4x4 ``s R | t`` with last row [0, 0, 0, 1] and ``det(s R) > 0``."""
    RTs = np.asarray(RTs, dtype=np.float64).reshape(-1, 4, 4)
    finite = np.all(np.isfinite(RTs), axis=(1, 2))
    last = np.all(np.abs(RTs[:, 3] - [0.0, 0.0, 0.0, 1.0]) < 1e-6, axis=1)
    with np.errstate(invalid="ignore"):
        det = np.linalg.det(np.where(finite[:, None, None], RTs, 0.0)[:, :3, :3])
    return finite & last & (det > 0)


def as_shape(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``a`` as a float64 array of ``shape``; a ValueError naming ``name`` otherwise."""
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a

