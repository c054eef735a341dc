"""``nocsforge gap A B``: a domain-gap report between two datasets (e.g. generated vs real).

Datasets are given as ``PATH``, ``PATH:LAYOUT`` or ``PATH:LAYOUT:SPLIT`` (LAYOUT one of auto,
nocsforge, camera25, real275; empty fields take the defaults, so ``PATH::test`` works). Default
layout auto; default split ``val``, or ``test`` for REAL275 (which has no val split). At most
``--max-frames`` frames per set are measured, drawn without replacement by
``np.random.default_rng(seed)`` (one fresh generator per set, so a set's sample does not
depend on what it is compared with).

Sections, each with a plot, the numbers (``gap.json``) and one sentence saying which way the
gap points:

- Depth noise vs distance: the validation idea of ../shared/reference/sensor-noise.md (after
  Nguyen, Izadi & Lovell, 3DIMPVT 2012, who measured Kinect noise on planes). The depth is cut
  into non-overlapping ``window`` x ``window`` windows; a window with at least
  ``plane_min_valid`` of its pixels valid and no depth edge or mask border inside is
  back-projected (OpenCV camera frame, metres) and fitted by least squares with the plane
  ``z = a x + b y + c`` (residuals along the optical axis, the axis of depth noise); its
  residual std uses ``n - 3`` degrees of freedom. Plotted: the median residual std (mm) per
  distance bin (the window's mean depth); the median keeps windows on curved surfaces from
  mattering.
- Holes (depth 0): the rate overall, within ``edge_band_px`` pixels (Chebyshev) of a depth
  edge or an instance-mask border, away from them, and per distance bin over
  ``hole_window``-pixel windows, each at the median depth of its valid pixels (windows without
  any valid pixel have no distance: they are counted apart). A depth edge is a jump between
  4-neighbours that both have depth of more than ``depth_edge_rel`` times the nearer depth;
  a hole's border is not an edge.
- Per-instance distributions (instances with mask pixels, as the field's loaders keep them),
  per category and overall: distance ``||t||`` (m); viewing elevation ``90 deg - angle(-ray,
  up)`` with ``ray = t / ||t||`` and ``up = R[:, 1]`` (NOCS +y; 90 deg = seen from straight
  above); in-plane rotation of the projected up axis in the image (deg, 0 = up points up the
  image, positive clockwise as displayed); metric size: diagonal ``s`` and extents
  ``s * nocs_extents`` (m); visible fraction = mask pixels / area of the convex hull of the
  projected 3D box (a rendered full silhouette is not in the files: this is exact for box
  shapes and below 1 for rounder ones even when unoccluded; truncation by the image border
  counts as not visible).
- Image statistics per frame: brightness (mean grey level), colour (mean R, G, B and their
  chromaticity, mean HSV saturation), sharpness (variance of the Laplacian, Pech-Pacheco et al.,
  ICPR 2000) and noise (Immerkaer's estimator, :func:`nocsforge.images.image_noise_sigma`).
- Learned-feature distance (``--checkpoint``): the Frechet distance (Dowson & Landau 1982; as
  FID, Heusel et al., NeurIPS 2017) between Gaussians fitted to the trained encoder's
  per-instance features (``model.encode``). Features are first projected on the top
  ``fd_max_dims`` principal axes of the two sets pooled, so that sets of a few dozen instances
  give a well-posed covariance; as the projection is 1-Lipschitz this is a lower bound of the
  full-dimensional distance. As finite samples bias the distance upwards (about dims / n), the
  noise floor is taken at equal sizes: half of A to the other half vs half of A to as many of B.

Distributions are compared by the Wasserstein-1 distance (``scipy.stats.wasserstein_distance``,
in the quantity's unit) and their means. Outputs in ``--out``: ``report.md``, ``report.html``
(self-contained, plots embedded as base64 PNG), ``gap.json`` (every number), the PNG plots.
Same inputs and seed give the same bytes.
"""
from __future__ import annotations

import argparse
import base64
import html
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy import linalg, stats

from nocsforge.categories import BY_ID
from nocsforge.images import image_noise_sigma
from nocsforge.geometry import box_corners
from training.instances import extract_instances, make_sample
from nocsforge.files import stable_seed
from training.readers import DatasetIndex, FrameRecord, detect_layout, open_dataset

LAYOUT_NAMES = ("auto", "nocsforge", "camera25", "real275")
SPEC_SYNTAX = "PATH, PATH:LAYOUT or PATH:LAYOUT:SPLIT (LAYOUT one of auto, nocsforge, camera25, real275)"
COLOURS = ("tab:blue", "tab:orange")  # set A, set B in every plot
REL_SAME = 0.05  # two statistics within 5 % of the larger one are "about the same"


@dataclass
class GapConfig:
    """Measurement parameters (all recorded in ``gap.json``)."""

    max_frames: int = 200
    seed: int = 0
    window: int = 7  # px, plane-fit window side
    plane_min_valid: float = 1.0  # fraction of a window's pixels that must have depth
    distance_bins: tuple[float, float, float] = (0.3, 2.0, 0.1)  # metres: first edge, last edge, step
    min_windows_per_bin: int = 10  # fewer windows: the bin's median is not reported
    hole_window: int = 16  # px, windows of the hole-rate-vs-distance curve
    edge_band_px: int = 3
    depth_edge_rel: float = 0.03
    fd_max_dims: int = 32
    fd_eps: float = 1e-6
    fd_min_instances: int = 10  # per set, for a per-category Frechet distance
    n_points: int | None = None  # encoder input points; None = the checkpoint's training n_points

    def __post_init__(self):
        lo, hi, step = self.distance_bins
        if not (0 <= lo < hi and step > 0) or self.window < 3 or self.hole_window < 1 or self.max_frames < 1:
            raise ValueError(f"bad gap config: need 0 <= lo < hi, step > 0, window >= 3, hole_window >= 1, "
                             f"max_frames >= 1; got distance_bins {self.distance_bins}, window {self.window}, "
                             f"hole_window {self.hole_window}, max_frames {self.max_frames}")
        if not 0 < self.plane_min_valid <= 1:
            raise ValueError(f"plane_min_valid must be in (0, 1], got {self.plane_min_valid}")

    def bin_edges(self) -> np.ndarray:
        lo, hi, step = self.distance_bins
        n = max(int(round((hi - lo) / step)), 1)
        return np.round(lo + step * np.arange(n + 1), 9)  # rounded: 1.5 m is an edge, not 1.5000000000000002


# -- datasets ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class DatasetSpec:
    """A dataset on the command line: path, layout (or auto), split (None = the default)."""

    path: Path
    layout: str = "auto"
    split: str | None = None
    text: str = ""


def parse_dataset_spec(text: str) -> DatasetSpec:
    """Parse ``PATH[:LAYOUT[:SPLIT]]``; an existing path containing ':' is taken whole."""
    if not text:
        raise ValueError(f"empty dataset; expected {SPEC_SYNTAX}")
    parts = text.split(":")
    if len(parts) == 1 or Path(text).exists():
        return DatasetSpec(Path(text), text=text)
    if len(parts) >= 3 and parts[-2] in LAYOUT_NAMES + ("",):
        return DatasetSpec(Path(":".join(parts[:-2])), parts[-2] or "auto", parts[-1] or None, text)
    if parts[-1] in LAYOUT_NAMES + ("",):
        return DatasetSpec(Path(":".join(parts[:-1])), parts[-1] or "auto", None, text)
    bad = parts[-2] if len(parts) >= 3 else parts[-1]
    raise ValueError(f"dataset {text!r}: {bad!r} is not a layout; expected {SPEC_SYNTAX}")


def open_spec(spec: DatasetSpec, *, depth: str = "auto", cache_dir=None) -> DatasetIndex:
    """Open a dataset spec; default split ``val`` (``test`` for REAL275)."""
    if not spec.path.is_dir():
        raise FileNotFoundError(f"{spec.path}: dataset folder does not exist (dataset {spec.text or spec.path!s}; "
                                f"expected {SPEC_SYNTAX})")
    layout, split = spec.layout, spec.split
    if split is None:
        if layout == "auto":
            try:
                layout = detect_layout(spec.path, "val")
            except ValueError as err_val:
                try:
                    layout = detect_layout(spec.path, "test")
                except ValueError:
                    raise err_val from None
        split = "test" if layout == "real275" else "val"
    index = open_dataset(spec.path, layout, split, depth=depth, cache_dir=cache_dir)
    if len(index) == 0:
        raise ValueError(f"{spec.path}: split {split!r} ({index.layout} layout) has no complete frames "
                         f"({len(index.missing)} listed with files missing)")
    return index


def sample_frames(n: int, max_frames: int, rng: np.random.Generator) -> np.ndarray:
    """Sorted frame positions: all ``n`` when ``n <= max_frames``, else a draw without replacement."""
    if n <= max_frames:
        return np.arange(n)
    return np.sort(rng.choice(n, max_frames, replace=False))


# -- depth ------------------------------------------------------------------------------------
def _blocks(a: np.ndarray, n: int) -> np.ndarray:
    """(H, W) -> (H // n * W // n, n * n): the non-overlapping n x n windows, row-major."""
    h, w = a.shape[0] // n * n, a.shape[1] // n * n
    return a[:h, :w].reshape(h // n, n, w // n, n).swapaxes(1, 2).reshape(-1, n * n)


def depth_edges(depth_m: np.ndarray, mask: np.ndarray | None, rel_jump: float) -> np.ndarray:
    """(H, W) bool: both pixels of every 4-neighbour pair with a depth jump (both valid, jump >
    ``rel_jump`` x the nearer depth) or with different mask values (instance borders)."""
    z = depth_m.astype(np.float64)
    edges = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a = z[:-1] if axis == 0 else z[:, :-1]
        b = z[1:] if axis == 0 else z[:, 1:]
        hit = (a > 0) & (b > 0) & (np.abs(a - b) > rel_jump * np.minimum(a, b))
        if mask is not None:
            hit |= (mask[:-1] != mask[1:]) if axis == 0 else (mask[:, :-1] != mask[:, 1:])
        if axis == 0:
            edges[:-1] |= hit
            edges[1:] |= hit
        else:
            edges[:, :-1] |= hit
            edges[:, 1:] |= hit
    return edges


def plane_fit_residuals(depth_m: np.ndarray, window: int = 7, min_valid: float = 1.0,
                        exclude: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Local plane fits in non-overlapping ``window`` x ``window`` windows.

    depth_m: (H, W) metres, 0 = none; exclude: optional (H, W) bool, windows touching it are
    skipped (edges). A plane ``n . X = 1`` through back-projected points
    ``X = z K^-1 (u, v, 1)`` is exactly an affine function of inverse depth in pixel
    coordinates, ``1 / z = n . K^-1 (u, v, 1)``; it is fitted by least squares on (u, v), which
    carry no noise (depth noise runs along the rays: a fit ``z = a x + b y + c`` on
    back-projected x, y absorbs part of it and reads ~5 % low). Residuals are taken in depth,
    ``z - 1 / fit``. Returns ``(distance (W,), residual_std (W,))`` in metres: the window's mean
    depth and the residual std with n - 3 degrees of freedom. Batched closed form of the 2 x 2
    normal equations on centred coordinates (a lstsq per window would be ~100x slower).
    """
    n = int(window)
    h, w = depth_m.shape[0] // n * n, depth_m.shape[1] // n * n
    z = depth_m[:h, :w].astype(np.float64)
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    Z = _blocks(z, n)
    m = Z > 0
    cnt = m.sum(1)
    keep = cnt >= max(int(np.ceil(min_valid * n * n - 1e-9)), 4)
    if exclude is not None:
        keep &= ~_blocks(exclude, n).any(1)
    Z, m, cnt = Z[keep], m[keep], cnt[keep]
    U, V = _blocks(cols, n)[keep], _blocks(rows, n)[keep]
    Wv = np.where(m, 1.0 / np.where(m, Z, 1.0), 0.0)  # inverse depth
    mean = lambda a: (a * m).sum(1) / cnt  # noqa: E731 - means over the valid pixels
    mw = mean(Wv)
    du, dv, dw = (U - mean(U)[:, None]) * m, (V - mean(V)[:, None]) * m, (Wv - mw[:, None]) * m
    suu, svv, suv = (du * du).sum(1), (dv * dv).sum(1), (du * dv).sum(1)
    suw, svw = (du * dw).sum(1), (dv * dw).sum(1)
    det = suu * svv - suv**2
    ok = det > 1e-9 * np.maximum(suu * svv, 1e-300)  # collinear pixels (sparse windows): no plane
    det = np.where(ok, det, 1.0)
    a = (suw * svv - svw * suv) / det
    b = (svw * suu - suw * suv) / det
    fit = mw[:, None] + a[:, None] * du + b[:, None] * dv
    ok &= np.all((fit > 0) | ~m, axis=1)
    r = np.where(m, Z - 1.0 / np.where(fit > 0, fit, 1.0), 0.0)
    std = np.sqrt((r**2).sum(1) / (cnt - 3))
    return mean(Z)[ok], std[ok]


def hole_windows(depth_m: np.ndarray, window: int = 16) -> tuple[np.ndarray, np.ndarray, int]:
    """Per ``window``-px window: ``(distance (V,) m = median valid depth, hole_rate (V,))`` of
    the windows with some depth, and the number of windows without any."""
    Z = _blocks(depth_m.astype(np.float64), int(window))
    valid = Z > 0
    some = valid.any(1)
    Z, valid = Z[some], valid[some]
    # Median of the valid values: holes sort last as +inf (5x faster than np.nanmedian).
    srt = np.sort(np.where(valid, Z, np.inf), axis=1)
    cnt = valid.sum(1)
    rows = np.arange(len(srt))
    med = 0.5 * (srt[rows, (cnt - 1) // 2] + srt[rows, cnt // 2])
    return med, 1.0 - cnt / Z.shape[1], int((~some).sum())


def binned(x: np.ndarray, y: np.ndarray, edges: np.ndarray, reduce,
           min_count: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(reduce(y in bin) (B,), count (B,))`` over bins ``[edges[i], edges[i+1])`` of x; NaN
    where a bin has fewer than ``min_count`` values."""
    idx = np.searchsorted(edges, x, side="right") - 1
    out, counts = np.full(len(edges) - 1, np.nan), np.zeros(len(edges) - 1, np.int64)
    for k in range(len(edges) - 1):
        sel = y[idx == k]
        counts[k] = len(sel)
        if len(sel) >= max(min_count, 1):
            out[k] = reduce(sel)
    return out, counts


# -- instances --------------------------------------------------------------------------------
def elevation_deg(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(I,) viewing elevation, degrees: ``90 - angle(-t/|t|, R[:, 1])`` for R (I, 3, 3), t (I, 3)."""
    ray = t / np.linalg.norm(t, axis=1, keepdims=True)
    return np.degrees(np.arcsin(np.clip(-(ray * R[:, :, 1]).sum(1), -1.0, 1.0)))


def inplane_deg(R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(I,) angle of the projected up axis at the object centre, degrees in (-180, 180]: 0 =
    pointing up the image, 90 = pointing right (clockwise as displayed). Uses the Jacobian
    of the pinhole projection at t, so it is the direction of an infinitesimal up step."""
    up = R[:, :, 1]
    tz = t[:, 2]
    du = K[0, 0] * (up[:, 0] * tz - t[:, 0] * up[:, 2]) / tz**2
    dv = K[1, 1] * (up[:, 1] * tz - t[:, 1] * up[:, 2]) / tz**2
    return np.degrees(np.arctan2(du, -dv))


def box_visible_fraction(mask_pixels: int, R: np.ndarray, t: np.ndarray, s: float, nocs_extents: np.ndarray,
                         K: np.ndarray) -> float:
    """Visible mask pixels / area (px) of the convex hull of the projected 3D box (NaN when
    the box reaches behind the camera)."""
    corners = box_corners(s * np.asarray(nocs_extents)) @ np.asarray(R).T + t
    if np.any(corners[:, 2] <= 1e-6):
        return float("nan")
    uv = (corners @ K.T)[:, :2] / corners[:, 2:3]
    area = cv2.contourArea(cv2.convexHull(uv.astype(np.float32)))
    return float(mask_pixels / area) if area > 0 else float("nan")


INSTANCE_KEYS = ("distance_m", "elevation_deg", "inplane_deg", "diagonal_m", "visible_fraction")
IMAGE_KEYS = ("brightness", "red", "green", "blue", "saturation", "sharpness", "noise")


def image_statistics(rgb: np.ndarray) -> dict[str, float]:
    """Per image: brightness (mean grey, 0-255), mean red/green/blue (0-255), saturation (mean
    HSV S, 0-1), sharpness (variance of the Laplacian of grey), noise (Immerkaer sigma, grey levels)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    mean = rgb.reshape(-1, 3).mean(0)
    return {"brightness": float(grey.mean()), "red": float(mean[0]), "green": float(mean[1]),
            "blue": float(mean[2]), "saturation": float(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 1].mean() / 255.0),
            "sharpness": float(cv2.Laplacian(grey, cv2.CV_64F).var()), "noise": image_noise_sigma(rgb)}


# -- one set ----------------------------------------------------------------------------------
@dataclass
class SetMeasures:
    """Everything measured on one set: per plane window, per hole window, per instance (with
    cls_id), per frame (image statistics), pixel counts, and encoder inputs when asked."""

    name: str
    spec: str
    layout: str
    split: str
    frames_listed: int
    frame_ids: list[str] = field(default_factory=list)
    plane: dict = field(default_factory=lambda: {"distance_m": [], "residual_m": []})
    holes: dict = field(default_factory=lambda: {"distance_m": [], "rate": [], "empty_windows": 0,
                                                  "pixels": 0, "holes": 0, "band_pixels": 0, "band_holes": 0})
    instances: dict = field(default_factory=lambda: {k: [] for k in ("cls_id", *INSTANCE_KEYS, "extents_m")})
    images: dict = field(default_factory=lambda: {k: [] for k in IMAGE_KEYS})
    samples: list = field(default_factory=list)  # encoder input dicts (training.instances contract)
    features: np.ndarray | None = None  # (I, F)
    feature_cls: np.ndarray | None = None  # (I,)

    def finish(self) -> None:
        """Lists of per-frame arrays -> arrays."""
        for d in (self.plane, self.images):
            for k in d:
                d[k] = np.concatenate([np.atleast_1d(np.asarray(v, np.float64)) for v in d[k]]) if d[k] else np.zeros(0)
        for k in ("distance_m", "rate"):
            self.holes[k] = np.concatenate(self.holes[k]) if self.holes[k] else np.zeros(0)
        for k, v in self.instances.items():
            shape = (0, 3) if k == "extents_m" else (0,)
            self.instances[k] = np.array(v, np.int64 if k == "cls_id" else np.float64) if v else np.zeros(shape)


def measure_frame(frame: FrameRecord, cfg: GapConfig, out: SetMeasures) -> None:
    """Add one frame's depth, hole, instance and image measurements to ``out``."""
    depth, mask, K = frame.depth_m, frame.mask, frame.K
    edges = depth_edges(depth, mask, cfg.depth_edge_rel)
    d, r = plane_fit_residuals(depth, cfg.window, cfg.plane_min_valid, exclude=edges)
    out.plane["distance_m"].append(d)
    out.plane["residual_m"].append(r)
    hole = depth <= 0
    band = cv2.dilate(edges.astype(np.uint8), np.ones((2 * cfg.edge_band_px + 1,) * 2, np.uint8)).astype(bool)
    h = out.holes
    h["pixels"] += hole.size
    h["holes"] += int(hole.sum())
    h["band_pixels"] += int(band.sum())
    h["band_holes"] += int((hole & band).sum())
    hd, hr, empty = hole_windows(depth, cfg.hole_window)
    h["distance_m"].append(hd)
    h["rate"].append(hr)
    h["empty_windows"] += empty
    pixels = np.bincount(mask.ravel(), minlength=256)
    inst = out.instances
    for lab in frame.instances:
        n_px = int(pixels[lab.inst_id]) if 0 <= lab.inst_id < 256 else 0
        if n_px == 0:  # not in the mask: the field's loaders drop it too
            continue
        R, t = np.asarray(lab.R, np.float64), np.asarray(lab.t, np.float64)
        inst["cls_id"].append(int(lab.cls_id))
        inst["distance_m"].append(float(np.linalg.norm(t)))
        inst["elevation_deg"].append(float(elevation_deg(R[None], t[None])[0]))
        inst["inplane_deg"].append(float(inplane_deg(R[None], t[None], K)[0]))
        inst["diagonal_m"].append(float(lab.s))
        inst["extents_m"].append(lab.s * np.asarray(lab.nocs_extents, np.float64))
        inst["visible_fraction"].append(box_visible_fraction(n_px, R, t, lab.s, lab.nocs_extents, K))
    if frame.rgb is not None:
        for k, v in image_statistics(frame.rgb).items():
            out.images[k].append(v)


def measure_set(index: DatasetIndex, cfg: GapConfig, rng: np.random.Generator, name: str, spec: str = "",
                n_points: int | None = None, progress: bool = False) -> SetMeasures:
    """Measure the frames of ``index`` drawn by :func:`sample_frames` with ``rng``. With
    ``n_points``, also keep one encoder sample per kept instance (SPD's filters; points drawn
    with a generator seeded by (seed, frame id, instance id), so a frame gives the same
    samples in any report)."""
    out = SetMeasures(name, spec or str(index.root), index.layout, index.split, len(index))
    picks = sample_frames(len(index), cfg.max_frames, rng)
    if progress:
        from tqdm import tqdm

        picks = tqdm(picks, desc=f"gap: measuring {name}", unit="frame")
    for i in picks:
        frame = index.read(int(i))
        out.frame_ids.append(frame.frame_id)
        measure_frame(frame, cfg, out)
        if n_points:
            for inst in extract_instances(frame).instances:
                r = np.random.default_rng(stable_seed("gap", cfg.seed, frame.frame_id, inst.label.inst_id))
                out.samples.append(make_sample(inst, frame.frame_id, n_points, r))
    out.finish()
    return out


# -- learned features -------------------------------------------------------------------------
def gaussian_frechet(mu1: np.ndarray, cov1: np.ndarray, mu2: np.ndarray, cov2: np.ndarray, eps: float = 1e-6) -> float:
    """``||mu1 - mu2||^2 + Tr(S1 + S2 - 2 sqrtm(S1 S2))`` with ``eps`` added to both diagonals
    (keeps rank-deficient covariances of small sets well-posed); the real part of sqrtm."""
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    s1, s2 = np.atleast_2d(cov1).astype(np.float64), np.atleast_2d(cov2).astype(np.float64)
    if s1.shape != s2.shape or s1.shape != (len(mu1), len(mu1)) or mu1.shape != mu2.shape:
        raise ValueError(f"gaussian_frechet: shapes mu {mu1.shape}, {mu2.shape}, cov {s1.shape}, {s2.shape} disagree")
    s1, s2 = s1 + eps * np.eye(len(mu1)), s2 + eps * np.eye(len(mu1))
    covmean = np.real(linalg.sqrtm(s1 @ s2))
    diff = mu1 - mu2
    fd = float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean))
    return max(fd, 0.0)  # rounding can leave -1e-12 for identical sets


def frechet_distance(feats_a: np.ndarray, feats_b: np.ndarray, max_dims: int = 32, eps: float = 1e-6) -> float:
    """Frechet distance between Gaussians fitted to ``feats_a`` (N, F) and ``feats_b`` (M, F),
    after projecting both on the top ``max_dims`` principal axes of the pooled features
    (a lower bound of the full-dimensional distance)."""
    a, b = np.asarray(feats_a, np.float64), np.asarray(feats_b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"frechet_distance needs (N, F) and (M, F) features, got {a.shape} and {b.shape}")
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"frechet_distance needs at least 2 instances per set, got {len(a)} and {len(b)}")
    pooled = np.concatenate([a, b])
    k = min(int(max_dims), a.shape[1], len(pooled) - 1)
    if k < a.shape[1]:
        centre = pooled.mean(0)
        # Principal axes from eigh of the (F, F) covariance: same axes as an SVD of the data,
        # cheaper and steadier in time than a threaded SVD on a busy machine.
        basis = np.linalg.eigh(np.cov(pooled, rowvar=False))[1][:, ::-1][:, :k]
        a, b = (a - centre) @ basis, (b - centre) @ basis
    return gaussian_frechet(a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False), eps)


def encode_samples(model, samples: list[dict], device, batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``(features (I, F) float64, cls_id (I,))`` of encoder samples via ``model.encode``."""
    import torch

    from training.datasets import collate, to_device

    feats, cls = [], []
    with torch.no_grad():
        for k in range(0, len(samples), batch_size):
            batch = to_device(collate(samples[k:k + batch_size]), device)
            feats.append(model.encode(batch).double().cpu().numpy())
            cls.append(batch["cls_id"].cpu().numpy())
    if not feats:
        return np.zeros((0, 0)), np.zeros(0, np.int64)
    return np.concatenate(feats), np.concatenate(cls)


# -- comparisons ------------------------------------------------------------------------------
def describe(x: np.ndarray) -> dict:
    """n, mean, std, median, p5, p95 of the finite values (None when there are none)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"n": 0, "mean": None, "std": None, "median": None, "p5": None, "p95": None}
    p5, med, p95 = np.percentile(x, [5, 50, 95])
    return {"n": int(len(x)), "mean": float(x.mean()), "std": float(x.std()), "median": float(med),
            "p5": float(p5), "p95": float(p95)}


def compare_values(a: np.ndarray, b: np.ndarray) -> dict:
    """``{"A": describe(a), "B": describe(b), "w1": Wasserstein-1 (same unit) or None}``."""
    fa, fb = np.asarray(a, float), np.asarray(b, float)
    fa, fb = fa[np.isfinite(fa)], fb[np.isfinite(fb)]
    w1 = float(stats.wasserstein_distance(fa, fb)) if len(fa) and len(fb) else None
    return {"A": describe(fa), "B": describe(fb), "w1": w1}


def gap_sentence(names: tuple[str, str], a: float | None, b: float | None, *, stat: str, unit: str, fmt: str,
                 more: str, less: str, same: str, abs_tol: float, extra: str = "") -> str:
    """One sentence saying which way the gap points. ``more`` / ``less`` / ``same`` are
    templates with ``{A}`` and ``{B}`` (e.g. "{B}'s objects are farther than {A}'s")."""
    A, B = names
    if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)):
        return f"{stat}: not enough data in {A} or {B} to compare."
    diff = b - a
    if abs(diff) <= max(abs_tol, REL_SAME * max(abs(a), abs(b))):
        head = same
    else:
        head = more if diff > 0 else less
    return f"{head.format(A=A, B=B)}: {stat} {b:{fmt}}{unit} vs {a:{fmt}}{unit}{extra}."


# Per-instance quantity: (title, statistic, unit, fmt, more, less, same, abs_tol, value used)
INSTANCE_SENTENCES = {
    "distance_m": ("Object distance ||t||", "mean distance", " m", ".3f", "{B}'s objects are farther away than {A}'s",
                   "{B}'s objects are closer than {A}'s", "{A} and {B} place objects at about the same distance",
                   0.005, "mean"),
    "elevation_deg": ("Viewing elevation", "mean elevation", " deg", ".1f",
                      "{B} sees objects from higher above than {A}", "{B} sees objects from lower down than {A}",
                      "{A} and {B} see objects from about the same elevation",
                      1.0, "mean"),
    "inplane_deg": ("In-plane rotation", "mean |in-plane angle|", " deg", ".1f",
                    "{B}'s objects are tilted more in the image plane than {A}'s",
                    "{B}'s objects stand more upright in the image than {A}'s",
                    "{A} and {B} tilt objects in the image plane about equally", 1.0, "mean_abs"),
    "diagonal_m": ("Metric size (box diagonal s)", "mean diagonal", " m", ".3f", "{B}'s objects are larger than {A}'s",
                   "{B}'s objects are smaller than {A}'s", "{A} and {B} have objects of about the same size",
                   0.002, "mean"),
    "visible_fraction": ("Visible fraction (mask / projected 3D box)", "mean visible fraction", "", ".3f",
                         "{B}'s objects are less occluded or truncated than {A}'s",
                         "{B}'s objects are more occluded or truncated than {A}'s",
                         "{A} and {B} show about the same visible fraction", 0.01, "mean"),
}
INSTANCE_NOTES = {
    "distance_m": "||t||: metres from the camera centre to the NOCS box centre.",
    "elevation_deg": "90 deg - angle(-ray, object up axis R[:, 1]): 90 = seen from straight above, 0 = from the "
                     "side, negative = from below.",
    "inplane_deg": "Angle of the projected up axis in the image (0 = up the image, clockwise positive); the plot "
                   "shows the signed angle, the table and W1 its absolute value.",
    "diagonal_m": "s, the metric diagonal of the tight box; the extents s * nocs_extents below.",
    "visible_fraction": "Mask pixels / area of the convex hull of the projected 3D box (the files hold no full "
                        "silhouette): exact for boxes, below 1 for rounder shapes even when unoccluded; truncation "
                        "by the image border counts as not visible.",
}
IMAGE_SENTENCES = {
    "brightness": ("mean grey level", "", ".1f", "{B}'s images are brighter than {A}'s",
                   "{B}'s images are darker than {A}'s", "{A} and {B} are about equally bright", 1.0),
    "saturation": ("mean HSV saturation", "", ".3f", "{B}'s images are more saturated than {A}'s",
                   "{B}'s images are less saturated than {A}'s", "{A} and {B} are about equally saturated", 0.01),
    "sharpness": ("mean variance of the Laplacian", "", ".1f", "{B}'s images are sharper than {A}'s",
                  "{B}'s images are blurrier than {A}'s", "{A} and {B} are about equally sharp", 1.0),
    "noise": ("mean Immerkaer noise sigma", " grey levels", ".2f", "{B}'s images are noisier than {A}'s",
              "{B}'s images are cleaner than {A}'s", "{A} and {B} have about the same image noise", 0.02),
}


def _mm(x):
    return None if x is None or not np.isfinite(x) else float(x) * 1000.0


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if len(x) else None


def compare_sets(A: SetMeasures, B: SetMeasures, cfg: GapConfig) -> dict:
    """Every number of the report (``gap.json``) and its sentences, from two measured sets."""
    names = (A.name, B.name)
    edges = cfg.bin_edges()
    lo, hi = edges[0], edges[-1]
    # Numbers are keyed by role ("A", "B"), so gap.json reads the same whatever the names.
    roles = (("A", A), ("B", B))
    res: dict = {"format": "nocsforge-gap", "version": 1, "config": asdict(cfg), "names": {"A": A.name, "B": B.name},
                 "datasets": {}, "bins_m": edges.tolist()}
    for role, S in roles:
        res["datasets"][role] = {"spec": S.spec, "layout": S.layout, "split": S.split,
                                   "frames_listed": S.frames_listed, "frames_measured": len(S.frame_ids),
                                   "instances": int(len(S.instances["cls_id"]))}

    # depth noise vs distance
    dn = {}
    for role, S in roles:
        d, r = S.plane["distance_m"], S.plane["residual_m"]
        med, cnt = binned(d, r, edges, np.median, cfg.min_windows_per_bin)
        inside = (d >= lo) & (d < hi)
        dn[role] = {"median_residual_mm": [_mm(v) for v in med], "windows": cnt.tolist(),
                      "windows_total": int(len(r)), "overall_median_mm": _mm(_median(r[inside]))}
    a_bins, b_bins = (np.array([np.nan if v is None else v for v in dn[r]["median_residual_mm"]]) for r in "AB")
    both = np.isfinite(a_bins) & np.isfinite(b_bins)
    extra = f" (no distance bin with {cfg.min_windows_per_bin}+ windows in both sets)"
    if both.any():
        k = int(np.nanargmax(np.where(both, np.abs(b_bins - a_bins), np.nan)))
        extra = (f"; in {int((both & (b_bins > a_bins)).sum())} of {int(both.sum())} shared distance bins {B.name} is "
                 f"the noisier; largest gap at {edges[k]:g}-{edges[k + 1]:g} m: {b_bins[k]:.2f} vs {a_bins[k]:.2f} mm")
    dn["sentence"] = gap_sentence(names, dn["A"]["overall_median_mm"], dn["B"]["overall_median_mm"],
                                  stat="median plane-fit residual", unit=" mm", fmt=".2f",
                                  more="{B}'s depth is noisier than {A}'s", less="{B}'s depth is cleaner than {A}'s",
                                  same="{A} and {B} have about equally noisy depth", abs_tol=0.1, extra=extra)
    res["depth_noise"] = dn

    # holes
    ho = {}
    for role, S in roles:
        h = S.holes
        rate_bins, cnt = binned(h["distance_m"], h["rate"], edges, np.mean, 1)
        away = h["pixels"] - h["band_pixels"]
        ho[role] = {"overall": h["holes"] / max(h["pixels"], 1),
                      "near_edges": h["band_holes"] / h["band_pixels"] if h["band_pixels"] else None,
                      "away_from_edges": (h["holes"] - h["band_holes"]) / away if away else None,
                      "band_fraction": h["band_pixels"] / max(h["pixels"], 1), "pixels": h["pixels"],
                      "rate_vs_distance": [None if not np.isfinite(v) else float(v) for v in rate_bins],
                      "windows": cnt.tolist(), "empty_windows": h["empty_windows"],
                      "windows_total": int(len(h["rate"]) + h["empty_windows"])}
    pct = lambda v: "n/a" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    ho["sentence"] = gap_sentence(
        names, 100 * ho["A"]["overall"], 100 * ho["B"]["overall"], stat="hole rate overall", unit="%",
        fmt=".1f", more="{B}'s depth has more holes than {A}'s", less="{B}'s depth has fewer holes than {A}'s",
        same="{A} and {B} have about the same hole rate", abs_tol=0.2,
        extra=f"; within {cfg.edge_band_px} px of edges {pct(ho['B']['near_edges'])} vs "
              f"{pct(ho['A']['near_edges'])}, away from them {pct(ho['B']['away_from_edges'])} vs "
              f"{pct(ho['A']['away_from_edges'])}")
    res["holes"] = ho

    # per-instance distributions
    inst = {}
    for key, (title, stat, unit, fmt, more, less, same, tol, value) in INSTANCE_SENTENCES.items():
        per = {}
        for cname, cid in [("all", None)] + [(BY_ID[c].name, c) for c in sorted(set(A.instances["cls_id"]) |
                                                                                   set(B.instances["cls_id"]))]:
            xa, xb = (S.instances[key][S.instances["cls_id"] == cid] if cid else S.instances[key] for S in (A, B))
            if value == "mean_abs":
                xa, xb = np.abs(xa), np.abs(xb)
            per[cname] = compare_values(xa, xb)
        w1 = per["all"]["w1"]
        per["sentence"] = gap_sentence(names, per["all"]["A"]["mean"], per["all"]["B"]["mean"], stat=stat, unit=unit,
                                       fmt=fmt, more=more, less=less, same=same, abs_tol=tol,
                                       extra="" if w1 is None else f" (W1 {w1:{fmt}}{unit})")
        inst[key] = per
    ext = {}
    for cid in sorted(set(A.instances["cls_id"]) | set(B.instances["cls_id"])):
        ext[BY_ID[cid].name] = {role: (S.instances["extents_m"][S.instances["cls_id"] == cid].mean(0).tolist()
                                         if (S.instances["cls_id"] == cid).any() else None) for role, S in roles}
    inst["mean_extents_m"] = ext
    res["instances"] = inst

    # image statistics
    im = {k: compare_values(A.images[k], B.images[k]) for k in IMAGE_KEYS}
    for key, (stat, unit, fmt, more, less, same, tol) in IMAGE_SENTENCES.items():
        c = im[key]
        w1 = c["w1"]
        c["sentence"] = gap_sentence(names, c["A"]["mean"], c["B"]["mean"], stat=stat, unit=unit, fmt=fmt, more=more,
                                     less=less, same=same, abs_tol=tol,
                                     extra="" if w1 is None else f" (W1 {w1:{fmt}})")
    chroma = {}
    for role, S in roles:
        rgb = np.array([[S.images[k].mean() if len(S.images[k]) else np.nan for k in ("red", "green", "blue")]])
        chroma[role] = (rgb / rgb.sum()).ravel()
    d = chroma["B"] - chroma["A"]
    im["chromaticity"] = {r: [float(v) for v in chroma[r]] for r in "AB"}
    if not np.all(np.isfinite(d)):
        im["chromaticity"]["sentence"] = f"colour: not enough images in {A.name} or {B.name} to compare."
    else:
        c = int(np.argmax(np.abs(d)))
        ch = ("red", "green", "blue")[c]
        fmt3 = lambda v: "/".join(f"{x:.3f}" for x in v)  # noqa: E731
        head = (f"{A.name} and {B.name} have about the same colour balance" if abs(d[c]) < 0.005 else
                f"{B.name}'s colour leans {'towards' if d[c] > 0 else 'away from'} {ch} compared with {A.name}")
        im["chromaticity"]["sentence"] = (f"{head}: chromaticity r/g/b {fmt3(chroma['B'])} vs "
                                          f"{fmt3(chroma['A'])}.")
    res["images"] = im
    return res


FD_SPLITS = 5  # random half-splits averaged for the equal-size comparison


def compare_features(A: SetMeasures, B: SetMeasures, cfg: GapConfig, rng: np.random.Generator) -> dict:
    """Frechet distances of the encoder features: overall, per category with at least
    ``fd_min_instances`` per set, and an equal-size check against sampling noise.

    The distance of finite samples is biased upwards by roughly dims / n, so a noise floor
    must come from sets of the same size: over ``FD_SPLITS`` draws (``rng``), A is split in
    halves A1, A2 of h instances and h instances of B are drawn; the means of FD(A1, A2) (the
    floor) and FD(A1, B_h) are compared."""
    fa, fb = A.features, B.features
    if fa is None or fb is None or len(fa) < 2 or len(fb) < 2:
        return {"skipped": f"fewer than 2 encoder instances in {A.name} ({0 if fa is None else len(fa)}) or "
                           f"{B.name} ({0 if fb is None else len(fb)})"}
    fd = lambda x, y: frechet_distance(x, y, cfg.fd_max_dims, cfg.fd_eps)  # noqa: E731
    out = {"feature_dim": int(fa.shape[1]), "dims_used": int(min(cfg.fd_max_dims, fa.shape[1], len(fa) + len(fb) - 1)),
           "instances": {"A": int(len(fa)), "B": int(len(fb))}, "fd": fd(fa, fb), "per_category": {}}
    h = min(len(fa) // 2, len(fb))
    floor = cross = None
    if h >= 2:
        pairs = []
        for _ in range(FD_SPLITS):
            pa, pb = rng.permutation(len(fa)), rng.permutation(len(fb))
            pairs.append((fd(fa[pa[:h]], fa[pa[h:2 * h]]), fd(fa[pa[:h]], fb[pb[:h]])))
        floor, cross = (float(np.mean(v)) for v in zip(*pairs))
    out["half_size"] = h
    out["half_fd_A_A"], out["half_fd_A_B"] = floor, cross
    for cid in sorted(set(A.feature_cls.tolist()) & set(B.feature_cls.tolist())):
        ca, cb = fa[A.feature_cls == cid], fb[B.feature_cls == cid]
        if min(len(ca), len(cb)) >= cfg.fd_min_instances:
            out["per_category"][BY_ID[int(cid)].name] = {"fd": fd(ca, cb), "n": [int(len(ca)), int(len(cb))]}
    head = (f"The trained encoder's features of {B.name}'s instances lie a Frechet distance {out['fd']:.3g} "
            f"from {A.name}'s")
    if floor is None:
        out["sentence"] = head + " (too few instances for a noise floor)."
    else:
        verdict = ("larger than" if cross > 1.5 * floor else "within")
        out["sentence"] = (f"{head}; at {h} instances a side {B.name} is {cross:.3g} from half of {A.name} and the "
                           f"other half of {A.name} {floor:.3g}: the gap is {verdict} sampling noise.")
    return out


# -- plots ------------------------------------------------------------------------------------
def _figure(w: float, h: float, suptitle: bool = False):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # object API: no pyplot global state
    from matplotlib.figure import Figure

    # Fixed margins rather than constrained layout, and legends at a fixed corner: both
    # automatic placements cost more than the measurements of a whole set.
    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.7 / w, right=1 - 0.2 / w, bottom=0.55 / h, top=1 - (0.75 if suptitle else 0.4) / h,
                        wspace=0.35, hspace=0.6)
    return fig


def _hist(ax, a: np.ndarray, b: np.ndarray, names: tuple[str, str], bins: int = 30) -> None:
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    pooled = np.concatenate([a, b])
    if len(pooled) == 0:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    lo, hi = float(pooled.min()), float(pooled.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1e-6, bins + 1)
    for x, name, col in zip((a, b), names, COLOURS):
        if len(x):
            dens, _ = np.histogram(x, edges, density=True)
            ax.stairs(dens, edges, fill=True, alpha=0.35, color=col, label=f"{name} (n={len(x)})")
            ax.stairs(dens, edges, color=col)
    ax.legend(fontsize="x-small", loc="upper right")


def plot_depth(res: dict, path: Path) -> None:
    fig = _figure(10, 3.6)
    ax1, ax2 = fig.subplots(1, 2)
    edges = np.array(res["bins_m"])
    centres = (edges[:-1] + edges[1:]) / 2
    for role, col in zip("AB", COLOURS):
        name = res["names"][role]
        med = np.array([np.nan if v is None else v for v in res["depth_noise"][role]["median_residual_mm"]])
        ax1.plot(centres, med, "o-", color=col, label=name)
        rate = np.array([np.nan if v is None else v for v in res["holes"][role]["rate_vs_distance"]])
        ax2.plot(centres, 100 * rate, "o-", color=col, label=name)
    ax1.set(xlabel="distance (window mean depth), m", ylabel="median plane-fit residual std, mm",
            title="depth noise vs distance")
    ax2.set(xlabel="distance (window median depth), m", ylabel="hole rate, %", title="holes vs distance")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize="small", loc="upper left")
    fig.savefig(path, dpi=90)


def plot_holes(res: dict, path: Path) -> None:
    fig = _figure(5.5, 3.4)
    ax = fig.subplots()
    kinds = ("overall", "near_edges", "away_from_edges")
    x = np.arange(len(kinds))
    for k, (role, col) in enumerate(zip("AB", COLOURS)):
        vals = [100 * (res["holes"][role][kd] or 0.0) for kd in kinds]
        ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, color=col, label=res["names"][role])
    ax.set_xticks(x, ["overall", "near edges", "away from edges"])
    ax.set(ylabel="hole rate, %", title="depth holes")
    ax.legend(fontsize="small", loc="upper left")
    fig.savefig(path, dpi=90)


def plot_instances(A: SetMeasures, B: SetMeasures, key: str, title: str, path: Path) -> None:
    cats = sorted(set(A.instances["cls_id"]) | set(B.instances["cls_id"]))
    panels = [("all", None)] + [(BY_ID[c].name, c) for c in cats]
    cols = min(len(panels), 4)
    rows = int(np.ceil(len(panels) / cols))
    fig = _figure(3.2 * cols, 2.6 * rows, suptitle=True)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, (cname, cid) in zip(axes, panels):
        xa, xb = (S.instances[key][S.instances["cls_id"] == cid] if cid else S.instances[key] for S in (A, B))
        _hist(ax, xa, xb, (A.name, B.name))
        ax.set_title(cname, fontsize="small")
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.savefig(path, dpi=80)


def plot_images(A: SetMeasures, B: SetMeasures, path: Path) -> None:
    fig = _figure(12, 5)
    axes = fig.subplots(2, 4).ravel()
    for ax, key in zip(axes, IMAGE_KEYS):
        _hist(ax, A.images[key], B.images[key], (A.name, B.name), bins=20)
        ax.set_title(key, fontsize="small")
    axes[-1].set_visible(False)
    fig.savefig(path, dpi=80)


# -- report -----------------------------------------------------------------------------------
def _fmt(v, spec: str = ".3g") -> str:
    return "-" if v is None else format(v, spec) if isinstance(v, (int, float)) else str(v)


def _sections(res: dict) -> list[dict]:
    """The report as sections: title, sentence, notes, tables (header, rows), figures."""
    A, B = res["names"]["A"], res["names"]["B"]  # display names; numbers are keyed "A", "B"
    cfg = res["config"]
    secs = []
    edges = res["bins_m"]
    dn, ho = res["depth_noise"], res["holes"]
    rows = [[f"{edges[k]:g}-{edges[k + 1]:g}", _fmt(dn["A"]["median_residual_mm"][k], ".2f"),
             str(dn["A"]["windows"][k]), _fmt(dn["B"]["median_residual_mm"][k], ".2f"), str(dn["B"]["windows"][k])]
            for k in range(len(edges) - 1) if dn["A"]["windows"][k] or dn["B"]["windows"][k]]
    secs.append({"title": "Depth noise vs distance", "sentence": dn["sentence"],
                 "notes": [f"Least-squares planes in {cfg['window']}x{cfg['window']} px windows with "
                           + ("all pixels valid" if cfg["plane_min_valid"] >= 1 else
                              f"at least {100 * cfg['plane_min_valid']:g}% of the pixels valid")
                           + f" and no depth edge or mask border; median "
                           f"of the residual std per bin (bins with fewer than {cfg['min_windows_per_bin']} windows "
                           f"are left out). Windows: {A} {dn['A']['windows_total']}, {B} {dn['B']['windows_total']}."],
                 "tables": [(["distance m", f"{A} mm", f"{A} windows", f"{B} mm", f"{B} windows"], rows)],
                 "figures": ["depth_vs_distance.png"]})
    hrows = [[kd.replace("_", " "), _fmt(None if ho["A"][kd] is None else 100 * ho["A"][kd], ".2f"),
              _fmt(None if ho["B"][kd] is None else 100 * ho["B"][kd], ".2f")]
             for kd in ("overall", "near_edges", "away_from_edges", "band_fraction")]
    hrows.append(["windows without depth", f"{ho['A']['empty_windows']}/{ho['A']['windows_total']}",
                  f"{ho['B']['empty_windows']}/{ho['B']['windows_total']}"])
    secs.append({"title": "Depth holes", "sentence": ho["sentence"],
                 "notes": [f"Near edges: within {cfg['edge_band_px']} px of a depth jump "
                           f"(> {cfg['depth_edge_rel']:g} x depth) or an instance-mask border (band fraction = "
                           f"share of pixels in that band). "
                           f"Vs distance: {cfg['hole_window']} px windows at the median depth of their valid pixels "
                           f"(see the right plot of the depth section)."],
                 "tables": [(["hole rate %", A, B], hrows)], "figures": ["holes.png"]})
    for key, (title, *_rest) in INSTANCE_SENTENCES.items():
        per = res["instances"][key]
        rows = [[c, str(v["A"]["n"]), _fmt(v["A"]["mean"]), str(v["B"]["n"]), _fmt(v["B"]["mean"]), _fmt(v["w1"])]
                for c, v in per.items() if c != "sentence"]
        secs.append({"title": title, "sentence": per["sentence"], "notes": [INSTANCE_NOTES[key]],
                     "tables": [(["category", f"n {A}", f"mean {A}", f"n {B}", f"mean {B}", "W1"], rows)],
                     "figures": [f"instances_{key}.png"]})
        if key == "diagonal_m":
            ext = res["instances"]["mean_extents_m"]
            secs[-1]["tables"].append((["category", f"mean extents {A} m", f"mean extents {B} m"],
                                       [[c, *("-" if v[n] is None else " x ".join(f"{x:.3f}" for x in v[n])
                                              for n in "AB")] for c, v in ext.items()]))
    im = res["images"]
    rows = [[k, _fmt(im[k]["A"]["mean"]), _fmt(im[k]["B"]["mean"]), _fmt(im[k]["w1"])] for k in IMAGE_KEYS]
    secs.append({"title": "Image statistics", "sentence": im["brightness"]["sentence"],
                 "notes": [im[k]["sentence"] for k in ("saturation", "sharpness", "noise")] +
                          [im["chromaticity"]["sentence"]],
                 "tables": [(["statistic", f"mean {A}", f"mean {B}", "W1"], rows)], "figures": ["images.png"]})
    fe = res["features"]
    if "skipped" in fe:
        secs.append({"title": "Learned-feature distance", "sentence": fe["skipped"], "notes": [], "tables": [],
                     "figures": []})
    else:
        rows = [["all", _fmt(fe["fd"]), f"{fe['instances']['A']} / {fe['instances']['B']}"]]
        rows += [[c, _fmt(v["fd"]), f"{v['n'][0]} / {v['n'][1]}"] for c, v in fe["per_category"].items()]
        secs.append({"title": "Learned-feature distance", "sentence": fe["sentence"],
                     "notes": [f"Checkpoint {fe.get('checkpoint')}; features of dimension {fe['feature_dim']} "
                               f"projected on the top {fe['dims_used']} principal axes of both sets pooled "
                               f"(a lower bound of the full distance). Equal-size check ({fe['half_size']} "
                               f"instances a side, mean of {FD_SPLITS} random splits): half of {A} to {B} "
                               f"{_fmt(fe['half_fd_A_B'])}, half of {A} to the other half {_fmt(fe['half_fd_A_A'])}."],
                     "tables": [(["category", "Frechet distance", f"instances {A} / {B}"], rows)], "figures": []})
    return secs


def _header(res: dict) -> list[str]:
    return [f"{res['names'][n]}: {d['spec']} ({d['layout']}, split {d['split']}): {d['frames_measured']} of "
            f"{d['frames_listed']} frames measured, {d['instances']} instances" for n, d in res["datasets"].items()]


def write_markdown(res: dict, secs: list[dict], path: Path) -> None:
    lines = ["# Domain-gap report", ""] + [f"- {h}" for h in _header(res)] + ["", "## Summary", ""]
    lines += [f"- {s['sentence']}" for s in secs] + [""]
    for s in secs:
        lines += [f"## {s['title']}", "", f"**{s['sentence']}**", ""]
        lines += [f"{n}" for n in s["notes"]] + ([""] if s["notes"] else [])
        for head, rows in s["tables"]:
            lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(r) + " |" for r in rows] + [""]
        lines += [f"![{s['title']}]({f})" for f in s["figures"]] + ([""] if s["figures"] else [])
    path.write_text("\n".join(lines))


def write_html(res: dict, secs: list[dict], out: Path, path: Path) -> None:
    e = html.escape
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>Domain-gap report</title><style>"
             "body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;margin:8px 0}"
             "td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}img{max-width:100%}</style></head><body>",
             "<h1>Domain-gap report</h1><ul>" + "".join(f"<li>{e(h)}</li>" for h in _header(res)) + "</ul>",
             "<h2>Summary</h2><ul>" + "".join(f"<li>{e(s['sentence'])}</li>" for s in secs) + "</ul>"]
    for s in secs:
        parts.append(f"<h2>{e(s['title'])}</h2><p><b>{e(s['sentence'])}</b></p>")
        parts += [f"<p>{e(n)}</p>" for n in s["notes"]]
        for head, rows in s["tables"]:
            parts.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr>" +
                         "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows) + "</table>")
        for f in s["figures"]:
            data = base64.b64encode((out / f).read_bytes()).decode()
            parts.append(f"<p><img alt='{e(s['title'])}' src='data:image/png;base64,{data}'></p>")
    parts.append("</body></html>")
    path.write_text("\n".join(parts))


def _jsonable(x):
    """numpy -> Python, NaN / inf -> None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    return x


def write_report(A: SetMeasures, B: SetMeasures, res: dict, out: Path) -> dict[str, Path]:
    """Write the PNGs, ``report.md``, ``report.html`` and ``gap.json`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plot_depth(res, out / "depth_vs_distance.png")
    plot_holes(res, out / "holes.png")
    for key, spec in INSTANCE_SENTENCES.items():
        plot_instances(A, B, key, spec[0], out / f"instances_{key}.png")
    plot_images(A, B, out / "images.png")
    secs = _sections(res)
    res["sentences"] = [s["sentence"] for s in secs]
    paths = {"md": out / "report.md", "html": out / "report.html", "json": out / "gap.json"}
    write_markdown(res, secs, paths["md"])
    write_html(res, secs, out, paths["html"])
    paths["json"].write_text(json.dumps(_jsonable(res), indent=1, allow_nan=False))
    return paths


def gap_report(spec_a: str, spec_b: str, out: Path, cfg: GapConfig, *, names: tuple[str, str] = ("A", "B"),
               checkpoint: str | None = None, device: str = "cpu", depth: str = "auto", cache_dir=None,
               progress: bool = False, timings: dict | None = None) -> dict:
    """Measure both datasets, compare them and write the report; returns the ``gap.json`` dict.
    ``timings``, when given, receives seconds per stage (kept out of ``gap.json``, whose bytes
    depend only on the inputs and the seed)."""
    clock = time.perf_counter
    t0 = clock()
    if names[0] == names[1]:
        raise ValueError(f"the two sets need different names, got {names}")
    indexes = [open_spec(parse_dataset_spec(s), depth=depth, cache_dir=cache_dir) for s in (spec_a, spec_b)]
    model, n_points = None, None
    if checkpoint:
        from training.train import load_checkpoint_model, resolve_device

        dev = resolve_device(device)
        model, train_cfg = load_checkpoint_model(checkpoint, dev)
        n_points = cfg.n_points or int(train_cfg.get("data", {}).get("n_points", 1024))
    sets = [measure_set(ix, cfg, np.random.default_rng(cfg.seed), n, s, n_points, progress)
            for ix, n, s in zip(indexes, names, (spec_a, spec_b))]
    t1 = clock()
    res = compare_sets(*sets, cfg)
    if model is None:
        res["features"] = {"skipped": "Skipped: no --checkpoint given; the learned-feature (Frechet) distance needs a "
                                      "trained encoder (OUT/checkpoint.pt of nocsforge train)."}
    else:
        for S in sets:
            S.features, S.feature_cls = encode_samples(model, S.samples, dev)
        res["features"] = compare_features(*sets, cfg, np.random.default_rng([cfg.seed, 1]))
        res["features"].update(checkpoint=str(checkpoint), n_points=n_points)
    t2 = clock()
    write_report(*sets, res, out)
    if timings is not None:
        timings.update(measure_s=t1 - t0, compare_s=t2 - t1, report_s=clock() - t2)
    return res


# -- CLI --------------------------------------------------------------------------------------
def _bins(text: str) -> tuple[float, float, float]:
    try:
        lo, hi, step = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--distance-bins: expected LO,HI,STEP in metres, got {text!r}") from None
    return lo, hi, step


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``nocsforge gap``."""
    parser.add_argument("a", metavar="A", help=f"first dataset: {SPEC_SYNTAX}; default split val (test for real275)")
    parser.add_argument("b", metavar="B", help="second dataset, same syntax (e.g. the real one)")
    parser.add_argument("--out", type=Path, default=Path("gap_report"), help="output folder (default gap_report/)")
    parser.add_argument("--names", default="A,B", help="names of the two sets in the report (default A,B)")
    parser.add_argument("--max-frames", type=int, default=200,
                        help="frames measured per set, seeded draw (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=None,
                        help="a training checkpoint: adds the Frechet distance of its encoder's features")
    parser.add_argument("--n-points", type=int, default=None,
                        help="encoder points per instance (default: the checkpoint's)")
    parser.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"], help="encoder device")
    parser.add_argument("--depth", default="auto", choices=["auto", "composed", "object_only"])
    parser.add_argument("--cache-dir", default=None, help="readers' cache of recovered poses (CAMERA25 without labels)")
    parser.add_argument("--window", type=int, default=7, help="plane-fit window side, px (default 7)")
    parser.add_argument("--plane-min-valid", type=float, default=1.0,
                        help="fraction of a window's pixels that must have depth (default 1: all)")
    parser.add_argument("--distance-bins", type=_bins, default=(0.3, 2.0, 0.1),
                        help="LO,HI,STEP metres (default 0.3,2.0,0.1)")
    parser.add_argument("--edge-band", type=int, default=3, help="px around depth edges / mask borders (default 3)")
    parser.add_argument("--hole-window", type=int, default=16, help="window side of hole rate vs distance, px")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Run ``nocsforge gap``; 0 on success, 2 on bad input (the message names the file / key)."""
    timings: dict = {}
    try:
        names = tuple(n.strip() for n in args.names.split(","))
        if len(names) != 2 or not all(names):
            raise ValueError(f"--names: expected two comma-separated names, got {args.names!r}")
        cfg = GapConfig(max_frames=args.max_frames, seed=args.seed, window=args.window,
                        plane_min_valid=args.plane_min_valid, distance_bins=args.distance_bins,
                        hole_window=args.hole_window, edge_band_px=args.edge_band, n_points=args.n_points)
        res = gap_report(args.a, args.b, args.out, cfg, names=names, checkpoint=args.checkpoint, device=args.device,
                         depth=args.depth, cache_dir=args.cache_dir, progress=not args.no_progress, timings=timings)
    except (FileNotFoundError, ValueError) as err:
        print(f"nocsforge gap: error: {err}", file=sys.stderr)
        return 2
    frames = sum(d["frames_measured"] for d in res["datasets"].values())
    for s in res["sentences"]:
        print(f"- {s}")
    m = timings["measure_s"]
    print(f"nocsforge gap: measured {frames} frames in {m:.1f} s ({frames / max(m, 1e-9):.1f} frames/s, reading "
          f"included), compared in {timings['compare_s']:.1f} s, wrote the report in {timings['report_s']:.1f} s: "
          f"{args.out / 'report.md'}, {args.out / 'report.html'}, {args.out / 'gap.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge gap", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
