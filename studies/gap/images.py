"""Per-image statistics of the gap report: brightness, colour, saturation, sharpness
(variance of the Laplacian, Pech-Pacheco et al., ICPR 2000) and noise (Immerkaer's estimator)."""
from __future__ import annotations

import cv2
import numpy as np

from nocsforge_core.images import image_noise_sigma

IMAGE_KEYS = ("brightness", "red", "green", "blue", "saturation", "sharpness", "noise")


def image_statistics(rgb: np.ndarray) -> dict[str, float]:
    """Per image: brightness (mean grey, 0-255), mean red/green/blue (0-255), saturation (mean
    HSV S, 0-1), sharpness (variance of the Laplacian of grey), noise (Immerkaer sigma, grey levels)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    mean = rgb.reshape(-1, 3).mean(0)
    return {"brightness": float(grey.mean()), "red": float(mean[0]), "green": float(mean[1]),
            "blue": float(mean[2]), "saturation": float(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 1].mean() / 255.0),
            "sharpness": float(cv2.Laplacian(grey, cv2.CV_64F).var()), "noise": image_noise_sigma(rgb)}
