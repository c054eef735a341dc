"""Choosing the target's sensor: every camera model of :mod:`augment.depth` (``--model auto``)
times every place the scene can apply it (``--scope auto``: the whole frame, or the objects
only), each searched by :func:`studies.fit.search.fit` against one :class:`~studies.fit.search.Baseline`,
so that their objectives compare. The candidates search the sensor's parameters only; the
``harmonize`` block (which changes colour, never depth) is searched once, for the kept
candidate, with its sensor held (a second ``--budget``).

The kept candidate has the lowest objective of those that beat the scene as given and worsen
no statistic beyond its uncertainty (:func:`studies.fit.uncertainty.worsened`): a fit is never
worse than the scene as given on any statistic by more than its uncertainty (#31). A candidate
passed over for that is named in the reason (and the report's first lines); when no candidate
qualifies, the scene is kept.
"""
from __future__ import annotations

from dataclasses import dataclass

from datagen.config import SceneConfig
from studies.fit.measures import FitStats
from studies.fit.search import Baseline, CachedFrame, FitResult, baseline, fit
from studies.fit.space import AUTO, HARMONIZE, MODELS, SCOPES, scene_values, space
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
           log=None, on_evaluation=None) -> Selection:
    """Fit every candidate of :func:`plan` (``budget`` evaluations each) and keep one (module docstring).
    ``on_evaluation(n, best)``: after each evaluation of any candidate's search (a progress bar)."""
    gap_cfg = gap_cfg or GapConfig()
    todo = plan(model, scope, cfg, harmonize, only)
    base = baseline(target, cfg, cache, gap_cfg, seed=seed, bootstrap=bootstrap, weights=weights)
    hz_names = [p.name for p in HARMONIZE if not only or p.name in only] if harmonize else []
    results = []
    for m, sc, names in todo:  # stage 1: the sensor (harmonize changes no depth: searched once, below)
        depth_names = [p.name for p in space(m, False, names)]
        if depth_names:
            results.append(fit(target, cfg, cache, model=m, seed=seed, budget=budget, harmonize=False,
                               only=depth_names, on_background=sc == "frame", gap_cfg=gap_cfg, log=log, base=base, on_evaluation=on_evaluation))
        else:  # only harmonize parameters asked for: the model at the scene's values
            results.append(fit(target, cfg, cache, model=m, seed=seed, budget=1, harmonize=True, only=hz_names[:1],
                               on_background=sc == "frame", gap_cfg=gap_cfg, log=log, base=base, on_evaluation=on_evaluation,
                               fixed=scene_values(cfg, m)))
    order = sorted(range(len(results)), key=lambda i: (results[i].uncertain.objective, i))
    eligible = [i for i in order if results[i].improved and not results[i].worsened]
    chosen = eligible[0] if eligible else order[0]
    if hz_names:  # stage 2: harmonize, for the kept sensor
        c = results[chosen]
        h = fit(target, cfg, cache, model=c.model, seed=seed, budget=budget, harmonize=True, only=hz_names,
                on_background=c.scope == "frame", gap_cfg=gap_cfg, log=log, base=base, on_evaluation=on_evaluation, fixed=c.fitted)
        if h.uncertain.objective < c.uncertain.objective and not h.worsened:
            h.params, h.trace = c.params + h.params, c.trace + h.trace
            h.evaluations, h.seconds = len(h.trace), {k: c.seconds[k] + h.seconds[k] for k in c.seconds}
            results[chosen] = h
    if not results[chosen].improved or results[chosen].worsened:
        chosen = None
    # candidates that beat the scene (and the kept one) but were passed over for a worsened statistic
    bar = base.before.objective if chosen is None else results[chosen].uncertain.objective
    passed = [results[i] for i in order if results[i].improved and results[i].worsened
              and results[i].uncertain.objective < bar]
    over = "; ".join(f"{r.model}, {r.scope} (objective {r.uncertain.objective:.3g}) worsens {', '.join(r.worsened)}"
                     for r in passed)
    if chosen is None:
        reason = (f"every candidate that matched the target better worsens a statistic beyond its uncertainty ({over})"
                  if passed else "no candidate matched the target better than the scene as given")
    else:
        reason = f"lowest objective of the candidates that worsen no statistic (passed over: {over})" if passed \
            else "lowest objective"
    after = base.before.distances if chosen is None else results[chosen].after
    return Selection(base, results, chosen, reason, poor_statistics(after, base.weighing))
