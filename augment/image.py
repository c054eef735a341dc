"""Colour augmentation of training's RGB crops: brightness, contrast, saturation and hue jitter.

- ``color_jitter`` (SPD, Tian et al., ECCV 2020, and the RGB-D estimators after it -- SGPA,
  DPDN, Query6DoF -- train with torchvision's ``ColorJitter(0.2, 0.2, 0.2, 0.05)`` on the
  crop): per sample, brightness ``x b``, contrast ``c x + (1 - c) mean(gray)``, saturation
  ``s x + (1 - s) gray`` with ``b, c, s ~ U(1 - range, 1 + range)``, then a hue shift of
  ``h ~ U(-hue, hue)`` of a full turn, each clamped to [0, 1]. Two choices differ from
  torchvision, stated: the four run in this fixed order (torchvision shuffles it per call), and
  the hue shift is a rotation of the chroma plane of YIQ (a per-sample 3x3 matrix, the same
  for one image or a batch) instead of an HSV round trip; it keeps each pixel's luma and
  leaves gray pixels gray.

Only the colour changes: points, NOCS, pose, size, the mask and ``choose`` stay, so every label
stays exact. ``rgb`` is (3, H, W) for a sample, (B, 3, H, W) for a batch, float in [0, 1]
(training's crops, ``nocsforge_readers/instances.py``).
"""
from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np
import torch
from pydantic import Field

from augment.draws import rand, uniform_numpy
from augment.layout import update_rows
from augment.step import Step, xp_of

# ITU-R BT.601 luma, as torchvision's rgb_to_grayscale.
LUMA = (0.299, 0.587, 0.114)
# RGB -> YIQ (FCC NTSC); the hue rotation turns the (I, Q) plane about the Y axis.
_YIQ = np.array([[0.299, 0.587, 0.114], [0.595716, -0.274453, -0.321263], [0.211456, -0.522591, 0.311135]])
_YIQ_INV = np.linalg.inv(_YIQ)
FACTORS = ("brightness", "contrast", "saturation", "hue")  # the drawn parameters, in order


def hue_matrices(turns):
    """RGB -> RGB matrices of a hue rotation by ``turns`` of a full turn: () -> (3, 3) or
    (B,) -> (B, 3, 3), numpy or torch (the dtype and device of ``turns``)."""
    xp = xp_of(turns)
    a = 2.0 * math.pi * turns
    c, s = xp.cos(a), xp.sin(a)
    one, zero = xp.ones_like(c), xp.zeros_like(c)
    rot = xp.stack([one, zero, zero, zero, c, -s, zero, s, c], -1).reshape(*np.shape(c), 3, 3)
    if xp is torch:
        fwd = torch.as_tensor(_YIQ, dtype=turns.dtype, device=turns.device)
        inv = torch.as_tensor(_YIQ_INV, dtype=turns.dtype, device=turns.device)
    else:
        fwd, inv = _YIQ, _YIQ_INV
    return inv @ rot @ fwd


def jitter_colors(rgb, brightness, contrast, saturation, hue):
    """The colour jitter of the module docstring on ``rgb`` (3, H, W) with scalar factors, or
    (B, 3, H, W) with (B,) factors; numpy or torch. Returns a new array."""
    xp = xp_of(rgb)

    def per_sample(f):  # (B,) -> (B, 1, 1, 1) over a batch
        return f[:, None, None, None] if rgb.ndim == 4 else f

    def gray(x):  # (..., 1, H, W)
        return LUMA[0] * x[..., 0:1, :, :] + LUMA[1] * x[..., 1:2, :, :] + LUMA[2] * x[..., 2:3, :, :]

    def clamp(x):
        return x.clamp_(0.0, 1.0) if xp is torch else np.clip(x, 0.0, 1.0)

    x = clamp(rgb * per_sample(brightness))
    m = gray(x).mean(axis=(-3, -2, -1), keepdims=True) if xp is np else gray(x).mean((-3, -2, -1), keepdim=True)
    c = per_sample(contrast)
    x = clamp(c * x + (1.0 - c) * m)
    s = per_sample(saturation)
    x = clamp(s * x + (1.0 - s) * gray(x))
    M = hue_matrices(hue)
    if rgb.ndim == 4:
        x = (M @ x.reshape(x.shape[0], 3, -1)).reshape(x.shape)
    else:
        x = (M @ x.reshape(3, -1)).reshape(x.shape)
    return clamp(x)


class ColorJitter(Step):
    """Brightness / contrast / saturation / hue jitter of the RGB crop (SPD's recipe)."""

    name: Literal["color_jitter"] = "color_jitter"
    p: float = Field(1.0, ge=0.0, le=1.0)
    brightness: float = Field(0.2, ge=0.0, le=1.0, description="factor range 1 +- brightness")
    contrast: float = Field(0.2, ge=0.0, le=1.0, description="factor range 1 +- contrast")
    saturation: float = Field(0.2, ge=0.0, le=1.0, description="factor range 1 +- saturation")
    hue: float = Field(0.05, ge=0.0, le=0.5, description="shift range +- hue, in full turns")
    kind: ClassVar[str] = "image"
    needs: ClassVar[tuple[str, ...]] = ("rgb",)

    def _ranges(self):
        return ((1.0 - self.brightness, 1.0 + self.brightness), (1.0 - self.contrast, 1.0 + self.contrast),
                (1.0 - self.saturation, 1.0 + self.saturation), (-self.hue, self.hue))

    def _draw_numpy(self, rng, sample):
        return {k: float(uniform_numpy(rng, lo, hi)) for k, (lo, hi) in zip(FACTORS, self._ranges())}

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        u = rand(generator, (len(FACTORS), B), device, dtype)
        return {k: lo + (hi - lo) * u[i] for i, (k, (lo, hi)) in enumerate(zip(FACTORS, self._ranges()))}

    def _apply_numpy(self, sample, params):
        rgb = np.asarray(sample["rgb"])
        if rgb.ndim != 3 or rgb.shape[0] != 3:
            raise ValueError(f"{self.name}: sample['rgb'] must be (3, H, W) in [0, 1], got shape {rgb.shape}")
        out = jitter_colors(rgb.astype(np.float64), *(params[k] for k in FACTORS))
        return {**sample, "rgb": out}

    def _apply_torch(self, cf, params):
        rgb = cf["rgb"]
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"{self.name}: batch['rgb'] must be (B, 3, H, W) in [0, 1], got shape {tuple(rgb.shape)}")

        def jitter(sub, take):  # the loader's images are not written to: update_rows copies rgb
            return {"rgb": jitter_colors(sub["rgb"], *(take(params[k]).to(device=rgb.device, dtype=rgb.dtype) for k in FACTORS))}

        return update_rows(cf, params["active"], jitter, ("rgb",))
