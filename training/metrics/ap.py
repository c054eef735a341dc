"""VOC all-point AP (Everingham et al., IJCV 2010) of NOCS matches, per class over a whole
set of frames: :func:`compute_ap_tables` -> :class:`APResult`, and the reported
:data:`METRICS`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from nocsforge_core.categories import CATEGORY_NAMES, CategorySet
from training.metrics.frames import FrameResult
from training.metrics.iou import IoUMethod, check_iou_method, iou_3d_batch
from training.metrics.matching import match_by_iou, match_by_pose
from training.metrics.pose_errors import rot_trans_error_groups

# Thresholds of SPD's evaluate.py: the IoU list has no sentinel; degrees and shifts end with
# the 360 deg / 100 cm sentinels that stand for "no rotation / translation condition".
IOU_THRESHOLDS = np.array([i / 100 for i in range(101)])
DEGREE_THRESHOLDS = np.array([float(d) for d in range(61)] + [360.0])
SHIFT_THRESHOLDS = np.array([i / 2 for i in range(21)] + [100.0])
POSE_IOU_THRESHOLD = 0.1  # pose matching only among pairs matched at IoU > 0.1

# The reported metrics: name -> ("iou", threshold) or ("pose", degrees, cm).
METRICS: dict[str, tuple] = {
    "IoU25": ("iou", 0.25),
    "IoU50": ("iou", 0.50),
    "IoU75": ("iou", 0.75),
    "5deg2cm": ("pose", 5.0, 2.0),
    "5deg5cm": ("pose", 5.0, 5.0),
    "10deg2cm": ("pose", 10.0, 2.0),
    "10deg5cm": ("pose", 10.0, 5.0),
    "10deg10cm": ("pose", 10.0, 10.0),
}


def voc_ap(recall: np.ndarray, precision: np.ndarray) -> np.ndarray | float:
    """VOC all-point interpolated AP of score-ordered ``recall`` and ``precision`` (..., N).

    Adds the sentinels (recall 0 and 1 with precision 0), makes precision non-increasing
    from the right and sums ``delta recall * precision``. Vectorised over leading axes;
    returns a float for 1-D input. N = 0 (no predictions) gives 0.
    """
    recall, precision = np.asarray(recall, np.float64), np.asarray(precision, np.float64)
    if recall.shape != precision.shape:
        raise ValueError(f"recall {recall.shape} and precision {precision.shape} must have one shape")
    lead = recall.shape[:-1]
    r = np.concatenate([np.zeros(lead + (1,)), recall, np.ones(lead + (1,))], axis=-1)
    p = np.concatenate([np.zeros(lead + (1,)), precision, np.zeros(lead + (1,))], axis=-1)
    p = np.flip(np.maximum.accumulate(np.flip(p, -1), axis=-1), -1)
    ap = np.sum(np.diff(r, axis=-1) * p[..., 1:], axis=-1)
    return float(ap) if ap.ndim == 0 else ap


def ap_from_matches(scores: np.ndarray, matched: np.ndarray, n_gt: int) -> np.ndarray:
    """AP (K,) of predictions with ``scores`` (N,) and ``matched`` (K, N) bool (K threshold
    settings) against ``n_gt`` ground truths; predictions are ranked by decreasing score.

    Tied scores form one block: precision and recall are taken only after the whole block,
    so the AP does not depend on the order of ties (NOCS's order there is whatever numpy's
    quicksort gives; with distinct scores the two agree). This matters for predictions with
    a constant score, as ``nocsforge predict`` writes for ground-truth detections.
    """
    matched = np.asarray(matched, dtype=bool)
    matched = matched[None] if matched.ndim == 1 else matched
    if matched.ndim != 2 or matched.shape[1] != len(scores):
        raise ValueError(f"matched must be (K, {len(scores)}) for {len(scores)} scores, got {matched.shape}")
    if n_gt == 0:  # nothing to find: AP 0 if nothing was predicted either, else undefined
        return np.full(len(matched), 0.0 if len(scores) == 0 else np.nan)
    order = np.argsort(scores, kind="stable")[::-1]  # as NOCS's argsort(scores)[::-1]
    ranked = np.asarray(scores)[order]
    block_end = np.append(ranked[1:] != ranked[:-1], True)[:len(ranked)][None].repeat(len(matched), 0)
    tp = np.cumsum(matched[:, order], axis=1)
    precision = (tp / np.arange(1, len(scores) + 1))[block_end].reshape(len(matched), -1)
    recall = (tp / n_gt)[block_end].reshape(len(matched), -1)
    return np.atleast_1d(voc_ap(recall, precision))


@dataclass(frozen=True)
class APResult:
    """AP of one evaluation: per class (rows in the category set's id order; NOCS: bottle .. mug).

    iou_ap: (N, T) over ``iou_thresholds``; pose_ap: (6, D, S) over ``degree_thresholds``
    (degrees, last = 360 sentinel) x ``shift_thresholds`` (cm, last = 100 sentinel). A class
    without ground truth has NaN rows and is left out of the means. num_gt, num_pred: (6,)
    instance counts; num_pose_gt: (6,) ground truths matched at IoU > ``pose_iou_threshold``,
    the recall denominator of pose AP (NOCS / SPD ``use_matches_for_pose``).
    """

    iou_method: str
    iou_thresholds: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds: np.ndarray
    iou_ap: np.ndarray
    pose_ap: np.ndarray
    num_gt: np.ndarray
    num_pred: np.ndarray
    num_pose_gt: np.ndarray
    num_invalid_pred: int
    pose_iou_threshold: float = POSE_IOU_THRESHOLD
    names: tuple[str, ...] = CATEGORY_NAMES  # the row names: the set's categories

    @property
    def mean_iou_ap(self) -> np.ndarray:
        """(T,) mean over the classes that have ground truth."""
        return _class_mean(self.iou_ap)

    @property
    def mean_pose_ap(self) -> np.ndarray:
        """(D, S) mean over the classes that have ground truth."""
        return _class_mean(self.pose_ap)

    def iou_at(self, threshold: float) -> np.ndarray:
        """(7,) AP per class then the mean, at one IoU threshold of ``iou_thresholds``."""
        k = _index(self.iou_thresholds, threshold, "IoU")
        return np.append(self.iou_ap[:, k], self.mean_iou_ap[k])

    def pose_at(self, degrees: float, cm: float) -> np.ndarray:
        """(7,) AP per class then the mean, at one (degrees, cm) threshold pair."""
        d = _index(self.degree_thresholds, degrees, "degree")
        s = _index(self.shift_thresholds, cm, "shift")
        return np.append(self.pose_ap[:, d, s], self.mean_pose_ap[d, s])

    def table(self) -> dict[str, dict[str, float]]:
        """The reported metrics (:data:`METRICS`): name -> {class name or "mean": AP in [0, 1]}."""
        out = {}
        for name, spec in METRICS.items():
            values = self.iou_at(spec[1]) if spec[0] == "iou" else self.pose_at(spec[1], spec[2])
            out[name] = dict(zip(list(self.names) + ["mean"], (float(v) for v in values)))
        return out


def _class_mean(per_class: np.ndarray) -> np.ndarray:
    present = ~np.isnan(per_class.reshape(len(per_class), -1)[:, 0])
    if not present.any():
        return np.full(per_class.shape[1:], np.nan)
    return per_class[present].mean(axis=0)


def _index(values: np.ndarray, x: float, what: str) -> int:
    hits = np.nonzero(np.isclose(values, x, rtol=0, atol=1e-9))[0]
    if not len(hits):
        raise KeyError(f"{what} threshold {x} was not evaluated; evaluated: {values.tolist()}")
    return int(hits[0])


def _stack(arrays: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    """Concatenate per-frame (n_f, *shape) arrays; (0, *shape) for none."""
    return np.concatenate([a.reshape((-1,) + shape) for a in arrays]) if arrays else np.zeros((0,) + shape)


def compute_ap_tables(frames: Sequence[FrameResult], iou_method: IoUMethod = "legacy", *,
                      iou_thresholds: np.ndarray = IOU_THRESHOLDS,
                      degree_thresholds: np.ndarray = DEGREE_THRESHOLDS,
                      shift_thresholds: np.ndarray = SHIFT_THRESHOLDS,
                      pose_iou_threshold: float = POSE_IOU_THRESHOLD,
                      categories: CategorySet | None = None) -> APResult:
    """NOCS IoU and pose AP of a set of frames, per class, over all thresholds.

    Per frame and class: predictions sorted by score; IoU matching (:func:`match_by_iou`) at
    each IoU threshold; pose matching (:func:`match_by_pose`) among the predictions and
    ground truths matched at IoU > ``pose_iou_threshold``. Matches of all frames are pooled
    per class and scored with VOC AP (:func:`ap_from_matches`).

    Legacy fidelity: IoUs are rounded to float32 before the threshold tests (NOCS stores them
    in a float32 array) and ties in scores or IoU are ordered as NOCS's reversed argsort.
    Departure: a class with no ground truth in the set gets NaN (NOCS: 0 or NaN) and is left
    out of the mean, so subsets without, e.g., laptops are not pulled down.

    ``categories``: the set the ids belong to (None: the frames' own, else NOCS); one AP row
    per category, and the rotation error is the minimum over each category's symmetry group.
    """
    cats = categories if categories is not None else (frames[0].category_set if len(frames) else None)
    if cats is None:
        from nocsforge_core.categories import NOCS as cats
    N_CLASSES = cats.n_classes
    check_iou_method(iou_method)
    iou_thr = np.asarray(iou_thresholds, dtype=np.float64)
    deg_thr = np.asarray(degree_thresholds, dtype=np.float64)
    cm_thr = np.asarray(shift_thresholds, dtype=np.float64)
    match_thr = np.append(iou_thr, pose_iou_threshold)  # last row: the pose gate

    # All instances of the set in flat arrays; a group is one (frame, class) with its
    # predictions (score-sorted) and ground truths as flat indices, and its pairs' offset.
    pred_RTs = _stack([fr.pred_RTs for fr in frames], (4, 4))
    pred_scales = _stack([fr.pred_scales for fr in frames], (3,))
    pred_scores = _stack([fr.pred_scores for fr in frames], ())
    gt_RTs = _stack([fr.gt_RTs for fr in frames], (4, 4))
    gt_scales = _stack([fr.gt_scales for fr in frames], (3,))
    pred_start = np.cumsum([0] + [len(fr.pred_class_ids) for fr in frames])
    gt_start = np.cumsum([0] + [len(fr.gt_class_ids) for fr in frames])

    groups, pair_pred, pair_gt, pair_sym, pair_vis = [], [], [], [], []
    n_pairs = 0
    for f, fr in enumerate(frames):
        for c in range(1, N_CLASSES + 1):
            g = np.nonzero(fr.gt_class_ids == c)[0]
            p = np.nonzero(fr.pred_class_ids == c)[0]
            if not len(g) and not len(p):
                continue
            p = p[np.argsort(fr.pred_scores[p], kind="stable")[::-1]]  # as NOCS's reversed argsort
            groups.append((c, p + pred_start[f], g + gt_start[f], n_pairs))
            if len(p) and len(g):
                sym = cats.symmetric_mask(fr.gt_class_ids[g], fr.gt_handle_visibility[g])
                pair_pred.append(np.repeat(p + pred_start[f], len(g)))
                pair_gt.append(np.tile(g + gt_start[f], len(p)))
                pair_sym.append(np.tile(sym, len(p)))
                pair_vis.append(np.tile(fr.gt_handle_visibility[g], len(p)))
                n_pairs += len(p) * len(g)
    pair_pred = np.concatenate(pair_pred) if pair_pred else np.zeros(0, np.int64)
    pair_gt = np.concatenate(pair_gt) if pair_gt else np.zeros(0, np.int64)
    pair_sym = np.concatenate(pair_sym) if pair_sym else np.zeros(0, bool)
    pair_vis = np.concatenate(pair_vis) if pair_vis else np.zeros(0, bool)
    gt_ids = _stack([fr.gt_class_ids for fr in frames], ()).astype(np.int64)
    pR, gR = pred_RTs[pair_pred], gt_RTs[pair_gt]
    ious = iou_3d_batch(pR, gR, pred_scales[pair_pred], gt_scales[pair_gt], pair_sym, iou_method)
    ious = ious.astype(np.float32)  # NOCS keeps IoUs in float32: same threshold tests
    # Box IoU needs no discrete group: a rotation of a box's symmetry group (half turns about its
    # axes, quarter turns of a square base) maps the box onto itself.
    degs, cms = rot_trans_error_groups(pR, gR, gt_ids[pair_gt], pair_vis, cats)

    iou_scores = [[] for _ in range(N_CLASSES)]
    iou_hits = [[] for _ in range(N_CLASSES)]
    pose_scores = [[] for _ in range(N_CLASSES)]
    pose_hits = [[] for _ in range(N_CLASSES)]
    num_gt = np.zeros(N_CLASSES, dtype=np.int64)
    num_pred = np.zeros(N_CLASSES, dtype=np.int64)
    num_pose_gt = np.zeros(N_CLASSES, dtype=np.int64)
    for c, p, g, off in groups:
        k = c - 1
        P, G = len(p), len(g)
        num_gt[k] += G
        num_pred[k] += P
        if P == 0:
            continue
        scores = pred_scores[p]
        pair_iou = ious[off:off + P * G].reshape(P, G)
        pred_m, gt_m = match_by_iou(pair_iou, match_thr)
        iou_scores[k].append(scores)
        iou_hits[k].append(pred_m[:-1] >= 0)
        keep_p, keep_g = pred_m[-1] >= 0, gt_m[-1] >= 0
        num_pose_gt[k] += int(keep_g.sum())
        if not keep_p.any():
            continue
        sub = np.ix_(keep_p, keep_g)
        pose_m, _ = match_by_pose(degs[off:off + P * G].reshape(P, G)[sub],
                                  cms[off:off + P * G].reshape(P, G)[sub], deg_thr, cm_thr)
        pose_scores[k].append(scores[keep_p])
        pose_hits[k].append(pose_m >= 0)

    iou_ap = np.full((N_CLASSES, len(iou_thr)), np.nan)
    pose_ap = np.full((N_CLASSES, len(deg_thr), len(cm_thr)), np.nan)
    for k in range(N_CLASSES):
        if num_gt[k] == 0:
            continue
        s = np.concatenate(iou_scores[k]) if iou_scores[k] else np.zeros(0)
        m = np.concatenate(iou_hits[k], axis=1) if iou_hits[k] else np.zeros((len(iou_thr), 0), bool)
        iou_ap[k] = ap_from_matches(s, m, int(num_gt[k]))
        s = np.concatenate(pose_scores[k]) if pose_scores[k] else np.zeros(0)
        m = (np.concatenate(pose_hits[k], axis=2) if pose_hits[k]
             else np.zeros((len(deg_thr), len(cm_thr), 0), bool))
        pose_ap[k] = ap_from_matches(s, m.reshape(len(deg_thr) * len(cm_thr), len(s)),
                                     int(num_pose_gt[k])).reshape(len(deg_thr), len(cm_thr))
    n_invalid = int(sum(int((~fr.valid_pred).sum()) for fr in frames))
    return APResult(iou_method, iou_thr, deg_thr, cm_thr, iou_ap, pose_ap, num_gt, num_pred,
                    num_pose_gt, n_invalid, float(pose_iou_threshold), cats.names)
