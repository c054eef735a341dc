"""Depth errors of predictions that point at an object: the diagnostic of a monocular (RGB-only)
estimator, whose IoU turns on its depth (FAP-Net; ``nocsforge predict --model scale-blind``).

Pairing, per frame and class, predictions by decreasing score, greedy: a prediction pairs with
the unpaired ground truth whose box-centre ray (``t / ||t||``, OpenCV camera frame) makes the
smallest angle with its own, if that angle is below the ground truth's angular radius (half its
box diagonal ``s`` over ``||t||``). So the prediction points at that object, whatever its depth.
Unlike the IoU matching, this pairs a box that is right in the image and wrong in depth.

For each pair, the relative depth error is ``e = z_pred / z_gt - 1``, with z the camera z of the
box centres (metres). It is reported per class, and as the mean over the classes with pairs:
the pairs, the unpaired ground truths, the median of ``|e|``, the median of ``e`` (> 0: too
far), and the share with ``|e|`` within each of :data:`DEPTH_TOLERANCES`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from nocsforge_core.categories import NOCS
from training.metrics.frames import FrameResult

DEPTH_TOLERANCES = (0.05, 0.10)
DEPTH_STATS = ("median_abs", "median", *(f"within_{round(100 * t)}" for t in DEPTH_TOLERANCES))


def pair_by_ray(pred_t: np.ndarray, gt_t: np.ndarray, gt_diagonal: np.ndarray) -> np.ndarray:
    """(P,) index of the ground truth each prediction pairs with, or -1 (module docstring).

    pred_t: (P, 3) predicted box centres, sorted by decreasing score; gt_t: (G, 3) and
    gt_diagonal: (G,) the ground truths' box centres and diagonals (metres, camera frame).
    """
    pred_t, gt_t = np.asarray(pred_t, np.float64).reshape(-1, 3), np.asarray(gt_t, np.float64).reshape(-1, 3)
    out = np.full(len(pred_t), -1, dtype=np.int64)
    if not len(pred_t) or not len(gt_t):
        return out
    dist = np.linalg.norm(gt_t, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rp = pred_t / np.linalg.norm(pred_t, axis=1, keepdims=True)
        angle = np.arccos(np.clip(rp @ (gt_t / dist[:, None]).T, -1.0, 1.0))  # (P, G), NaN for t = 0
    radius = 0.5 * np.asarray(gt_diagonal, np.float64) / dist
    free = np.ones(len(gt_t), dtype=bool)
    for i in range(len(pred_t)):
        cand = np.where(free & (angle[i] < radius), angle[i], np.inf)
        j = int(np.argmin(cand))
        if np.isfinite(cand[j]):
            out[i], free[j] = j, False
    return out


def depth_errors(frames: Sequence[FrameResult]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e (K,) relative depth errors of the pairs, their class ids (K,), unpaired ground
    truths per class (N_CLASSES,)) over ``frames``; predictions that are not similarities
    never pair."""
    N_CLASSES = frames[0].category_set.n_classes if len(frames) else NOCS.n_classes
    errors, classes = [], []
    unpaired = np.zeros(N_CLASSES, dtype=np.int64)
    for fr in frames:
        gt_diag = np.cbrt(np.linalg.det(fr.gt_RTs[:, :3, :3]))  # s R in the 3x3 block: det = s^3
        for c in range(1, N_CLASSES + 1):
            g = np.nonzero(fr.gt_class_ids == c)[0]
            p = np.nonzero((fr.pred_class_ids == c) & fr.valid_pred)[0]
            p = p[np.argsort(-fr.pred_scores[p], kind="stable")]
            match = pair_by_ray(fr.pred_RTs[p, :3, 3], fr.gt_RTs[g, :3, 3], gt_diag[g])
            hit = match >= 0
            errors.append(fr.pred_RTs[p[hit], 2, 3] / fr.gt_RTs[g[match[hit]], 2, 3] - 1.0)
            classes.append(np.full(int(hit.sum()), c))
            unpaired[c - 1] += len(g) - int(hit.sum())
    return np.concatenate(errors) if errors else np.zeros(0), \
        np.concatenate(classes) if classes else np.zeros(0, np.int64), unpaired


def depth_error_table(frames: Sequence[FrameResult]) -> dict:
    """``{"classes": {name: {"pairs", "unpaired_gt", *DEPTH_STATS}}, "mean": {*DEPTH_STATS}}``;
    stats are fractions (``median_abs`` 0.1 = 10 %), None for a class without pairs; the mean
    is over the classes with pairs."""
    e, cls, unpaired = depth_errors(frames)
    table = {}
    names = frames[0].category_set.names if len(frames) else NOCS.names
    for c, name in enumerate(names, start=1):
        ec = e[cls == c]
        row: dict = {"pairs": int(len(ec)), "unpaired_gt": int(unpaired[c - 1])}
        if len(ec):
            row.update(median_abs=float(np.median(np.abs(ec))), median=float(np.median(ec)),
                       **{f"within_{round(100 * t)}": float(np.mean(np.abs(ec) <= t)) for t in DEPTH_TOLERANCES})
        else:
            row.update(dict.fromkeys(DEPTH_STATS))
        table[name] = row
    have = [r for r in table.values() if r["pairs"]]
    mean = {k: (float(np.mean([r[k] for r in have])) if have else None) for k in DEPTH_STATS}
    return {"classes": table, "mean": mean}
