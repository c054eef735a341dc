"""Greedy NOCS matching of one class in one frame, by IoU and by pose, at every threshold at
once (the rules of NOCS's ``compute_matches`` as SPD keeps them)."""
from __future__ import annotations

import numpy as np


def match_by_iou(ious: np.ndarray, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS IoU matching of one class in one frame, at every threshold at once.

    ious: (P, G) with predictions already sorted by decreasing score. thresholds: (T,).
    Each prediction takes ground truths by decreasing IoU, skips those already matched,
    stops at the first with IoU < threshold and matches when IoU > threshold (strict); equal
    IoU is skipped. NaN IoUs (legacy) compare False both ways, so they are skipped without
    stopping the search — what the legacy loop does with them.
    Returns ``pred_match (T, P)`` and ``gt_match (T, G)``: the matched index or -1.
    """
    P, G = ious.shape
    T = len(thresholds)
    pred_match = np.full((T, P), -1, dtype=np.int64)
    gt_match = np.full((T, G), -1, dtype=np.int64)
    if P == 0 or G == 0:
        return pred_match, gt_match
    # Descending order as NOCS's argsort(...)[::-1] (ties: later index first, NaN first).
    order = np.argsort(ious, axis=1, kind="stable")[:, ::-1]
    for i in range(P):
        searching = np.ones(T, dtype=bool)
        for j in order[i]:
            free = searching & (gt_match[:, j] < 0)
            v = ious[i, j]
            hit = free & (v > thresholds)
            gt_match[hit, j] = i
            pred_match[hit, i] = j
            searching &= ~(hit | (free & (v < thresholds)))
            if not searching.any():
                break
    return pred_match, gt_match


def match_by_pose(degrees: np.ndarray, cm: np.ndarray, degree_thresholds: np.ndarray,
                  shift_thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS pose matching of one class in one frame, at every threshold pair at once.

    degrees, cm: (P, G) errors, predictions sorted by decreasing score. Each prediction takes
    ground truths by increasing ``degrees + cm`` and matches the first unmatched one with
    ``degrees <= d`` and ``cm <= s``. NaN errors never match (NOCS's ``>`` tests would let
    them through; they only arise from invalid poses, which never pass the IoU matching).
    Returns ``pred_match (D, S, P)`` and ``gt_match (D, S, G)``: matched index or -1.
    """
    P, G = degrees.shape
    D, S = len(degree_thresholds), len(shift_thresholds)
    pred_match = np.full((D, S, P), -1, dtype=np.int64)
    gt_match = np.full((D, S, G), -1, dtype=np.int64)
    if P == 0 or G == 0:
        return pred_match, gt_match
    order = np.argsort(degrees + cm, axis=1, kind="stable")
    deg_ok = degrees[..., None] <= degree_thresholds  # (P, G, D)
    cm_ok = cm[..., None] <= shift_thresholds  # (P, G, S)
    for i in range(P):
        searching = np.ones((D, S), dtype=bool)
        for j in order[i]:
            hit = searching & (gt_match[:, :, j] < 0) & deg_ok[i, j][:, None] & cm_ok[i, j][None, :]
            gt_match[:, :, j][hit] = i
            pred_match[:, :, i][hit] = j
            searching &= ~hit
            if not searching.any():
                break
    return pred_match, gt_match
