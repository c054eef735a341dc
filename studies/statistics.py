"""The statistics of a study over seeds: the spread of a metric, and the paired difference
between two settings with its t interval (scipy.stats.t)."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import stats as scipy_stats


def spread(values: Sequence[float]) -> dict:
    """n, mean, std (ddof 1; None below 2 values), min, max of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    return {"n": int(len(v)), "mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else None,
            "min": float(v.min()), "max": float(v.max())}


def paired_stats(baseline: Sequence[float], variant: Sequence[float], confidence: float = 0.95) -> dict:
    """The paired difference ``variant - baseline`` over seeds (element k of both = seed k).

    Returns n (pairs with both values finite), mean, std (ddof 1), sem = std / sqrt(n), the
    two-sided ``confidence`` t interval ``mean -+ t_{(1+c)/2, n-1} sem`` (scipy.stats.t),
    and ``significant`` = the interval excludes 0. Below 2 pairs std and the interval are
    None and nothing is significant.
    """
    a, b = np.asarray(baseline, float), np.asarray(variant, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired_stats: need two 1-D sequences of one length (one value per seed), got "
                         f"shapes {a.shape} and {b.shape}")
    d = (b - a)[np.isfinite(a) & np.isfinite(b)]
    n = len(d)
    out = {"n": n, "mean": float(d.mean()) if n else None, "std": None, "sem": None, "t_crit": None,
           "ci_low": None, "ci_high": None, "confidence": confidence, "significant": False}
    if n >= 2:
        sd = float(d.std(ddof=1))
        sem = sd / math.sqrt(n)
        tc = float(scipy_stats.t.ppf(0.5 + confidence / 2, n - 1))
        lo, hi = out["mean"] - tc * sem, out["mean"] + tc * sem
        out.update(std=sd, sem=sem, t_crit=tc, ci_low=lo, ci_high=hi, significant=bool(lo > 0 or hi < 0))
    return out

