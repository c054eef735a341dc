"""Fitting a scene's depth sensor and harmonisation to a target's statistics.

Frames of the scene are made once, with clean depth, by the generator's own frame loop
(:func:`render_frames`, :func:`datagen.worker.make_frame`); each candidate composes them again
with its ``output.depth_sensor`` and ``harmonize`` blocks (:func:`datagen.compose.compose`,
the generator's own composition, so a candidate's frames are byte for byte those ``nocsforge
generate`` writes with its scene and seed) and is scored by the distances of
:mod:`studies.fit.measures` to the target, weighed by how well the target pins each down
(:mod:`studies.fit.uncertainty`). The search minimises that objective plus a barrier on every
statistic it moves away from the target beyond its spread
(:meth:`~studies.fit.uncertainty.Weighing.search_objective`); a candidate whose best point still
worsens a statistic beyond its interval gives way to its best point that worsens none.

Optimiser: SciPy's ``differential_evolution`` (Storn & Price, J. Global Optim. 1997) on the
unit cube of :mod:`studies.fit.space`, seeded, with a Latin-hypercube initial population (the
scene's own values as its first member) and ``maxiter`` set so that population x (maxiter + 1)
evaluations stay within two thirds of the budget; the rest refines the best point with SciPy's
bounded Nelder-Mead (deterministic, derivative-free; DE alone lands near, not on, the optimum
within a small budget), and its last ``dim`` evaluations snap each parameter of the best point
back to the scene's value, kept when that scores better. Why DE: the objective is piecewise
constant in the quantisation step and the dot-window test and noisy in the rest, which stalls
simplex and gradient methods; DE needs only function values, handles bounds natively, and is
deterministic for a seed. Every candidate sees the same frames and the same sensor noise (the
generator seeds noise per frame), so candidates differ only by their parameters.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import differential_evolution, minimize
from scipy.stats import qmc

from datagen.compose import Frame, compose, depth_sensor_pipeline
from datagen.config import SceneConfig, scene_from_dict, scene_to_dict
from datagen.generate import plan_frames
from datagen.worker import make_frame
from nocsforge_core.skips import Skipped
from studies.fit.measures import FitStats, measure_frame, summary, summary_distances
from studies.fit.space import Param, fitted_scene, scene_values, space, values_from_unit
from studies.fit.uncertainty import (Boot, Uncertain, Weighing, assess, check_weights, make_boot, present, spreads,
                                     worsened)
from studies.gap.measure import GapConfig



@dataclass
class CachedFrame:
    """What composing a frame needs: its background, the objects' render, the sampled spec
    and the background's image noise."""

    background: object
    render: object
    spec: object
    noise_sigma: float


def clean_scene(cfg: SceneConfig) -> SceneConfig:
    data = scene_to_dict(cfg)
    data["output"] = {**data["output"], "depth_sensor": [], "depth_sensor_on_background": False}
    return scene_from_dict(data, "clean scene")


def render_frames(cfg: SceneConfig, frames: int, seed: int, cache_dir=None, progress: bool = False) -> list[CachedFrame]:
    """Make the first ``frames`` frames that ``nocsforge generate --scene cfg --frames frames
    --seed seed`` makes, with clean depth (:func:`datagen.worker.make_frame`: the same splits,
    attempts and skips), keeping what composition needs."""
    from datagen.assets.library import AssetLibrary
    from datagen.render import Renderer

    cfg = clean_scene(cfg)
    assets = AssetLibrary(cfg, cache_dir=cache_dir)
    renderer = Renderer(cfg.camera.width, cfg.camera.height)
    tasks = plan_frames(cfg, frames).frames()
    if progress:
        from tqdm import tqdm

        tasks = tqdm(tasks, desc="fit: rendering source frames", unit="frame")
    out: list[CachedFrame] = []
    try:
        for split, index in tasks:
            try:
                made = make_frame(cfg, seed, split, index, assets, renderer)
            except Skipped:  # counted as skipped by generate: not one of its frames
                continue
            spec = made.frame.spec
            out.append(CachedFrame(made.background, made.render, spec, assets.noise_sigma(spec.background_id)))
    finally:
        renderer.close()
    if not out:
        raise ValueError("fit: no frame of the scene could be made (see `nocsforge generate` for the skip reasons)")
    return out


def compose_one(item: CachedFrame, cfg: SceneConfig, depth_sensor=None) -> Frame:
    """``item`` composed with ``cfg``; ``depth_sensor``: ``cfg``'s built
    :func:`~datagen.compose.depth_sensor_pipeline` when the caller keeps it."""
    hc = cfg.harmonize
    sigma = item.noise_sigma if hc.enabled and hc.match_noise else None
    return compose(item.background, item.render, item.spec, cfg, noise_sigma=sigma, depth_sensor=depth_sensor)


def measure_frames(cache: list[CachedFrame], cfg: SceneConfig, gap_cfg: GapConfig) -> FitStats:
    """The statistics of the cached frames composed with ``cfg``."""
    s = FitStats()
    sensor = depth_sensor_pipeline(cfg)  # once per candidate, not per frame
    for item in cache:
        f = compose_one(item, cfg, sensor)
        measure_frame(f.depth_mm.astype(np.float32) / 1000.0, f.rgb, f.K, gap_cfg, s)
    return s.finish()


@dataclass
class Baseline:
    """What every candidate is compared with: the target, the scene as given, the bootstrap
    resamples and the objective's weighing (:mod:`studies.fit.uncertainty`)."""

    target: FitStats
    target_summary: object  # studies.fit.measures.Summary
    stats_before: FitStats
    boot: Boot
    weighing: Weighing
    before: Uncertain


def baseline(target: FitStats, cfg: SceneConfig, cache: list[CachedFrame], gap_cfg: GapConfig, *, seed: int = 0,
             bootstrap: int = 100, weights: dict | None = None) -> Baseline:
    """Measure the scene as given and draw the bootstrap resamples (``bootstrap`` of them)."""
    weights = check_weights(weights)
    stats_before = measure_frames(cache, cfg, gap_cfg)
    boot = make_boot(target, len(cache), gap_cfg, bootstrap, seed)
    ts = summary(target, gap_cfg)
    before_d = summary_distances(summary(stats_before, gap_cfg), ts)
    w = Weighing(present(ts), spreads(boot, ts, stats_before, gap_cfg), weights, before_d)
    return Baseline(target, ts, stats_before, boot, w, assess(stats_before, before_d, boot, w, gap_cfg))


@dataclass
class FitResult:
    """One candidate (a sensor model and where it applies) after its search."""

    model: str
    params: tuple[Param, ...]
    start: dict
    fitted: dict
    scene: SceneConfig
    before: dict
    after: dict
    stats_before: FitStats
    stats_after: FitStats
    trace: list = field(default_factory=list)
    evaluations: int = 0
    seconds: dict = field(default_factory=dict)
    improved: bool = True  # False: no candidate beat the scene as given, which is kept
    scope: str = "frame"  # "frame": the sensor on the whole frame; "objects": on the objects only
    uncertain: Uncertain | None = None  # the fitted distances with intervals, the objective
    worsened: list = field(default_factory=list)  # statistics made worse beyond their interval
    best_objective: float | None = None  # the search's best, when a point that worsens nothing was kept instead


def fit(target: FitStats, cfg: SceneConfig, cache: list[CachedFrame], *, model: str = "structured_light",
        seed: int = 0, budget: int = 60, harmonize: bool = True, only: list[str] | None = None,
        on_background: bool | None = None, gap_cfg: GapConfig | None = None, log=None,
        base: Baseline | None = None, fixed: dict | None = None, on_evaluation=None) -> FitResult:
    """Search ``model``'s (and harmonize's) parameters so that ``cache`` composed with them
    matches ``target``. ``on_background``: run the sensor on the background depth too (default:
    when the backgrounds are built-in). ``budget``: at most this many candidate evaluations.
    ``base``: :func:`baseline` when the caller fits several candidates against one; ``fixed``:
    values held for parameters not searched (e.g. the depth ones while harmonize is searched).
    ``on_evaluation(n, best)``: called after each evaluation (n so far, the best objective)."""
    fixed = dict(fixed or {})
    gap_cfg = gap_cfg or GapConfig()
    if on_background is None:
        on_background = cfg.backgrounds.source == "builtin"
    params = space(model, harmonize, only)
    if not params:
        raise ValueError("fit: no parameter to search")
    t0 = time.perf_counter()
    base = base or baseline(target, cfg, cache, gap_cfg, seed=seed)
    w = base.weighing
    ts = base.target_summary
    start = scene_values(cfg, model)
    trace: list[dict] = []
    trace_d: list[dict] = []

    def f(u: np.ndarray) -> float:
        values = values_from_unit(params, u)
        cand = fitted_scene(cfg, model, {**fixed, **values}, on_background=on_background)
        d = summary_distances(summary(measure_frames(cache, cand, gap_cfg), gap_cfg), ts)
        obj, searched = w.objective(d), w.search_objective(d)
        trace.append({"evaluation": len(trace), "params": values, "objective": obj, "searched": searched})
        trace_d.append(d)
        if on_evaluation is not None:  # the command's progress bar
            on_evaluation(len(trace), min(t["objective"] for t in trace))
        if log is not None and len(trace) % 10 == 0:
            log(f"fit: {model}/{on_background and 'frame' or 'objects'}: {len(trace)} evaluations, "
                f"best objective {min(t['objective'] for t in trace):.3f}")
        return searched

    dim = len(params)
    # the last third refines the best point locally, when it affords Nelder-Mead's first simplex
    global_budget = budget - budget // 3 if budget // 3 > dim + 1 else budget
    pop = int(max(5, min(4 * dim, global_budget // 3)))
    maxiter = max(global_budget // pop - 1, 0)
    start_u = [p.to_unit(fixed.get(p.name, start[p.name])) for p in params]  # the scene's own values
    init = qmc.LatinHypercube(d=dim, seed=np.random.default_rng(seed)).random(pop)
    init[0] = start_u
    t1 = time.perf_counter()
    differential_evolution(f, [(0.0, 1.0)] * dim, maxiter=maxiter, popsize=pop, init=init, seed=seed,
                           polish=False, tol=0.0, atol=0.0, updating="immediate", workers=1)

    def best_unit() -> list[float]:
        return [p.to_unit(v) for p, v in zip(params, min(trace, key=lambda t: t["searched"])["params"].values())]

    snap = dim if budget - len(trace) > 2 * dim + 1 else 0  # evaluations kept for the snap back, below
    rest = budget - len(trace) - snap
    if rest > dim + 1:
        minimize(f, best_unit(), method="Nelder-Mead", bounds=[(0.0, 1.0)] * dim,
                 options={"maxfev": rest, "xatol": 1e-4, "fatol": 1e-6})
    # Snap back: each parameter of the best point in turn returns to the scene's value, kept
    # when that lowers the searched objective. An effect the target does not have (edge dropout
    # on a sensor without it) is rarely met exactly by the search, whose random start draws it
    # on; left on, it worsens a statistic the rest of the point matches (#31 benchmark: a
    # structured-light target fitted to its step / baseline within 1 %, but with 10 % edge dropout).
    for i in range(snap):
        u = best_unit()
        if abs(u[i] - start_u[i]) > 1e-9:
            u[i] = start_u[i]
            f(np.asarray(u))
    t2 = time.perf_counter()
    order = sorted(range(len(trace)), key=lambda i: (trace[i]["searched"], i))
    best = order[0]
    scope = "frame" if on_background else "objects"
    scene = fitted_scene(cfg, model, {**fixed, **trace[best]["params"]}, on_background=on_background)
    stats_after = measure_frames(cache, scene, gap_cfg)
    unc = assess(stats_after, trace_d[best], base.boot, w, gap_cfg)
    bad = worsened(trace_d[best], base.before, w.keys, w.scale, unc.intervals)
    best_obj = None
    if bad:  # its best point that passes the screen (so worsens nothing) and beats the scene
        clean = [i for i in order[1:] if not worsened(trace_d[i], base.before, w.keys, w.scale)
                 and trace[i]["objective"] < base.before.objective]
        if clean:
            i = clean[0]
            alt_scene = fitted_scene(cfg, model, {**fixed, **trace[i]["params"]}, on_background=on_background)
            alt_stats = measure_frames(cache, alt_scene, gap_cfg)
            alt = assess(alt_stats, trace_d[i], base.boot, w, gap_cfg)
            best_obj, best, scene, stats_after, unc, bad = trace[best]["objective"], i, alt_scene, alt_stats, alt, []
    fitted = {**start, **fixed, **trace[best]["params"]}
    improved = trace[best]["objective"] < base.before.objective
    return FitResult(model, params, start, fitted, scene, base.before.distances, trace_d[best], base.stats_before,
                     stats_after, trace, len(trace), {"measure_before": t1 - t0, "search": t2 - t1,
                                                      "measure_after": time.perf_counter() - t2}, improved,
                     scope, unc, bad, best_obj)
