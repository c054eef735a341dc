"""Composition: rendered objects over a real (or simulated) RGB-D background.

- Occlusion: an object pixel is hidden where the background's measured depth is in front of
  it by more than a tolerance (real geometry in front of a placed object hides it); where the
  background has no depth, the object is taken as visible.
- RGB: the anti-aliased (MSAA, premultiplied) object colour over the background, with the
  hidden pixels' coverage removed.
- Labels come only from the exact SEG pass: instance mask of visible pixels, composed depth,
  NOCS from the written depth and the pose, boxes, mug handle visibility.

Frames: depth in metres along the OpenCV camera z axis; NOCS as in :mod:`nocsforge_core.geometry`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from datagen.assets.base import Background
from datagen.assets.mesh_index import PLAIN_DISTRACTOR_SYNSET as CLUTTER_SYNSET
from nocsforge_core.camera25 import mask_bbox, to_mm
from nocsforge_core.images import image_noise_sigma
from datagen.config import HarmonizeConfig, SceneConfig
from datagen.render import RenderOut
from datagen.sample import FrameSpec, frame_rng

if TYPE_CHECKING:
    from augment.pipeline import Pipeline


@dataclass
class InstanceLabel:
    """Ground truth of one visible instance. ``bbox`` is (y1, x1, y2, x2), exclusive max."""

    inst_id: int
    cls_id: int
    category: str
    synset: str
    model_id: str
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) metres
    s: float  # metric box diagonal, metres
    nocs_extents: np.ndarray  # (3,)
    bbox: np.ndarray  # (4,) int
    visible_pixels: int
    handle_visible: bool


@dataclass
class Frame:
    """One finished frame, ready to write.

    rgb: (H, W, 3) uint8. depth_mm: (H, W) uint16 composed depth, millimetres, 0 = none.
    object_depth_mm: (H, W) uint16 depth of the rendered objects alone (CAMERA25's original
    ``_depth.png``). mask: (H, W) uint8, 255 background. nocs: (H, W, 3) float32, NOCS
    coordinates of visible object pixels with depth, 0 elsewhere. nocs_valid: (H, W) bool.
    instances: labels of every instance with visible pixels, distractors included.
    """

    split: str
    index: int
    rgb: np.ndarray
    depth_mm: np.ndarray
    object_depth_mm: np.ndarray
    mask: np.ndarray
    nocs: np.ndarray
    nocs_valid: np.ndarray
    instances: list[InstanceLabel]
    K: np.ndarray
    spec: FrameSpec
    timings_ms: dict = field(default_factory=dict)
    # model_id -> the background's clutter entry of each real object written as a distractor
    # (a BOP background; the writer writes its model, datagen.assets.background_bop)
    clutter: dict = field(default_factory=dict)


def harmonize(obj_rgb: np.ndarray, alpha: np.ndarray, inst: np.ndarray, background: Background,
              rng: np.random.Generator, hc: HarmonizeConfig,
              noise_sigma: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour jitter per instance, blur and background-matched noise of the object layer.

    obj_rgb: (H, W, 3) float32 premultiplied colour; alpha: (H, W, 1) coverage; returns the
    new colour and alpha, and the additive noise (H, W, 3) to apply after compositing.
    noise_sigma: the background's :func:`~nocsforge_core.images.image_noise_sigma` when the caller
    keeps it (measured here when None).
    """
    if hc.color_jitter > 0:
        gains = np.ones((256, 3), np.float32)
        ids = np.unique(inst)
        gains[ids] = 1.0 + rng.uniform(-hc.color_jitter, hc.color_jitter, (len(ids), 3))
        obj_rgb = obj_rgb * gains[inst]
    sigma = float(rng.uniform(*hc.blur_sigma_px))
    if sigma > 0.05:
        obj_rgb = cv2.GaussianBlur(obj_rgb, (0, 0), sigma)
        alpha = cv2.GaussianBlur(alpha[:, :, 0], (0, 0), sigma)[:, :, None]
    noise = np.zeros_like(obj_rgb)
    if hc.match_noise:
        s = image_noise_sigma(background.rgb) if noise_sigma is None else noise_sigma
        if s > 0:  # drawn for the covered pixels only: they are all the noise touches
            cover = alpha[:, :, 0] > 0
            noise[cover] = rng.standard_normal((int(cover.sum()), 3), dtype=np.float32) * np.float32(s) * alpha[cover]
    return obj_rgb, alpha, noise


def depth_sensor_pipeline(cfg: SceneConfig) -> "Pipeline | None":
    """The scene's ``output.depth_sensor`` block as a built pipeline, None when it is empty.
    Built once per worker (or per fit candidate) and handed to :func:`compose`."""
    if not cfg.output.depth_sensor:
        return None
    from augment.pipeline import build_pipeline

    return build_pipeline(cfg.output.depth_sensor, where="output.depth_sensor")


def sensor_depth(depth_mm: np.ndarray, visible: np.ndarray, K: np.ndarray, spec: FrameSpec, cfg: SceneConfig,
                 pipe: "Pipeline") -> np.ndarray:
    """Sensor-like depth on the rendered objects: ``pipe`` (the scene's ``output.depth_sensor``
    depth models) runs on the whole composed depth (they need the surroundings: shadows, edges),
    and its output is kept on the objects and a 2-pixel band around them; the background is a
    real sensor's depth already. With ``output.depth_sensor_on_background`` (built-in
    backgrounds) the output is kept everywhere. The NOCS map stays the exact one (as in real data)."""
    rng = frame_rng(spec.seed, spec.split, spec.index, spec.attempt, stream="depth_sensor")
    noisy = pipe.apply_depth(depth_mm.astype(np.float32) / 1000.0, K, rng)
    if cfg.output.depth_sensor_on_background:
        return to_mm(noisy).astype(np.uint16)
    near = cv2.dilate(visible.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    return np.where(near, to_mm(noisy), depth_mm).astype(np.uint16)


MAX_MASK_VALUES = 19  # distinct values of a frame's mask, 255 included (nocsforge inspect: fewer than 20)


def _clutter_instances(background: Background, visible: np.ndarray, depth_mm: np.ndarray, mask: np.ndarray,
                       nocs: np.ndarray, nocs_valid: np.ndarray, K: np.ndarray, min_pixels: int,
                       last_id: int) -> list[tuple[InstanceLabel, dict]]:
    """A BOP background's real objects (``info["clutter"]``, :mod:`datagen.assets.background_bop`)
    as distractors (class 0) where the rendered objects leave them visible, with ids from 254
    down (never a rendered id), largest first while the mask has room; written into ``mask`` and
    ``nocs`` in place, as for rendered distractors. Returns (label, clutter entry) pairs."""
    out: list[tuple[InstanceLabel, dict]] = []
    room = MAX_MASK_VALUES - int(len(np.unique(mask)))
    next_id = 254
    for c in background.info.get("clutter", ()):
        if len(out) >= room or next_id <= last_id:
            break
        m = c["mask"] & ~visible & (mask == 255)
        n_vis = int(m.sum())
        if n_vis < min_pixels:
            continue
        mask[m] = next_id
        rows, cols = np.nonzero(m & (depth_mm > 0))
        z = depth_mm[rows, cols].astype(np.float64) / 1000.0
        X = np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], axis=1)
        nocs[rows, cols] = np.clip((X - c["t"]) @ c["R"] / c["s"], -0.5, 0.5)
        nocs_valid[rows, cols] = True
        out.append((InstanceLabel(inst_id=next_id, cls_id=0, category="distractor", synset=CLUTTER_SYNSET,
                                  model_id=c["model_id"], R=c["R"], t=c["t"], s=c["s"],
                                  nocs_extents=c["nocs_extents"], bbox=mask_bbox(m), visible_pixels=n_vis,
                                  handle_visible=True), c))
        next_id -= 1
    return out


def compose(background: Background, render: RenderOut, spec: FrameSpec, cfg: SceneConfig,
            noise_sigma: float | None = None, depth_sensor: "Pipeline | None" = None) -> Frame:
    """Compose ``render`` over ``background`` and derive every label of the frame.
    ``noise_sigma``: the background's image noise, as :func:`harmonize` takes it (the asset
    library keeps it per background). ``depth_sensor``: ``cfg``'s
    :func:`depth_sensor_pipeline` when the caller keeps it (built here when None).
    ``background`` is only read."""
    rc = cfg.render
    bg_depth = background.depth.astype(np.float32)
    on_obj = render.inst > 0
    hidden = on_obj & (bg_depth > 0) & (render.depth > bg_depth + rc.occlusion_tolerance_m)
    visible = on_obj & ~hidden

    # RGB: premultiplied MSAA colour over the background. Anti-aliased edge pixels just
    # outside the SEG coverage inherit the occlusion of their hidden neighbours.
    alpha = render.rgba[:, :, 3:4].astype(np.float32) / 255.0
    obj_rgb = render.rgba[:, :, :3].astype(np.float32)  # premultiplied by coverage
    if hidden.any():
        hidden_near = cv2.dilate(hidden.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        drop = (hidden | (hidden_near & ~visible))[:, :, None]
        alpha = np.where(drop, 0.0, alpha)
        obj_rgb = np.where(drop, 0.0, obj_rgb)
    rgb = background.rgb.copy()
    cover = alpha[:, :, 0] > 0
    if cover.any():
        # Only the objects' bounding window changes (with room for the blur): a fraction
        # of the image, so harmonisation and blending cost little.
        m = 2 + int(np.ceil(3 * cfg.harmonize.blur_sigma_px[1]))
        ys, xs = np.nonzero(cover.any(axis=1))[0], np.nonzero(cover.any(axis=0))[0]
        win = (slice(max(ys[0] - m, 0), ys[-1] + m + 1), slice(max(xs[0] - m, 0), xs[-1] + m + 1))
        o, a, noise = obj_rgb[win], alpha[win], 0.0
        if cfg.harmonize.enabled:
            rng = frame_rng(spec.seed, spec.split, spec.index, spec.attempt, stream="harmonize")
            o, a, noise = harmonize(o, a, render.inst[win], background, rng, cfg.harmonize, noise_sigma)
        out = o + (1.0 - a) * background.rgb[win].astype(np.float32) + noise
        rgb[win] = np.clip(np.round(out), 0, 255).astype(np.uint8)

    object_depth_mm = to_mm(render.depth)
    depth_mm = np.where(visible, object_depth_mm, to_mm(bg_depth)).astype(np.uint16)

    # NOCS from the depth as written (millimetres) and the pose, so the files agree exactly.
    mask = np.full(render.inst.shape, 255, dtype=np.uint8)
    nocs = np.zeros(render.inst.shape + (3,), dtype=np.float32)
    nocs_valid = np.zeros(render.inst.shape, dtype=bool)
    K = background.K
    instances: list[InstanceLabel] = []
    for obj in spec.objects:
        m = visible & (render.inst == obj.inst_id)
        n_vis = int(m.sum())
        if n_vis < rc.min_visible_pixels:
            continue
        mask[m] = obj.inst_id
        rows, cols = np.nonzero(m & (depth_mm > 0))
        z = depth_mm[rows, cols].astype(np.float64) / 1000.0
        X = np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], axis=1)
        n = (X - obj.t) @ obj.R / obj.s
        nocs[rows, cols] = np.clip(n, -0.5, 0.5)
        nocs_valid[rows, cols] = True
        handle_visible = True
        if obj.cls_id in cfg.category_set.part_ids:  # the mug rule: is its part (handle) seen?
            handle_visible = int((m & render.handle).sum()) >= rc.handle_min_pixels
        instances.append(InstanceLabel(
            inst_id=obj.inst_id, cls_id=obj.cls_id, category=obj.category, synset=obj.synset,
            model_id=obj.model_id, R=obj.R, t=obj.t, s=obj.s, nocs_extents=obj.nocs_extents,
            bbox=mask_bbox(m), visible_pixels=n_vis, handle_visible=handle_visible,
        ))
    clutter = _clutter_instances(background, visible, depth_mm, mask, nocs, nocs_valid, K, rc.min_visible_pixels,
                                 max(len(spec.objects), max((o.inst_id for o in spec.objects), default=0)))
    instances += [lab for lab, _ in clutter]
    if cfg.output.depth_sensor:
        sensed = depth_mm
        clean_bg = background.info.get("depth_clean") if cfg.output.depth_sensor_on_background else None
        if clean_bg is not None:  # the sensor sees the exact scene, not the built-in one's sensor depth
            sensed = np.where(visible, object_depth_mm, to_mm(clean_bg)).astype(np.uint16)
        pipe = depth_sensor if depth_sensor is not None else depth_sensor_pipeline(cfg)
        depth_mm = sensor_depth(sensed, visible, K, spec, cfg, pipe)
    return Frame(split=spec.split, index=spec.index, rgb=rgb, depth_mm=depth_mm, object_depth_mm=object_depth_mm,
                 mask=mask, nocs=nocs, nocs_valid=nocs_valid, instances=instances, K=K, spec=spec,
                 clutter={lab.model_id: c for lab, c in clutter})
