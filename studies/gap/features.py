"""The learned-feature distance of the gap report: the Frechet distance (Dowson & Landau
1982; as FID, Heusel et al., NeurIPS 2017) between Gaussians fitted to a trained encoder's
per-instance features, with an equal-size noise floor."""
from __future__ import annotations

import numpy as np
from scipy import linalg

from studies.gap.measure import GapConfig, SetMeasures, class_name

FD_SPLITS = 5  # random half-splits averaged for the equal-size comparison


def gaussian_frechet(mu1: np.ndarray, cov1: np.ndarray, mu2: np.ndarray, cov2: np.ndarray, eps: float = 1e-6) -> float:
    """``||mu1 - mu2||^2 + Tr(S1 + S2 - 2 sqrtm(S1 S2))`` with ``eps`` added to both diagonals
    (keeps rank-deficient covariances of small sets well-posed); the real part of sqrtm."""
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    s1, s2 = np.atleast_2d(cov1).astype(np.float64), np.atleast_2d(cov2).astype(np.float64)
    if s1.shape != s2.shape or s1.shape != (len(mu1), len(mu1)) or mu1.shape != mu2.shape:
        raise ValueError(f"gaussian_frechet: shapes mu {mu1.shape}, {mu2.shape}, cov {s1.shape}, {s2.shape} disagree")
    s1, s2 = s1 + eps * np.eye(len(mu1)), s2 + eps * np.eye(len(mu1))
    covmean = np.real(linalg.sqrtm(s1 @ s2))
    diff = mu1 - mu2
    fd = float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean))
    return max(fd, 0.0)  # rounding can leave -1e-12 for identical sets


def frechet_distance(feats_a: np.ndarray, feats_b: np.ndarray, max_dims: int = 32, eps: float = 1e-6) -> float:
    """Frechet distance between Gaussians fitted to ``feats_a`` (N, F) and ``feats_b`` (M, F),
    after projecting both on the top ``max_dims`` principal axes of the pooled features
    (a lower bound of the full-dimensional distance)."""
    a, b = np.asarray(feats_a, np.float64), np.asarray(feats_b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"frechet_distance needs (N, F) and (M, F) features, got {a.shape} and {b.shape}")
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"frechet_distance needs at least 2 instances per set, got {len(a)} and {len(b)}")
    pooled = np.concatenate([a, b])
    k = min(int(max_dims), a.shape[1], len(pooled) - 1)
    if k < a.shape[1]:
        centre = pooled.mean(0)
        # Principal axes from eigh of the (F, F) covariance: same axes as an SVD of the data,
        # cheaper and steadier in time than a threaded SVD on a busy machine.
        basis = np.linalg.eigh(np.cov(pooled, rowvar=False))[1][:, ::-1][:, :k]
        a, b = (a - centre) @ basis, (b - centre) @ basis
    return gaussian_frechet(a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False), eps)


def encode_samples(model, samples: list[dict], device, batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``(features (I, F) float64, cls_id (I,))`` of encoder samples via ``model.encode``."""
    feats, cls = [], []
    import torch  # here, not at the top: the gap report without a checkpoint needs no torch

    from training.datasets import collate, to_device

    with torch.no_grad():
        for k in range(0, len(samples), batch_size):
            batch = to_device(collate(samples[k:k + batch_size]), device)
            feats.append(model.encode(batch).double().cpu().numpy())
            cls.append(batch["cls_id"].cpu().numpy())
    if not feats:
        return np.zeros((0, 0)), np.zeros(0, np.int64)
    return np.concatenate(feats), np.concatenate(cls)


def compare_features(A: SetMeasures, B: SetMeasures, cfg: GapConfig, rng: np.random.Generator) -> dict:
    """Frechet distances of the encoder features: overall, per category with at least
    ``fd_min_instances`` per set, and an equal-size check against sampling noise.

    The distance of finite samples is biased upwards by roughly dims / n, so a noise floor
    must come from sets of the same size: over ``FD_SPLITS`` draws (``rng``), A is split in
    halves A1, A2 of h instances and h instances of B are drawn; the means of FD(A1, A2) (the
    floor) and FD(A1, B_h) are compared."""
    fa, fb = A.features, B.features
    if fa is None or fb is None or len(fa) < 2 or len(fb) < 2:
        return {"skipped": f"fewer than 2 encoder instances in {A.name} ({0 if fa is None else len(fa)}) or "
                           f"{B.name} ({0 if fb is None else len(fb)})"}
    fd = lambda x, y: frechet_distance(x, y, cfg.fd_max_dims, cfg.fd_eps)  # noqa: E731
    out = {"feature_dim": int(fa.shape[1]), "dims_used": int(min(cfg.fd_max_dims, fa.shape[1], len(fa) + len(fb) - 1)),
           "instances": {"A": int(len(fa)), "B": int(len(fb))}, "fd": fd(fa, fb), "per_category": {}}
    h = min(len(fa) // 2, len(fb))
    floor = cross = None
    if h >= 2:
        pairs = []
        for _ in range(FD_SPLITS):
            pa, pb = rng.permutation(len(fa)), rng.permutation(len(fb))
            pairs.append((fd(fa[pa[:h]], fa[pa[h:2 * h]]), fd(fa[pa[:h]], fb[pb[:h]])))
        floor, cross = (float(np.mean(v)) for v in zip(*pairs))
    out["half_size"] = h
    out["half_fd_A_A"], out["half_fd_A_B"] = floor, cross
    for cid in sorted(set(A.feature_cls.tolist()) & set(B.feature_cls.tolist())):
        ca, cb = fa[A.feature_cls == cid], fb[B.feature_cls == cid]
        if min(len(ca), len(cb)) >= cfg.fd_min_instances:
            out["per_category"][class_name(int(cid), A, B)] = {"fd": fd(ca, cb), "n": [int(len(ca)), int(len(cb))]}
    head = (f"The trained encoder's features of {B.name}'s instances lie a Frechet distance {out['fd']:.3g} "
            f"from {A.name}'s")
    if floor is None:
        out["sentence"] = head + " (too few instances for a noise floor)."
    else:
        verdict = ("larger than" if cross > 1.5 * floor else "within")
        out["sentence"] = (f"{head}; at {h} instances a side {B.name} is {cross:.3g} from half of {A.name} and the "
                           f"other half of {A.name} {floor:.3g}: the gap is {verdict} sampling noise.")
    return out
