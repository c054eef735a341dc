"""The depth-sensor models by name (:data:`DEPTH_MODELS`), their parameters, and
:func:`apply_depth_model`, which calls one by name with validated parameters."""
from __future__ import annotations

import inspect
from typing import Callable

import numpy as np

from augment.depth.dropout import edge_dropout, random_dropout
from augment.depth.noise import gaussian_noise, multiplicative_noise, quantize
from augment.depth.structured import projector_shadow, structured_light
from augment.depth.time_of_flight import tof

DEPTH_MODELS: dict[str, Callable[..., np.ndarray]] = {
    "gaussian": gaussian_noise,
    "multiplicative": multiplicative_noise,
    "quantize": quantize,
    "dropout": random_dropout,
    "structured_light": structured_light,
    "tof": tof,
    "edge_dropout": edge_dropout,
    "projector_shadow": projector_shadow,
}

# The models that are a whole camera (the others are effects to compose): what ``nocsforge fit
# --model auto`` tries on a target whose sensor is unknown.
CAMERA_MODELS: tuple[str, ...] = ("structured_light", "tof")

_POSITIONAL = ("depth_m", "K", "rng")


def model_params(name: str) -> dict[str, object]:
    """The tunable parameters of a model and their defaults."""
    fn = _lookup(name)
    return {
        p.name: p.default for p in inspect.signature(fn).parameters.values() if p.name not in _POSITIONAL
    }


def _lookup(name: str) -> Callable[..., np.ndarray]:
    try:
        return DEPTH_MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown depth model {name!r}; expected one of {sorted(DEPTH_MODELS)}") from None


def apply_depth_model(
    name: str, depth_m: np.ndarray, K: np.ndarray, rng: np.random.Generator, **params
) -> np.ndarray:
    """Apply the model ``name`` of :data:`DEPTH_MODELS` with ``params``; K and rng are passed
    to the models that take them. Unknown names or parameters raise ValueError listing the
    allowed ones."""
    fn = _lookup(name)
    allowed = model_params(name)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"depth model {name!r}: unknown parameter(s) {unknown}; allowed: {sorted(allowed)}")
    takes = inspect.signature(fn).parameters
    args = {"K": K} if "K" in takes else {}
    if "rng" in takes:
        args["rng"] = rng
    return fn(depth_m, **args, **params)
