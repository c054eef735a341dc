"""Support-plane detection: find the table top in an RGB-D background from its depth alone.

RANSAC (Fischler and Bolles, 1981) on back-projected pixels, restricted to planes whose
normal lies within ``max_angle_deg`` of an up prior, refined by least squares (total least
squares, the plane through the inliers' centroid normal to their smallest principal axis),
and cut to the largest connected region of inliers. CAMERA25 (Wang et al., CVPR 2019)
placed its objects on planes detected this way in real table-top depth.

Which plane (documented rule): RANSAC is run sequentially, finding up to
``_MAX_CANDIDATES`` planes, each the best-scoring plane of the points the previous ones left;
the score counts inliers weighted toward the image centre (Gaussian, sigma = a quarter of the
image diagonal: a support plane is where the camera looks). A candidate needs at least
``min_inlier_fraction`` of the image's pixels. Candidates with parallel normals (within
10 deg) form families; the family with the highest total score is taken as the horizontal one
(table and floor together outweigh a wall that slipped through the prior). Its winner is the
candidate nearest the camera (smallest ``d``) among those whose inliers cover at least
``_MIN_SUPPORT_AREA_M2`` of metric area (0.05 m^2, a 22 cm square), else its best-scoring
one: a table is nearer than the floor it stands on, even where the floor fills more of the
view, and the top of a box on the table, though nearer still, is too small to be the
support. (A pixel at depth z on a plane at distance d covers ``z^3 / (fx fy d)`` m^2.)

Frames: OpenCV camera frame (x right, y down, z forward), metres.

Hand-written rather than a library RANSAC (Open3D's segment_plane, scikit-learn's
RANSACRegressor; neither is a dependency): those fit one unconstrained plane, while this
needs the up prior, sequential candidates, the choice rule above and the reasons for failing,
and vectorised numpy scoring of all hypotheses at once is fast enough (~25 ms at 640x480).

Products over many points avoid ``@``: multi-threaded BLAS gains nothing on 3-long inner
dimensions and stalls badly when other processes share the cores (4x slower measured on a
2-core machine running other jobs).

Why one module of about 470 lines: it is one algorithm, :func:`detect_support_plane`, and its
named steps (sample grid, RANSAC hypotheses and scoring, candidate choice, refinement, frame
and extent) read in order below it; the :class:`SupportPlane` record comes first.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_MAX_CANDIDATES = 4
_MIN_SUPPORT_AREA_M2 = 0.05  # a nearer plane must be at least this large to win
_PARALLEL_DEG = 10.0  # candidates this close in normal belong to one family (e.g. table, floor)
_SAMPLE_POINTS = 3000  # RANSAC scores hypotheses on about this many pixels (a regular grid)
_BRIDGE_PX = 5  # inlier regions separated by fewer than this many pixels are one region
_NORMAL_TOL_DEG = 35.0  # a sample point supports a plane only if its local normal agrees
_LOCAL_CELLS = 5  # local RANSAC triplets: within +-5 grid cells (~45 px at 640x480)


class NoSupportPlaneError(ValueError):
    """No usable support plane. ``reason`` is one of :data:`NO_PLANE_REASONS`, for counting
    skipped backgrounds by cause."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


NO_PLANE_REASONS = ("too_few_valid_pixels", "no_plane_within_prior", "too_few_inliers")


@dataclass
class SupportPlane:
    """A detected plane ``normal . X + d = 0`` (camera frame, metres).

    normal: (3,) unit, pointing from the plane toward the camera side ("up"); so ``d > 0`` is
        the camera's distance to the plane.
    inlier_mask: (H, W) bool, the inlier pixels of the plane's largest connected region
        (gaps narrower than 5 px, e.g. sensor speckle, do not disconnect it).
    origin: (3,) the point of the plane nearest the centroid of the inliers.
    axes: (2, 3) orthonormal in-plane axes (u, v) with ``u x v = normal``; u is the camera
        x axis projected onto the plane.
    polygon: (P, 2) convex hull of the inliers in (u, v) plane coordinates (metres),
        counter-clockwise.
    """

    normal: np.ndarray
    d: float
    inlier_mask: np.ndarray
    origin: np.ndarray
    axes: np.ndarray
    polygon: np.ndarray

    def to_camera(self, uv: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(N, 3)`` of plane coordinates ``uv`` ``(N, 2)``."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return self.origin + uv @ self.axes

    def to_plane(self, X: np.ndarray) -> np.ndarray:
        """Plane coordinates ``(N, 2)`` of camera-frame points ``X`` ``(N, 3)`` (projected
        onto the plane along its normal)."""
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        return (X - self.origin) @ self.axes.T

    def signed_distance(self, X: np.ndarray) -> np.ndarray:
        """Height ``(N,)`` of camera-frame points ``(N, 3)`` above the plane, metres."""
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        return X @ self.normal + self.d

    def contains(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """``(N,)`` bool: plane points ``uv`` ``(N, 2)`` inside the polygon shrunk by
        ``margin`` metres (the inward offset of a convex polygon is the intersection of its
        edges' half-planes moved inward, so a point is inside iff it is ``margin`` inside
        every edge line)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        p = self.polygon
        if len(p) < 3:
            return np.zeros(len(uv), bool)
        edge = np.roll(p, -1, axis=0) - p
        inward = np.stack([-edge[:, 1], edge[:, 0]], axis=1)  # left normal: inside for CCW
        inward /= np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-15)
        dist = np.einsum("npk,pk->np", uv[:, None, :] - p[None], inward)
        return np.all(dist >= margin, axis=1)


def _check_inputs(depth_m, K, rng, up_prior, max_angle_deg, inlier_threshold_m, iterations, min_inlier_fraction):
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2 or not np.issubdtype(depth_m.dtype, np.floating):
        raise ValueError(
            "detect_support_plane: depth_m must be an (H, W) floating array in metres (0 = invalid), got "
            f"{getattr(depth_m, 'shape', type(depth_m).__name__)} {getattr(depth_m, 'dtype', '')}"
        )
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"detect_support_plane: K must be a (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"detect_support_plane: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    up = np.array([0.0, -1.0, 0.0]) if up_prior is None else np.asarray(up_prior, dtype=np.float64).reshape(-1)
    if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) < 1e-9:
        raise ValueError(f"detect_support_plane: up_prior must be a non-zero 3-vector, got {up_prior!r}")
    if not 0 < max_angle_deg <= 180:
        raise ValueError(f"detect_support_plane: max_angle_deg must lie in (0, 180], got {max_angle_deg}")
    if not inlier_threshold_m > 0:
        raise ValueError(f"detect_support_plane: inlier_threshold_m must be > 0 metres, got {inlier_threshold_m}")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"detect_support_plane: iterations must be an integer >= 1, got {iterations}")
    if not 0 < min_inlier_fraction <= 1:
        raise ValueError(f"detect_support_plane: min_inlier_fraction must lie in (0, 1], got {min_inlier_fraction}")
    return K, up / np.linalg.norm(up)


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane ``(n, d)`` of ``points`` (N, 3), n facing the camera (d > 0)."""
    c = points.mean(0)
    q = points - c
    _, vecs = np.linalg.eigh(np.einsum("ij,ik->jk", q, q))  # einsum: no BLAS threads (see top)
    n = vecs[:, 0]
    d = -float(n @ c)
    if d < 0:
        n, d = -n, -d
    return n, d


def detect_support_plane(
    depth_m: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    up_prior: np.ndarray | None = None,
    max_angle_deg: float = 45.0,
    inlier_threshold_m: float = 0.01,
    iterations: int = 300,
    min_inlier_fraction: float = 0.05,
) -> SupportPlane:
    """Detect the support plane (table top) in a depth image.

    depth_m: (H, W) metres along the optical axis, 0 = invalid. K: (3, 3) OpenCV intrinsics.
    up_prior: (3,) camera-frame direction of "up"; default the camera's up, -y. Note that the
    table normal makes an angle with camera -y equal to how steeply the camera looks down
    (its elevation), so a camera looking down 70 degrees needs ``max_angle_deg > 70``;
    walls facing the camera lie about 90 degrees or more from -y whatever the elevation.
    inlier_threshold_m: |n . X + d| of an inlier. min_inlier_fraction: of the image's pixels.

    Raises :class:`NoSupportPlaneError` with ``reason`` "too_few_valid_pixels",
    "no_plane_within_prior" or "too_few_inliers". See the module docstring for which plane
    wins when several qualify. Deterministic given ``rng``'s state.

    The steps: sample a pixel grid (:func:`_sample_grid`), sequential RANSAC for candidate
    planes (:func:`_ransac_candidates`), the choice among them (:func:`_choose_candidate`),
    least-squares refinement on the largest connected inlier region (:func:`_refine`), then
    the plane's frame and extent (:func:`_plane_frame`, :func:`_extent_polygon`).
    """
    K, up = _check_inputs(depth_m, K, rng, up_prior, max_angle_deg, inlier_threshold_m, iterations, min_inlier_fraction)
    h, w = depth_m.shape
    n_pix = h * w
    valid = np.isfinite(depth_m) & (depth_m > 0)
    n_valid = int(np.count_nonzero(valid))
    need = max(min_inlier_fraction * n_pix, 3.0)
    if n_valid < need:
        raise NoSupportPlaneError(
            "too_few_valid_pixels",
            f"only {n_valid} of {n_pix} pixels have depth; a support plane needs at least {int(np.ceil(need))} "
            f"(min_inlier_fraction={min_inlier_fraction})",
        )
    samples = _sample_grid(depth_m, valid, K)
    candidates = _ransac_candidates(samples, up, rng, max_angle_deg, inlier_threshold_m, int(iterations),
                                    min_inlier_fraction)
    n, d = _choose_candidate(candidates)
    pixels = _Pixels(depth_m, valid, K)
    n, d, mask = _refine(pixels, n, d, inlier_threshold_m)
    angle = np.degrees(np.arccos(np.clip(n @ up, -1, 1)))
    if angle > max_angle_deg:
        raise NoSupportPlaneError(
            "no_plane_within_prior",
            f"the refined plane is {angle:.0f} deg from the up prior; max_angle_deg={max_angle_deg}",
        )
    n_in = int(np.count_nonzero(mask))
    if n_in < min_inlier_fraction * n_pix:
        raise NoSupportPlaneError(
            "too_few_inliers",
            f"the support plane's largest connected region covers {n_in / n_pix:.1%} of the image; "
            f"min_inlier_fraction={min_inlier_fraction}",
        )
    origin, axes = _plane_frame(pixels.points(mask, 2), n, d)
    polygon = _extent_polygon(mask, K, n, d, origin, axes)
    return SupportPlane(normal=n, d=float(d), inlier_mask=mask, origin=origin, axes=axes, polygon=polygon)


# -- step 1: the sample grid --------------------------------------------------------------------

@dataclass
class _Samples:
    """RANSAC's sample points: about _SAMPLE_POINTS pixels with depth on a regular grid.

    pts: (M, 3) camera-frame points; pts_rows: the same (3, M) float32 (products run along
    rows); cell: (M, 2) grid cell of each point; index: grid cell -> point index, -1 where
    the cell has no depth; local_rows: (3, M) float32 local surface normals, ``unknown`` (M,)
    where they cannot be estimated (next to holes); weight: (M,) Gaussian weight toward the
    image centre; pixel_area: (M,) m^2 a point stands for, times the plane distance d.
    """

    pts: np.ndarray
    pts_rows: np.ndarray
    cell: np.ndarray
    index: np.ndarray
    local_rows: np.ndarray
    unknown: np.ndarray
    weight: np.ndarray
    pixel_area: np.ndarray
    n_grid: int


def _sample_grid(depth_m: np.ndarray, valid: np.ndarray, K: np.ndarray) -> _Samples:
    h, w = depth_m.shape
    stride = max(1, int(round(np.sqrt(h * w / _SAMPLE_POINTS))))
    grid_r, grid_c = np.mgrid[stride // 2 : h : stride, stride // 2 : w : stride]
    keep = valid[grid_r, grid_c]
    index = np.full(keep.shape, -1, np.int64)  # grid cell -> sample point
    index[keep] = np.arange(int(keep.sum()))
    cell = np.argwhere(keep)  # (M, 2) grid cell of each sample point, same order
    rows, cols = grid_r[keep], grid_c[keep]
    z = depth_m[rows, cols].astype(np.float64)
    pts = np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], axis=1)
    if len(pts) < 3:
        raise NoSupportPlaneError("too_few_valid_pixels", f"only {len(pts)} sampled pixels have depth")
    # Local surface normals of the sample points (central differences over two grid cells):
    # a point counts for a plane only where its surface is parallel to the plane, else a
    # plane slicing a wall collects the strip of wall it crosses. Unknown normals (next to
    # holes) do not veto.
    grid_pts = np.full(keep.shape + (3,), np.nan)
    grid_pts[keep] = pts
    du = np.full_like(grid_pts, np.nan)
    dv = np.full_like(grid_pts, np.nan)
    du[:, 1:-1] = grid_pts[:, 2:] - grid_pts[:, :-2]
    dv[1:-1] = grid_pts[2:] - grid_pts[:-2]
    local_n = np.cross(du, dv)[keep]
    local_n /= np.linalg.norm(local_n, axis=1, keepdims=True)
    sigma_px = 0.25 * np.hypot(w, h)
    weight = np.exp(-((cols - (w - 1) / 2) ** 2 + (rows - (h - 1) / 2) ** 2) / (2 * sigma_px**2)).astype(np.float32)
    return _Samples(
        pts=pts,
        pts_rows=np.ascontiguousarray(pts.astype(np.float32).T),
        cell=cell,
        index=index,
        local_rows=np.ascontiguousarray(np.nan_to_num(local_n).T.astype(np.float32)),
        unknown=~np.isfinite(local_n).all(1),
        weight=weight,
        pixel_area=(stride * stride * z**3 / (K[0, 0] * K[1, 1])).astype(np.float32),  # m^2, times 1/d
        n_grid=grid_r.size,
    )


# -- step 2: sequential RANSAC ------------------------------------------------------------------

def _hypotheses(s: _Samples, member: np.ndarray, iterations: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Planes ``(normals (k, 3), d (k,))`` through ``iterations`` triplets of the points
    flagged in ``member``: half uniform, half local (the other two points within
    _LOCAL_CELLS grid cells of the first, as NAPSAC does: Myatt et al., BMVC 2002), so a
    plane filling a small part of the image is proposed too. Normals face the camera."""
    pool = np.flatnonzero(member)
    n_h, n_local = iterations, iterations // 2
    first = pool[rng.integers(0, len(pool), n_h)]
    other = pool[rng.integers(0, len(pool), (n_h, 2))]
    off = rng.integers(-_LOCAL_CELLS, _LOCAL_CELLS + 1, (n_local, 2, 2))
    gr = np.clip(s.cell[first[:n_local], 0][:, None] + off[..., 0], 0, s.index.shape[0] - 1)
    gc = np.clip(s.cell[first[:n_local], 1][:, None] + off[..., 1], 0, s.index.shape[1] - 1)
    near = s.index[gr, gc]
    usable = (near >= 0) & member[np.maximum(near, 0)]
    other[:n_local] = np.where(usable, near, other[:n_local])
    a, b, c = s.pts[first], s.pts[other[:, 0]], s.pts[other[:, 1]]
    nrm = np.cross(b - a, c - a)
    norm = np.linalg.norm(nrm, axis=1)
    ok = norm > 1e-12
    nrm = nrm[ok] / norm[ok, None]
    dd = -np.einsum("ij,ij->i", nrm, a[ok])
    flip = dd < 0
    nrm[flip] *= -1
    dd[flip] *= -1
    return nrm, dd


def _inlier_matrix(s: _Samples, nrm: np.ndarray, dd: np.ndarray, threshold: np.float32) -> np.ndarray:
    """(M, k) float32 0/1: sample point i lies within ``threshold`` of plane j and its local
    surface is parallel to it (within _NORMAL_TOL_DEG, or unknown)."""
    cos_normal = np.float32(np.cos(np.deg2rad(_NORMAL_TOL_DEG)))
    nrm = nrm.astype(np.float32)
    res = nrm[:, 0:1] * s.pts_rows[0]
    res += nrm[:, 1:2] * s.pts_rows[1]
    res += nrm[:, 2:3] * s.pts_rows[2]
    res += dd.astype(np.float32)[:, None]
    along = nrm[:, 0:1] * s.local_rows[0]
    along += nrm[:, 1:2] * s.local_rows[1]
    along += nrm[:, 2:3] * s.local_rows[2]
    parallel = (np.abs(along) >= cos_normal) | s.unknown
    return ((res < threshold) & (res > -threshold) & parallel).T.astype(np.float32)


def _ransac_candidates(s: _Samples, up: np.ndarray, rng: np.random.Generator, max_angle_deg: float,
                       inlier_threshold_m: float, iterations: int,
                       min_inlier_fraction: float) -> list[tuple[np.ndarray, float, float, float]]:
    """Up to _MAX_CANDIDATES planes ``(normal, d, area m^2, score)``, each the best-scoring
    plane within the prior of the points the previous ones left. Raises when even the first
    round finds no plane of ``min_inlier_fraction`` within the prior (naming the reason)."""
    thr = np.float32(inlier_threshold_m)
    min_count = min_inlier_fraction * s.n_grid
    cos_max = np.cos(np.deg2rad(max_angle_deg))
    remaining = np.ones(len(s.pts), np.float32)
    candidates: list[tuple[np.ndarray, float, float, float]] = []
    for round_ in range(_MAX_CANDIDATES):
        member = remaining > 0
        if member.sum() < max(min_count, 3):
            break
        nrm, dd = _hypotheses(s, member, iterations, rng)
        prior = nrm @ up >= cos_max
        inl = _inlier_matrix(s, nrm[prior], dd[prior], thr)  # only the planes the prior allows are scored
        if round_ == 0:
            _check_first_round(s, nrm, dd, prior, inl, up, thr, min_count, max_angle_deg, min_inlier_fraction)
        if not prior.any():
            break
        big_enough = np.einsum("i,ij->j", remaining, inl) >= min_count
        if not big_enough.any():
            break
        j = int(np.argmax(np.where(big_enough, np.einsum("i,ij->j", s.weight * remaining, inl), -1.0)))
        live = remaining * inl[:, j]
        n_j, d_j = nrm[prior][j], float(dd[prior][j])
        area = float(np.einsum("i,i->", live, s.pixel_area)) / d_j
        candidates.append((n_j, d_j, area, float(np.einsum("i,i->", live, s.weight))))
        # also clear a band around it, so a slightly tilted copy of it is not found again
        remaining *= np.abs(np.einsum("ij,j->i", s.pts, n_j) + d_j) >= 2 * inlier_threshold_m
    # (round 0 always adds one: its best plane in the prior passed the size check)
    return candidates


def _check_first_round(s: _Samples, nrm, dd, prior, inl, up, thr, min_count, max_angle_deg, min_inlier_fraction) -> None:
    """The first round's best plane within the prior must be large enough; else say whether a
    large plane exists outside the prior (a wall, or too tight a prior) or none at all."""
    best_in_prior = float(inl.sum(0).max()) if prior.any() else 0.0
    if best_in_prior >= min_count:
        return
    counts = _inlier_matrix(s, nrm[~prior], dd[~prior], thr).sum(0) if (~prior).any() else np.zeros(0)
    if counts.size and counts.max() >= min_count:
        best_any = np.flatnonzero(~prior)[int(np.argmax(counts))]
        angle = np.degrees(np.arccos(np.clip(nrm[best_any] @ up, -1, 1)))
        raise NoSupportPlaneError(
            "no_plane_within_prior",
            f"the largest plane ({counts.max() / s.n_grid:.0%} of the image) is {angle:.0f} deg from "
            f"the up prior {np.round(up, 3).tolist()}; max_angle_deg={max_angle_deg}",
        )
    raise NoSupportPlaneError(
        "too_few_inliers",
        f"the best plane within {max_angle_deg} deg of up covers {best_in_prior / s.n_grid:.1%} of the "
        f"image; min_inlier_fraction={min_inlier_fraction}",
    )


# -- step 3: the choice among the candidates ----------------------------------------------------

def _choose_candidate(candidates: list[tuple[np.ndarray, float, float, float]]) -> tuple[np.ndarray, float]:
    """The rule of the module docstring: the family of parallel candidates with the highest
    total score is the horizontal one; its nearest large-enough member wins, else its best."""
    families = [[c for c in candidates if c[0] @ ref[0] >= np.cos(np.deg2rad(_PARALLEL_DEG))] for ref in candidates]
    level = max(families, key=lambda fam: sum(c[3] for c in fam))
    large = [c for c in level if c[2] >= _MIN_SUPPORT_AREA_M2]
    n, d, _, _ = min(large, key=lambda c: c[1]) if large else max(level, key=lambda c: c[3])
    return n, d


# -- step 4: refinement on all pixels -----------------------------------------------------------

class _Pixels:
    """Every pixel of the depth image, for residuals and least-squares fits."""

    def __init__(self, depth_m: np.ndarray, valid: np.ndarray, K: np.ndarray):
        h, w = depth_m.shape
        self.K, self.valid = K, valid
        self.rx = ((np.arange(w) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
        self.ry = ((np.arange(h) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
        self.zf = np.where(valid, depth_m, 0).astype(np.float32)

    def inliers(self, n: np.ndarray, d: float, threshold: float) -> np.ndarray:
        res = self.zf * (np.float32(n[0]) * self.rx + np.float32(n[1]) * self.ry + np.float32(n[2])) + np.float32(d)
        return self.valid & (np.abs(res) < threshold)

    def points(self, mask: np.ndarray, step: int = 1) -> np.ndarray:
        """Camera-frame points of ``mask``'s pixels, every ``step``-th row and column: the
        least-squares fits are as good and four times cheaper with step 2."""
        K = self.K
        r, c = np.nonzero(mask[::step, ::step])
        r, c = r * step, c * step
        zz = self.zf[r, c].astype(np.float64)
        return np.stack([(c - K[0, 2]) * zz / K[0, 0], (r - K[1, 2]) * zz / K[1, 1], zz], axis=1)


def _largest_region(mask: np.ndarray) -> np.ndarray:
    """The largest connected region of ``mask``. Sensor speckle (dropout, noise beyond the
    threshold; dense at grazing angles) must not split one plane into pieces: regions closer
    than _BRIDGE_PX count as connected."""
    bridged = cv2.dilate(mask.view(np.uint8), np.ones((_BRIDGE_PX, _BRIDGE_PX), np.uint8))
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(bridged, connectivity=8)
    if n_lab <= 1:
        return bridged.astype(bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _refine(pixels: _Pixels, n: np.ndarray, d: float, threshold: float) -> tuple[np.ndarray, float, np.ndarray]:
    """Fit to the RANSAC plane's inliers; keep the largest region; refit to it. The region
    barely moves with the refit, so it is found once (connected components are the costly
    step). Returns the plane and its inlier mask within the region."""
    n, d = _fit_plane(pixels.points(pixels.inliers(n, d, threshold), 2))
    region = _largest_region(pixels.inliers(n, d, threshold))
    n, d = _fit_plane(pixels.points(pixels.inliers(n, d, threshold) & region, 2))
    return n, d, pixels.inliers(n, d, threshold) & region


# -- step 5: the plane's frame and extent -------------------------------------------------------

def _plane_frame(inlier_points: np.ndarray, n: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Origin (the plane point nearest the inliers' centroid) and in-plane axes (2, 3): u the
    camera x axis projected onto the plane, v = n x u."""
    centroid = inlier_points.mean(0)
    origin = centroid - (centroid @ n + d) * n
    u_axis = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(u_axis) < 1e-6:  # plane normal along camera x: use z instead
        u_axis = np.array([0.0, 0.0, 1.0]) - n[2] * n
    u_axis /= np.linalg.norm(u_axis)
    v_axis = np.cross(n, u_axis)  # u x v = u x (n x u) = n
    return origin, np.stack([u_axis, v_axis])


def _extent_polygon(mask: np.ndarray, K: np.ndarray, n: np.ndarray, d: float, origin: np.ndarray,
                    axes: np.ndarray) -> np.ndarray:
    """Convex hull (P, 2) of the inliers in plane coordinates, counter-clockwise.

    The image of a plane is a homography of it, and a homography maps the convex hull of
    points in front of the camera to their convex hull: take the hull in pixels and intersect
    its rays with the plane. Cheap: the outer contour of the one connected region holds every
    hull vertex."""
    contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull_px = cv2.convexHull(np.concatenate(contours)).reshape(-1, 2).astype(np.float64)
    rays = np.stack([(hull_px[:, 0] - K[0, 2]) / K[0, 0], (hull_px[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(hull_px))], 1)
    t = -d / (rays @ n)
    hull_uv = ((rays * t[:, None]) - origin) @ axes.T
    hull_uv = cv2.convexHull(hull_uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    area2 = np.sum(hull_uv[:, 0] * np.roll(hull_uv[:, 1], -1) - np.roll(hull_uv[:, 0], -1) * hull_uv[:, 1])
    if area2 < 0:
        hull_uv = hull_uv[::-1].copy()
    return hull_uv
