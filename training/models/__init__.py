"""Pose/size estimators: the registry and its contract (:mod:`training.models.registry`), the
shared interface (:mod:`~training.models.base`) and layers (:mod:`~training.models.layers`),
one module per estimator (:mod:`~training.models.baseline`), the trivial predictor
(:mod:`~training.models.trivial`) and the scale-blind oracle (:mod:`~training.models.oracle`)."""
from training.models.base import N_CLASSES, PoseModel, default_mean_sizes, symmetric_mask
from training.models.baseline import BaselineConfig, BaselineModel
from training.models.layers import (SetAbstraction, farthest_point_sample, gather_points, mlp, rotation_from_6d,
                                    symmetric_nocs_distance)
from training.models.oracle import ScaleBlindOracle
from training.models.registry import MODELS, build_model
from training.models.trivial import TrivialPredictor, category_means

__all__ = ["N_CLASSES", "PoseModel", "default_mean_sizes", "symmetric_mask", "BaselineConfig", "BaselineModel",
           "SetAbstraction", "farthest_point_sample", "gather_points", "mlp", "rotation_from_6d",
           "symmetric_nocs_distance", "MODELS", "build_model", "TrivialPredictor", "category_means",
           "ScaleBlindOracle"]
