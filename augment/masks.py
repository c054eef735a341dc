"""Mask and 2D-box augmentation (numpy + OpenCV, applied per instance before cropping).

- :func:`perturb_mask`: an imperfect segmentation — erode or dilate the instance mask with an
  elliptical kernel of radius 1..``max_radius_px`` and drop a random ``border_drop`` share of the
  pixels in the border band (FS-Net's ``defor_2D``, reused by GPV-Pose / HS-Pose / Query6DoF,
  p = 0.5 there).
- :func:`jitter_box`: dynamic zoom-in (DZI, CDPN, Li et al., ICCV 2019; GPV-Pose): scale the box by
  ``1 + U(-scale, scale)``, shift its centre by ``U(-shift, shift)`` of its height / width, make it
  square with side ``max(h, w) * pad`` (clipped to the image's larger side).
Both are pure functions of their inputs and the ``rng``.
"""
from __future__ import annotations

from typing import ClassVar, Literal

import cv2
import numpy as np
from pydantic import Field

from augment.step import Step, check_rng


def _ellipse(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def perturb_mask(mask: np.ndarray, rng: np.random.Generator, max_radius_px: int = 3, border_drop: float = 0.5) -> np.ndarray:
    """An imperfect copy of an instance mask.

    mask: (H, W) bool (or integer, nonzero = inside). Draws erode / dilate and a radius
    ``r in 1..max_radius_px`` (``max_radius_px = 0``: no morphology), then drops each pixel of the
    inner border band (width ``max(r, 1)`` px) with probability ``border_drop``. Returns (H, W) bool;
    ``max_radius_px = 0, border_drop = 0`` returns the mask unchanged.
    """
    check_rng(rng, "perturb_mask")
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"perturb_mask: mask must be (H, W), got shape {m.shape}")
    if max_radius_px < 0 or not 0.0 <= border_drop <= 1.0:
        raise ValueError(f"perturb_mask: need max_radius_px >= 0 and 0 <= border_drop <= 1, got {max_radius_px}, {border_drop}")
    m8 = (m != 0).astype(np.uint8)
    dilate = bool(rng.random() < 0.5)
    r = int(rng.integers(1, max_radius_px + 1)) if max_radius_px > 0 else 0
    if r > 0:
        m8 = cv2.dilate(m8, _ellipse(r)) if dilate else cv2.erode(m8, _ellipse(r))
    out = m8.astype(bool)
    if border_drop > 0.0:
        # cv2.erode treats pixels outside the image as inside (border value = max), so a mask
        # touching the frame edge keeps no false band there.
        band = out & ~cv2.erode(m8, _ellipse(max(r, 1))).astype(bool)
        rows, cols = np.nonzero(band)
        drop = rng.random(len(rows)) < border_drop
        out[rows[drop], cols[drop]] = False
    return out


def jitter_box(
    bbox: np.ndarray,
    rng: np.random.Generator,
    scale: float = 0.25,
    shift: float = 0.25,
    pad: float = 1.5,
    image_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """DZI box jitter. bbox: (4,) ``y1 x1 y2 x2`` pixels (exclusive max, as in ``_label.pkl``).

    Returns the square crop box ``(4,) float64 y1 x1 y2 x2`` (may extend past the image; crop
    with padding). image_size: ``(height, width)``; the side is clipped to ``max(height, width)``.
    ``scale = shift = 0`` gives the un-jittered square box of side ``max(h, w) * pad``.
    """
    check_rng(rng, "jitter_box")
    b = np.asarray(bbox, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not (b[2] > b[0] and b[3] > b[1]):
        raise ValueError(f"jitter_box: bbox must be (y1, x1, y2, x2) with y2 > y1 and x2 > x1, got {np.asarray(bbox).tolist()}")
    if scale < 0 or shift < 0 or pad <= 0:
        raise ValueError(f"jitter_box: need scale >= 0, shift >= 0, pad > 0, got {scale}, {shift}, {pad}")
    u = rng.random(3) * 2.0 - 1.0
    h, w = b[2] - b[0], b[3] - b[1]
    cy = (b[0] + b[2]) / 2.0 + h * shift * u[1]
    cx = (b[1] + b[3]) / 2.0 + w * shift * u[2]
    side = max(h, w) * (1.0 + scale * u[0]) * pad
    if image_size is not None:
        side = min(side, float(max(image_size)))
    return np.array([cy - side / 2.0, cx - side / 2.0, cy + side / 2.0, cx + side / 2.0])


class MaskNoise(Step):
    """Pipeline entry for :func:`perturb_mask` (applied by ``Pipeline.apply_mask``)."""

    name: Literal["mask_noise"] = "mask_noise"
    p: float = Field(0.5, ge=0.0, le=1.0)
    max_radius_px: int = Field(3, ge=0)
    border_drop: float = Field(0.5, ge=0.0, le=1.0)
    kind: ClassVar[str] = "mask"

    def apply_mask(self, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        check_rng(rng, self.name)
        if rng.random() < self.p:
            return perturb_mask(mask, rng, self.max_radius_px, self.border_drop)
        return np.asarray(mask) != 0


class BoxJitter(Step):
    """Pipeline entry for :func:`jitter_box` (applied by ``Pipeline.apply_box``); where it does
    not fire the box is the un-jittered square DZI box, as at test time."""

    name: Literal["box_jitter"] = "box_jitter"
    p: float = Field(1.0, ge=0.0, le=1.0)
    scale: float = Field(0.25, ge=0.0)
    shift: float = Field(0.25, ge=0.0)
    pad: float = Field(1.5, gt=0.0)
    kind: ClassVar[str] = "box"

    def apply_box(self, bbox, rng: np.random.Generator, image_size=None) -> np.ndarray:
        check_rng(rng, self.name)
        fire = rng.random() < self.p
        return jitter_box(bbox, rng, self.scale if fire else 0.0, self.shift if fire else 0.0, self.pad, image_size)
