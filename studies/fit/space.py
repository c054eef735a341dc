"""The searched parameters: depth-sensor models of :mod:`augment.depth` and the scene's
``harmonize`` block, mapped to and from the unit cube the optimiser works in.

Structured light (:func:`augment.depth.structured_light`, then :func:`augment.depth.edge_dropout`):
baseline (which sets the projector shadow's width and, times the focal length, the disparity
scale; the focal length is the camera's: f and b enter the depth only through f b, so fitting
both would be degenerate), disparity quantisation step, a factor on Nguyen et al.'s axial
noise, lateral noise, and the edge-dropout probability and width. Time of flight
(:func:`augment.depth.tof`): lateral noise, radial noise base and slope, flying-pixel
probability and threshold. Harmonize: colour-gain jitter and the upper end of the blur range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datagen.config import SceneConfig, scene_from_dict, scene_to_dict


@dataclass(frozen=True)
class Param:
    """One searched value: block ("depth", "edge", "harmonize"), key, bounds, log scale, integer."""

    name: str
    block: str
    key: str
    lo: float
    hi: float
    log: bool = False
    integer: bool = False

    def from_unit(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        v = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo))) if self.log else \
            self.lo + u * (self.hi - self.lo)
        v = min(max(v, self.lo), self.hi)  # exp(log(lo)) may land a rounding error below lo
        return float(round(v)) if self.integer else float(v)

    def to_unit(self, v: float) -> float:
        v = min(max(float(v), self.lo), self.hi)
        u = (math.log(v) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo)) if self.log else \
            (v - self.lo) / (self.hi - self.lo)
        return float(u)


SPACES: dict[str, tuple[Param, ...]] = {
    "structured_light": (
        Param("baseline_m", "depth", "baseline_m", 0.03, 0.2, log=True),
        Param("disparity_step_px", "depth", "disparity_step_px", 1 / 32, 1 / 2, log=True),
        Param("noise_scale", "depth", "noise_scale", 0.25, 4.0, log=True),
        Param("shift_sigma_px", "depth", "shift_sigma_px", 0.0, 1.5),
        Param("edge_dropout_p", "edge", "p", 0.0, 1.0),
        Param("edge_dropout_width_px", "edge", "width_px", 1, 3, integer=True),
    ),
    "tof": (
        Param("shift_sigma_px", "depth", "shift_sigma_px", 0.0, 1.0),
        Param("noise_base_m", "depth", "noise_base_m", 0.0, 0.005),
        Param("noise_per_m", "depth", "noise_per_m", 0.0, 0.01),
        Param("flying_p", "depth", "flying_p", 0.0, 1.0),
        Param("flying_threshold_m", "depth", "flying_threshold_m", 0.005, 0.1, log=True),
    ),
}
HARMONIZE = (
    Param("color_jitter", "harmonize", "color_jitter", 0.0, 0.3),
    Param("blur_sigma_max_px", "harmonize", "blur_sigma_px", 0.0, 2.5),
)
MODELS = tuple(SPACES)  # augment.depth.CAMERA_MODELS, each with its space (tested)
# where the sensor applies: the whole frame (output.depth_sensor_on_background, built-in
# backgrounds) or the objects only (and a 2 px band; the background keeps its own depth)
SCOPES = ("frame", "objects")
AUTO = "auto"  # every model of MODELS, the best kept (studies.fit.select)


def space(model: str, harmonize: bool = True, only: list[str] | None = None) -> tuple[Param, ...]:
    """The parameters searched for ``model`` (with the harmonize ones unless ``harmonize`` is
    False), restricted to the names in ``only`` when given."""
    if model not in SPACES:
        raise ValueError(f"unknown sensor model {model!r}; expected one of {list(SPACES)}")
    ps = SPACES[model] + (HARMONIZE if harmonize else ())
    if only:
        bad = sorted(set(only) - {p.name for p in ps})
        if bad:
            raise ValueError(f"unknown fit parameter(s) {bad}; allowed for {model}: {[p.name for p in ps]}")
        ps = tuple(p for p in ps if p.name in only)
    return ps


def scene_values(cfg: SceneConfig, model: str) -> dict[str, float]:
    """The scene's current values of every parameter of ``model``'s space (model defaults where
    its depth_sensor block does not set them; edge dropout off when it has none)."""
    from augment.depth import model_params

    depth = dict(model_params(model))
    edge = {"p": 0.0, "width_px": 1}
    for step in cfg.output.depth_sensor:
        if step.get("model") == model:
            depth.update(step.get("params", {}))
        elif step.get("model") == "edge_dropout":
            edge.update(step.get("params", {}))
            edge["p"] = float(step.get("params", {}).get("p", 0.8)) * float(step.get("p", 0.5))
    hz = {"color_jitter": cfg.harmonize.color_jitter, "blur_sigma_px": cfg.harmonize.blur_sigma_px[1]}
    blocks = {"depth": depth, "edge": edge, "harmonize": hz}
    return {p.name: float(blocks[p.block][p.key]) for p in SPACES[model] + HARMONIZE}


def fitted_scene(cfg: SceneConfig, model: str, values: dict[str, float], *, on_background: bool) -> SceneConfig:
    """``cfg`` with ``output.depth_sensor`` replaced by ``model`` (and edge dropout) at ``values``
    and ``harmonize`` updated; ``on_background`` sets ``output.depth_sensor_on_background``."""
    base = scene_values(cfg, model)
    v = {**base, **values}
    depth = {}  # the scene's own settings of this model (e.g. window) stay
    for step in cfg.output.depth_sensor:
        if step.get("model") == model:
            depth.update(step.get("params", {}))
    depth.update({p.key: v[p.name] for p in SPACES[model] if p.block == "depth"})
    block = [{"name": "depth", "model": model, "p": 1.0, "params": depth}]
    if model == "structured_light" and v["edge_dropout_p"] > 0:
        block.append({"name": "depth", "model": "edge_dropout", "p": 1.0,
                      "params": {"p": v["edge_dropout_p"], "width_px": int(v["edge_dropout_width_px"])}})
    data = scene_to_dict(cfg)
    lo = min(cfg.harmonize.blur_sigma_px[0], v["blur_sigma_max_px"])
    data["harmonize"] = {**data["harmonize"], "color_jitter": v["color_jitter"],
                         "blur_sigma_px": [lo, v["blur_sigma_max_px"]]}
    data["output"] = {**data["output"], "depth_sensor": block, "depth_sensor_on_background": bool(on_background)}
    return scene_from_dict(data, "fitted scene")


def values_from_unit(params: tuple[Param, ...], u: np.ndarray) -> dict[str, float]:
    return {p.name: p.from_unit(x) for p, x in zip(params, u)}
