"""Pose recovery from a NOCS map and depth, for frames without labels: the similarity
``X_cam = s R X_nocs + t`` fitted by Umeyama inside RANSAC, as SPD's ``lib/align.py``
(``estimateSimilarityTransform``; Tian et al., ECCV 2020) does."""
from __future__ import annotations

import numpy as np

from nocsforge_core.seeds import stable_seed
from nocsforge_core.geometry import back_project, umeyama

# SPD's RANSAC (lib/align.py): 5-point samples, inlier threshold 0.1 x source diameter x
# sample scale, <= 128 iterations, stop at 99 % confidence, fail below 10 % inliers.
RANSAC = {"sample_size": 5, "threshold_ratio": 0.1, "max_iter": 128, "confidence": 0.99, "min_inlier_ratio": 0.1}


def ransac_umeyama(source: np.ndarray, target: np.ndarray, rng: np.random.Generator, *,
                   sample_size: int = 5, threshold_ratio: float = 0.1, max_iter: int = 128,
                   confidence: float = 0.99, min_inlier_ratio: float = 0.1):
    """Robust similarity ``target ~ s R source + t`` (SPD's ``estimateSimilarityTransform``).

    source: (M, 3) NOCS points; target: (M, 3) camera points (m). Inlier threshold
    ``threshold_ratio * diameter(source) * s_sample`` (so it is in target units), then a refit
    on the best hypothesis' inliers. Returns ``(s, R, t, inliers (M,) bool)`` or None when no
    hypothesis reaches ``min_inlier_ratio``. Differences from SPD, both fixes: samples are
    drawn without replacement, and the stopping rule counts the current iteration.
    """
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    m = len(src)
    if m < sample_size or src.shape != dst.shape:
        raise ValueError(f"ransac_umeyama needs two (M>={sample_size}, 3) arrays, got {src.shape}, {dst.shape}")
    diameter = 2.0 * np.linalg.norm(src - src.mean(0), axis=1).max()
    best_ratio, best = 0.0, None
    for it in range(max_iter):
        idx = rng.choice(m, sample_size, replace=False)
        s, R, t = umeyama(src[idx], dst[idx])
        inliers = np.linalg.norm(dst - (s * src @ R.T + t), axis=1) < threshold_ratio * diameter * s
        ratio = inliers.mean()
        if ratio > best_ratio:
            best_ratio, best = ratio, inliers
        if 1.0 - (1.0 - best_ratio**sample_size) ** (it + 1) > confidence:
            break
    if best is None or best_ratio < min_inlier_ratio or best.sum() < 3:
        return None
    s, R, t = umeyama(src[best], dst[best])
    return s, R, t, best


def recover_pose(frame_id: str, inst_id: int, mask: np.ndarray, depth: np.ndarray, nocs: np.ndarray,
                 K: np.ndarray) -> dict:
    """The pose of instance ``inst_id`` of a frame, as the JSON the readers cache:
    ``{"status": "ok", "s", "R", "t", "inlier_ratio"}``, or ``{"status": reason}``
    (``few_points``, ``pose_recovery_failed``). Seeded by (frame id, instance id)."""
    pts, rc = back_project(depth, K, mask == inst_id)
    if len(pts) < RANSAC["sample_size"]:
        return {"status": "few_points"}
    rng = np.random.default_rng(stable_seed("ransac", frame_id, inst_id))
    fit = ransac_umeyama(nocs[rc[:, 0], rc[:, 1]], pts, rng, **RANSAC)
    if fit is None:
        return {"status": "pose_recovery_failed"}
    s, R, t, inl = fit
    return {"status": "ok", "s": s, "R": R.tolist(), "t": t.tolist(), "inlier_ratio": float(inl.mean())}
