"""Image statistics shared by generation (harmonisation) and the domain-gap report."""
from __future__ import annotations

import cv2
import numpy as np


def image_noise_sigma(rgb: np.ndarray) -> float:
    """Std of the per-channel image noise (grey levels, mean over channels) of an (H, W, 3)
    image by Immerkaer's fast estimator (CVIU 1996): the mean absolute response to a
    Laplacian-difference kernel that cancels smooth image structure. Hand-written: OpenCV and
    SciPy have none."""
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    resp = np.abs(cv2.filter2D(rgb.astype(np.float32), -1, kernel)[1:-1, 1:-1])
    return float(np.sqrt(np.pi / 2.0) * resp.mean() / 6.0)
