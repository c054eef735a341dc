"""Depth-sensor models: turn clean (rendered) depth into sensor-like depth.

Every model is a pure function ``(depth_m, [K,] [rng,] **params) -> depth_m`` on one
``(H, W)`` depth image in metres along the optical axis (z of the OpenCV camera frame),
0 = no measurement. Outputs keep the input's shape and floating dtype. No model turns an
invalid (0) pixel valid: flying pixels are mixes of two *measured* surfaces, so they appear
only on pixels that had depth. Randomness comes only from the ``rng`` argument. Numpy and
OpenCV only (no torch).

Models, one module per sensor effect:
- generic (:mod:`~augment.depth.noise`, :mod:`~augment.depth.dropout`): :func:`gaussian_noise`,
  :func:`multiplicative_noise`, :func:`quantize`, :func:`random_dropout`, :func:`edge_dropout`;
- :func:`structured_light` (Kinect v1 class, :mod:`~augment.depth.structured`): the simkinect
  pipeline of Handa et al., "Understanding Real World Indoor Scenes With Synthetic Data"
  (CVPR 2016), with the axial noise model of Nguyen, Izadi and Lovell, "Modeling Kinect Sensor
  Noise for Improved 3D Reconstruction and Tracking" (3DIMPVT 2012), and :func:`projector_shadow`;
- :func:`tof` (Kinect Azure class, :mod:`~augment.depth.time_of_flight`), after BlenderProc's
  ``add_kinect_azure_noise`` (Denninger et al., 2019/2023) and the noise figures of Tölgyessy
  et al. (Sensors 2021).

:data:`DEPTH_MODELS` names them (:data:`CAMERA_MODELS` those that are a whole camera); :func:`apply_depth_model` calls one by name with validated
parameters (:mod:`~augment.depth.registry`). :func:`normals_from_depth` estimates camera-frame
normals (:mod:`~augment.depth.normals`).
"""
from __future__ import annotations

from augment.depth.dropout import edge_dropout, random_dropout
from augment.depth.noise import gaussian_noise, multiplicative_noise, quantize
from augment.depth.normals import normals_from_depth
from augment.depth.registry import CAMERA_MODELS, DEPTH_MODELS, apply_depth_model, model_params
from augment.depth.structured import nguyen_axial_sigma_m, projector_shadow, structured_light
from augment.depth.time_of_flight import tof

__all__ = [
    "CAMERA_MODELS", "DEPTH_MODELS", "apply_depth_model", "model_params",
    "gaussian_noise", "multiplicative_noise", "quantize", "random_dropout", "edge_dropout",
    "structured_light", "projector_shadow", "nguyen_axial_sigma_m", "normals_from_depth", "tof",
]
