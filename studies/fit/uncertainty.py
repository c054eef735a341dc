"""How well the target pins each statistic down, the objective that weighs the statistics by
it, and an interval for every distance: a bootstrap over frames (Efron, 1979).

A fit compares finite sets of frames: the target's (a sample of the camera's frames) and the
scene's (a few rendered frames). Each resample draws, with replacement and seeded
(:func:`nocsforge_core.seeds.make_rng`), as many target frames as were measured and as many
source frames as were rendered; the same resamples serve every candidate, so candidates are
compared on paired draws.

- **spread** of a statistic: the root mean square, over resamples, of the distance between a
  resample and the full set it was drawn from (target and source in quadrature), floored by
  :data:`studies.fit.measures.STATISTICS`. It is the distance that frame sampling alone gives:
  a statistic the target pins down tightly has a small spread.
- **objective**: each distance divided by its spread (how many sampling spreads away the
  candidate is), averaged within the depth statistics and within the image statistics, and the
  two group means summed with explicit weights (:data:`DEFAULT_WEIGHTS`): a noisy statistic
  weighs little, and neither group outvotes the other by having more statistics.
- **interval** of a distance: the central :data:`CONFIDENCE` percentile interval of the
  candidate's distance over the resamples, shifted by the bootstrap's bias (:func:`interval`).
- the **search** minimises the objective plus :data:`WORSENING_WEIGHT` per spread beyond the
  first that a statistic moves away from the target compared with the scene as given
  (:meth:`Weighing.excess`): a barrier, several times a statistic's own weight in its group
  mean, so that the optimiser trades no statistic for the others (#31: a fit must make none
  worse than the scene as given by more than its uncertainty).
- a statistic is **worsened** when its distance after the fit exceeds the scene's by more
  than its spread and the interval of the fitted distance lies wholly above the scene's
  distance (:func:`worsened`): a change frame sampling explains is not a worsening.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nocsforge_core.seeds import make_rng
from studies.fit.measures import GROUPS, STATISTICS, FitStats, Summary, summary, summary_distances, take_frames
from studies.gap.measure import GapConfig

CONFIDENCE = 0.95
DEFAULT_WEIGHTS = {"depth": 1.0, "image": 1.0}
MISSING_PENALTY = 3.0  # a statistic a candidate leaves without data: 3x its term before (at least 3)
# A fitted statistic more than this many spreads from the target: the chosen model does not
# explain the target (or the scene's frames differ from the target's in that statistic).
POOR_SPREADS = 6.0
# The search's barrier: objective units per spread beyond the first that a statistic worsens
# (a statistic's own term weighs 1 / 7 of the depth group, 1 / 8 of the image group).
WORSENING_WEIGHT = 1.0


def check_weights(weights: dict | None) -> dict:
    """:data:`DEFAULT_WEIGHTS` updated with ``weights``; ValueError naming the bad key or value."""
    out = {**DEFAULT_WEIGHTS, **(weights or {})}
    bad = sorted(set(out) - set(DEFAULT_WEIGHTS))
    if bad:
        raise ValueError(f"fit weights: unknown group(s) {bad}; expected {sorted(DEFAULT_WEIGHTS)}")
    for k, v in out.items():
        if not (isinstance(v, (int, float)) and 0 <= v < float("inf")):
            raise ValueError(f"fit weights: {k} must be a finite number >= 0, got {v!r}")
    if not any(out.values()):
        raise ValueError("fit weights: the depth and image weights are both 0 (nothing to fit)")
    return out


@dataclass
class Boot:
    """Bootstrap resamples: frame positions (B, F) of the target and of the source frames, and
    the target resamples' summaries."""

    target_idx: np.ndarray
    source_idx: np.ndarray
    target: list


def make_boot(target: FitStats, n_source: int, cfg: GapConfig, n: int, seed: int) -> Boot:
    rng = make_rng(int(seed), "fit-bootstrap")
    t_idx = rng.integers(0, target.frames, (n, target.frames))
    s_idx = rng.integers(0, n_source, (n, n_source))
    return Boot(t_idx, s_idx, [summary(take_frames(target, i), cfg) for i in t_idx])


def present(target: Summary) -> tuple[str, ...]:
    """The statistics the target has data for (the others cannot be matched and are left out)."""
    out = []
    for k in STATISTICS:
        if k in target.curves:
            ok = bool(np.isfinite(target.curves[k]).any())
        elif k in target.scalars:
            ok = target.scalars[k] is not None
        else:
            ok = len(target.images[k[6:]]) > 0
        if ok:
            out.append(k)
    return tuple(out)


def _rms(values) -> float:
    v = np.array([x for x in values if x is not None], np.float64)
    return float(np.sqrt((v**2).mean())) if len(v) else 0.0


def spreads(boot: Boot, target: Summary, source: FitStats, cfg: GapConfig) -> dict[str, float]:
    """Per statistic, the distance frame sampling alone gives (module docstring), in its unit."""
    dt = [summary_distances(tb, target) for tb in boot.target]
    full = summary(source, cfg)
    ds = [summary_distances(summary(take_frames(source, i), cfg), full) for i in boot.source_idx]
    return {k: max(float(np.hypot(_rms(d[k] for d in dt), _rms(d[k] for d in ds))), STATISTICS[k][1])
            for k in STATISTICS}


@dataclass
class Weighing:
    """What the objective needs: the statistics in play, their spreads, the group weights, and
    the scene's own distances (for the missing-statistic penalty)."""

    keys: tuple[str, ...]
    scale: dict
    weights: dict
    before: dict

    def terms(self, d: dict) -> dict[str, float]:
        """Per statistic in play: distance / spread (a missing one: the penalty)."""
        out = {}
        for k in self.keys:
            if d[k] is None:
                b = self.before[k]
                out[k] = MISSING_PENALTY * max(1.0, 0.0 if b is None else b / self.scale[k])
            else:
                out[k] = d[k] / self.scale[k]
        return out

    def groups(self, d: dict) -> dict[str, float]:
        """Per group (depth, image): the mean term (0 when the target has none of the group)."""
        t = self.terms(d)
        return {g: float(np.mean([t[k] for k in ks if k in t])) if any(k in t for k in ks) else 0.0
                for g, ks in GROUPS.items()}

    def objective(self, d: dict) -> float:
        return float(sum(self.weights[g] * v for g, v in self.groups(d).items()))

    def excess(self, d: dict) -> float:
        """Spreads beyond the first by which ``d`` is farther from the target than the scene as
        given, summed over the statistics in play (one it leaves without data: the missing
        penalty); 0 for distances that worsen nothing by :func:`worsened`'s screen."""
        out = 0.0
        for k in self.keys:
            b = self.before[k]
            if b is None:
                continue
            out += MISSING_PENALTY if d[k] is None else max(0.0, (d[k] - b) / self.scale[k] - 1.0)
        return float(out)

    def search_objective(self, d: dict) -> float:
        """What the search minimises: the objective plus the worsening barrier (module docstring)."""
        return self.objective(d) + WORSENING_WEIGHT * self.excess(d)


def resampled_distances(stats: FitStats, boot: Boot, cfg: GapConfig) -> list[dict]:
    """A candidate's distances to the target over the resamples (paired: the same draws for all)."""
    return [summary_distances(summary(take_frames(stats, s), cfg), t) for s, t in zip(boot.source_idx, boot.target)]


def interval(values, point: float | None) -> list[float] | None:
    """The :data:`CONFIDENCE` percentile interval of the resampled ``values``, shifted by the
    bootstrap's bias (their median minus ``point``) and floored at 0: a distance between two
    resampled sets reads larger than between the sets themselves, so the raw percentiles would
    often not hold the measured distance at all."""
    v = np.array([x for x in values if x is not None], np.float64)
    if not len(v) or point is None:
        return None
    a = 100 * (1 - CONFIDENCE) / 2
    lo, mid, hi = np.percentile(v, [a, 50, 100 - a]) - (np.median(v) - point)
    return [float(max(lo, 0.0)), float(max(hi, 0.0))]


@dataclass
class Uncertain:
    """A candidate's distances with their intervals, and its objective with its interval."""

    distances: dict
    intervals: dict
    objective: float
    objective_interval: list


def assess(stats: FitStats, d: dict, boot: Boot, w: Weighing, cfg: GapConfig) -> Uncertain:
    rd = resampled_distances(stats, boot, cfg)
    obj = w.objective(d)
    return Uncertain(d, {k: interval((r[k] for r in rd), d[k]) for k in STATISTICS}, obj,
                     interval((w.objective(r) for r in rd), obj))


def worsened(after: dict, before: Uncertain, keys: tuple[str, ...], scale: dict,
             intervals: dict | None = None) -> list[str]:
    """The statistics (of ``keys``) that distances ``after`` make worse than the scene as given
    beyond their uncertainty: the increase exceeds the statistic's spread (``scale``, the
    distance frame sampling alone gives) and, given the candidate's ``intervals``, the whole
    interval of its distance lies above the scene's distance. A statistic the candidate leaves
    without data counts as worse. Without ``intervals`` only the first test runs (a screen: what
    passes it worsens nothing)."""
    out = []
    for k in keys:
        b, a = before.distances[k], after[k]
        if b is None:
            continue
        if a is not None and a - b <= scale[k]:
            continue
        if a is not None and intervals is not None and intervals.get(k) is not None and intervals[k][0] <= b:
            continue
        out.append(k)
    return out


def poor_statistics(d: dict, w: Weighing) -> dict[str, float]:
    """Depth statistics still more than :data:`POOR_SPREADS` spreads from the target: {name: spreads}."""
    t = w.terms(d)
    return {k: round(v, 2) for k, v in t.items() if k in GROUPS["depth"] and v > POOR_SPREADS}
