"""Choosing the target's sensor: every camera model of :mod:`augment.depth` (``--model auto``)
times every place the scene can apply it (``--scope auto``: the whole frame, or the objects
only), each searched by :func:`studies.fit.search.fit` against one :class:`~studies.fit.search.Baseline`,
so that their objectives compare.

The kept candidate has the lowest objective, except that a candidate which worsens a statistic
beyond its interval (:func:`studies.fit.uncertainty.worsened`) gives way to one that worsens
nothing when that one's objective lies within the best's objective interval; when no candidate
beats the scene as given, the scene is kept.
"""
from __future__ import annotations

from dataclasses import dataclass

from datagen.config import SceneConfig
from studies.fit.measures import FitStats
from studies.fit.search import Baseline, CachedFrame, FitResult, baseline, fit
from studies.fit.space import AUTO, MODELS, SCOPES, space
from studies.fit.uncertainty import poor_statistics
from studies.gap.measure import GapConfig


@dataclass
class Selection:
    """All candidates, the kept one (None: the scene as given) and why."""

    base: Baseline
    candidates: list[FitResult]
    chosen: int | None
    reason: str
    poor: dict  # depth statistics the kept scene leaves far (in spreads) from the target

    @property
    def result(self) -> FitResult | None:
        return None if self.chosen is None else self.candidates[self.chosen]


def plan(model: str, scope: str, cfg: SceneConfig, harmonize: bool = True,
         only: list[str] | None = None) -> list[tuple[str, str, list[str] | None]]:
    """The (model, scope, parameters) candidates; ValueError naming the option when none fits."""
    if model != AUTO and model not in MODELS:
        raise ValueError(f"unknown sensor model {model!r}; expected {AUTO!r} or one of {list(MODELS)}")
    if scope not in (AUTO, *SCOPES):
        raise ValueError(f"unknown sensor scope {scope!r}; expected {AUTO!r} or one of {list(SCOPES)}")
    builtin = cfg.backgrounds.source == "builtin"
    if scope == "frame" and not builtin:
        raise ValueError("--scope frame needs a scene with backgrounds.source 'builtin' (a folder background's "
                         "depth is a real sensor's already); use --scope objects")
    scopes = SCOPES if scope == AUTO and builtin else ("objects",) if scope == AUTO else (scope,)
    models = MODELS if model == AUTO else (model,)
    if only:
        known = {p.name for m in models for p in space(m, harmonize)}
        bad = sorted(set(only) - known)
        if bad:
            raise ValueError(f"unknown fit parameter(s) {bad}; allowed: {sorted(known)}")
    out = []
    for m in models:
        names = None if not only else [n for n in only if n in {p.name for p in space(m, harmonize)}]
        if names == []:
            continue  # none of --params belongs to this model
        out.extend((m, s, names) for s in scopes)
    return out


def select(target: FitStats, cfg: SceneConfig, cache: list[CachedFrame], *, model: str = AUTO, scope: str = AUTO,
           seed: int = 0, budget: int = 60, harmonize: bool = True, only: list[str] | None = None,
           gap_cfg: GapConfig | None = None, bootstrap: int = 100, weights: dict | None = None,
           log=None) -> Selection:
    """Fit every candidate of :func:`plan` (``budget`` evaluations each) and keep one (module docstring)."""
    gap_cfg = gap_cfg or GapConfig()
    todo = plan(model, scope, cfg, harmonize, only)
    base = baseline(target, cfg, cache, gap_cfg, seed=seed, bootstrap=bootstrap, weights=weights)
    results = [fit(target, cfg, cache, model=m, seed=seed, budget=budget, harmonize=harmonize, only=names,
                   on_background=sc == "frame", gap_cfg=gap_cfg, log=log, base=base) for m, sc, names in todo]
    order = sorted(range(len(results)), key=lambda i: (results[i].uncertain.objective, i))
    chosen = order[0]
    best = results[chosen]
    reason = "lowest objective"
    if best.worsened:
        iv = best.uncertain.objective_interval
        tol = (iv[1] - iv[0]) / 2 if iv else 0.0
        clean = [i for i in order if not results[i].worsened and results[i].improved
                 and results[i].uncertain.objective <= best.uncertain.objective + tol]
        if clean:
            chosen = clean[0]
            reason = (f"worsens no statistic, objective within the interval of the lowest "
                      f"({results[order[0]].model}, {results[order[0]].scope}, which worsens "
                      f"{', '.join(best.worsened)})")
    if not results[chosen].improved:
        chosen, reason = None, "no candidate matched the target better than the scene as given"
    after = base.before.distances if chosen is None else results[chosen].after
    return Selection(base, results, chosen, reason, poor_statistics(after, base.weighing))
