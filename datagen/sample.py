"""Scene sampling: a pure function of (scene config, seed, split, frame index, assets).

``sample_frame`` decides everything random about a frame — background, instances, metric
sizes, poses on the detected support plane, lights — and returns a :class:`FrameSpec`, a
plain record that can be printed, saved and replayed ("why does frame 1234 look like this?"
is answered by sampling frame 1234 again). Rendering, composition and writing consume it.

Frames: poses map NOCS to the OpenCV camera frame, ``X_cam = s R X_nocs + t`` (metres).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.config import SceneConfig
from nocsforge_core.skips import Skipped
from nocsforge_core.categories import DISTRACTOR_NAME
from nocsforge_core.geometry import rotation_y
from nocsforge_core.seeds import make_rng

__all__ = ["Skipped", "FrameSpec", "LightSpec", "ObjectSpec", "frame_rng", "sample_frame"]

SPLIT_CODES = {"train": 0, "val": 1}


@dataclass
class ObjectSpec:
    inst_id: int  # the value in _mask.png and column 1 of _meta.txt
    model_id: str
    category: str  # a category name or "distractor"
    cls_id: int
    synset: str
    R: np.ndarray  # (3, 3) NOCS -> camera rotation
    t: np.ndarray  # (3,) metres, camera frame: the NOCS box centre
    s: float  # metric box diagonal, metres
    nocs_extents: np.ndarray  # (3,) tight box extents in NOCS units (norm 1)


@dataclass
class LightSpec:
    kind: str  # "directional" | "point"
    color: np.ndarray  # (3,) linear RGB in [0, 1]
    intensity: float
    position: np.ndarray  # (3,) camera frame, metres (point lights)
    direction: np.ndarray  # (3,) camera frame, unit, the direction the light travels


@dataclass
class FrameSpec:
    split: str
    index: int
    seed: int
    attempt: int
    background_id: str
    objects: list[ObjectSpec]
    lights: list[LightSpec]
    ambient: float


def frame_rng(seed: int, split: str, index: int, attempt: int = 0, stream: str = "scene") -> np.random.Generator:
    """The generator of one frame: a SeedSequence of (seed, split, index, attempt, stream),
    so a frame's randomness depends on nothing else (not the worker or the order)."""
    return make_rng(seed, SPLIT_CODES[split], index, attempt, stream)


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """Approximate linear RGB (max channel 1) of a black body at ``kelvin``.

    Hand-written because no dependency of ours has it: the widely used curve fit of
    Tanner Helland (2012) to Mitchell Charity's black-body table, valid 1000-40000 K.
    """
    t = np.clip(kelvin, 1000.0, 40000.0) / 100.0
    if t <= 66:
        r = 255.0
        g = 99.4708025861 * np.log(t) - 161.1195681661
        b = 0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307
    else:
        r = 329.698727446 * (t - 60) ** -0.1332047592
        g = 288.1221695283 * (t - 60) ** -0.0755148492
        b = 255.0
    rgb = np.clip(np.array([r, g, b]), 0, 255) / 255.0
    return rgb / rgb.max()


def _upright_rotation(normal: np.ndarray, axis_u: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation taking NOCS +y to the plane normal, with a yaw about it."""
    y = normal / np.linalg.norm(normal)
    x = axis_u - y * (axis_u @ y)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1) @ rotation_y(yaw)


def _choose_models(cfg: SceneConfig, assets, split: str, rng: np.random.Generator) -> list[tuple[str, str]]:
    """(category, model_id) of the category objects then the distractors of a frame."""
    oc = cfg.objects
    names = [n for n in cfg.category_set.names if oc.categories.get(n, 0.0) > 0 and assets.model_ids(n, split)]
    if not names:
        raise Skipped("no_models", f"no category has models in split {split!r}")
    weights = np.array([oc.categories[n] for n in names], dtype=np.float64)
    n_obj = int(rng.integers(oc.count[0], oc.count[1] + 1))
    chosen: list[tuple[str, str]] = []
    per_cat: dict[str, int] = {}
    for _ in range(n_obj):
        w = weights * np.array([per_cat.get(n, 0) < oc.max_per_category for n in names])
        if w.sum() <= 0:
            break
        name = names[int(rng.choice(len(names), p=w / w.sum()))]
        pool = [m for m in assets.model_ids(name, split) if (name, m) not in chosen]
        if not pool:
            continue
        model_id = pool[int(rng.integers(len(pool)))]
        chosen.append((name, model_id))
        per_cat[name] = per_cat.get(name, 0) + 1
    n_dis = int(rng.integers(oc.distractors[0], oc.distractors[1] + 1))
    dpool = list(assets.model_ids(DISTRACTOR_NAME, split))
    for _ in range(min(n_dis, len(dpool))):
        m = dpool.pop(int(rng.integers(len(dpool))))
        chosen.append((DISTRACTOR_NAME, m))
    if split == "train":  # shape augmentation makes new train instances only
        chosen = [(n, assets.augmented_id(m, rng) if n != DISTRACTOR_NAME else m) for n, m in chosen]
    return chosen


def _footprint_ok(plane, uv: np.ndarray, radius: float, K: np.ndarray, size: tuple[int, int], margin_px: int) -> bool:
    """The footprint circle lies on the plane's inliers (no real clutter there) and its
    centre projects inside the image."""
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = uv + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = plane.to_camera(np.vstack([uv[None], ring]))
    if np.any(pts[:, 2] <= 0.05):
        return False
    pix = (K @ pts.T).T
    pix = pix[:, :2] / pix[:, 2:3]
    w, h = size
    c = pix[0]
    if not (margin_px <= c[0] < w - margin_px and margin_px <= c[1] < h - margin_px):
        return False
    cols = np.round(pix[:, 0]).astype(int)
    rows = np.round(pix[:, 1]).astype(int)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    return bool(np.all(plane.inlier_mask[rows[inside], cols[inside]]))


def sample_frame(cfg: SceneConfig, seed: int, split: str, index: int, assets, attempt: int = 0) -> FrameSpec:
    """Sample frame ``index`` of ``split``. ``assets`` gives model ids, models, backgrounds
    and their detected planes (see :class:`datagen.assets.library.AssetLibrary`).

    Raises a frame :class:`Skipped` when the frame cannot be made (reason counted by the run).
    """
    if split not in SPLIT_CODES:
        raise ValueError(f"split must be one of {list(SPLIT_CODES)}, got {split!r}")
    rng = frame_rng(seed, split, index, attempt)
    bg_ids = assets.background_ids(split)
    if not bg_ids:
        raise Skipped("no_backgrounds", f"no backgrounds for split {split!r}")
    bg_id = bg_ids[int(rng.integers(len(bg_ids)))]
    plane = assets.plane(bg_id)  # raises Skipped("no_plane", ...)
    K = assets.intrinsics(bg_id)
    size = (cfg.camera.width, cfg.camera.height)
    pc = cfg.placement

    placed: list[ObjectSpec] = []
    footprints: list[tuple[np.ndarray, float]] = []
    poly = plane.polygon
    lo, hi = poly.min(0), poly.max(0)
    for name, model_id in _choose_models(cfg, assets, split, rng):
        model = assets.model(model_id)
        ext = model.extents
        if name == DISTRACTOR_NAME:
            drange = cfg.objects.distractor_diagonal_m
        else:
            drange = cfg.objects.diagonal_m.get(name, cfg.category_set.by_name[name].diagonal_range_m)
        s = float(rng.uniform(*drange))
        radius = 0.5 * s * float(np.hypot(ext[0], ext[2]))
        yaw = float(rng.uniform(0.0, 2.0 * np.pi))
        # All candidate positions at once: the polygon test is vectorised.
        candidates = rng.uniform(lo, hi, (pc.max_tries, 2))
        for uv in candidates[plane.contains(candidates, margin=radius)]:
            if any(np.linalg.norm(uv - c) < radius + r + pc.margin_m for c, r in footprints):
                continue
            if not _footprint_ok(plane, uv, radius, K, size, pc.image_margin_px):
                continue
            base = plane.to_camera(uv[None])[0]
            t = base + plane.normal * (0.5 * s * ext[1])
            if np.linalg.norm(t) < pc.min_distance_m:
                continue
            R = _upright_rotation(plane.normal, plane.axes[0], yaw)
            placed.append(ObjectSpec(
                inst_id=len(placed) + 1, model_id=model_id, category=name, cls_id=model.cls_id,
                synset=model.synset, R=R, t=t, s=s, nocs_extents=ext.copy(),
            ))
            footprints.append((uv, radius))
            break
    if not any(o.cls_id > 0 for o in placed):
        raise Skipped("no_placement", f"no category object fits on the plane of {bg_id}")

    lights, ambient = _sample_lights(cfg, rng, plane.normal, plane.origin, assets.background_info(bg_id))
    return FrameSpec(split=split, index=index, seed=seed, attempt=attempt, background_id=bg_id,
                     objects=placed, lights=lights, ambient=ambient)


def _direction_around(axis: np.ndarray, min_elev_deg: float, max_elev_deg: float, rng: np.random.Generator) -> np.ndarray:
    """A unit vector at an elevation in [min, max] degrees above the plane of ``axis``."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    elev = np.deg2rad(rng.uniform(min_elev_deg, max_elev_deg))
    az = rng.uniform(0, 2 * np.pi)
    return np.cos(elev) * (np.cos(az) * u + np.sin(az) * v) + np.sin(elev) * a


def _sample_lights(cfg: SceneConfig, rng: np.random.Generator, up: np.ndarray, origin: np.ndarray, bg_info: dict) -> tuple[list[LightSpec], float]:
    lc = cfg.lights
    gain = 1.0
    hint = bg_info.get("light") if lc.match_background else None
    if lc.match_background and "brightness" in bg_info:
        # Objects under the scene's light should be about as bright as the scene itself.
        gain = float(np.clip(bg_info["brightness"] / 0.45, 0.4, 1.8))
    ambient = float(rng.uniform(*lc.ambient)) * gain
    lights: list[LightSpec] = []
    n_dir = int(rng.integers(lc.directional[0], lc.directional[1] + 1))
    for i in range(n_dir):
        if i == 0 and hint is not None and "direction" in hint:
            to_light = np.asarray(hint["direction"], dtype=np.float64)
            to_light = to_light / np.linalg.norm(to_light)
        else:
            to_light = _direction_around(up, 30.0, 85.0, rng)
        color = kelvin_to_rgb(rng.uniform(*lc.color_temperature_k))
        lights.append(LightSpec("directional", color, float(rng.uniform(*lc.directional_intensity)) * gain,
                                np.zeros(3), -to_light))
    n_pt = int(rng.integers(lc.point[0], lc.point[1] + 1))
    for _ in range(n_pt):
        pos = origin + _direction_around(up, 35.0, 85.0, rng) * rng.uniform(0.5, 1.5)
        color = kelvin_to_rgb(rng.uniform(*lc.color_temperature_k))
        lights.append(LightSpec("point", color, float(rng.uniform(*lc.point_intensity)) * gain, pos, np.zeros(3)))
    return lights, ambient
