"""A mesh's canonical frame found from its geometry (``up: auto``), and the canonical-frame check.

NOCS frame (Wang et al., CVPR 2019): +y up, front -z. For the rotationally symmetric categories
(bottle, bowl, can, and a mug's body) up is the symmetry axis; bowls and mugs open upwards, a
bottle's neck points up, and a mug's handle is turned to +x (the side of the built-in mugs and
of the NOCS ``obj_models`` mugs). For the others (camera, laptop, distractors) up is the normal
of trimesh's most probable stable resting pose and front comes from the folder's ``front``.

No library finds a symmetry axis of a surface, so this is hand-written: the surface is sampled
by area; for each candidate axis (the three principal axes of the samples and the three
coordinate axes) the samples are binned by height along it and by angle about it, a circle
centre shared by all heights is fitted to the outermost sample of every (height, angle) cell
(a Kasa fit, trimmed of the cells far from their height's median radius, e.g. a handle), and
the axis scores the median relative deviation of those outermost radii from their height's
median. A solid of revolution scores about 0 about its axis; about any other axis its sections
are not round. The best axis within ``SNAP_DEG`` of a coordinate axis is snapped to it (scans
are mostly axis-aligned, in some convention).

Real objects of a symmetric category are often not round (squeeze and dressing bottles,
shampoo bottles with elliptical sections; NOCS still treats the category as symmetric). When
the best axis is not round (score above ``ROUND_TOL``), ``up: auto`` takes the long axis of
an elongated mesh (largest principal extent at least ``ELONGATION`` times the next) with the
category's end rule, or else the normal of a flat base, and the front from the widest face
(NOCS x along the widest horizontal extent, so the broad side faces -z); the sign along x is
the one that makes the third moment positive, so the frame is repeatable. The canonical-frame
check (:func:`frame_check`) is then a measure, recorded with the mesh (roundness, the axis'
angle from y, what decided), and a gate only when nothing settles the axis.

It lives in ``nocsforge_core`` (pure geometry: numpy and trimesh) because two layers orient
models with it: mesh folders (``datagen.assets.mesh_clean``) and the BOP reader
(``nocsforge_readers.bop_models``), which sits below datagen.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from nocsforge_core.categories import NOCS, CategorySet

SYMMETRIC = ("bottle", "bowl", "can", "mug")  # of the NOCS set (mug: its body)
SNAP_DEG = 4.0
ROUND_TOL = 0.04  # the canonical-frame check: median radial deviation about y, relative
EXTENT_TOL = 0.08  # ... and |x extent - z extent| / max of the two (the body's, for mugs)
ELONGATION = 1.15  # a long axis: largest principal extent / the next, at least
LONG_AXIS_DEG = 20.0  # a non-round mesh is upright when its long axis is this close to y
FLAT_BASE_AREA = 0.06  # a flat base: this share of the area faces down (within 10 degrees) at the bottom
_N_SAMPLES, _N_BINS, _N_SECTORS = 6000, 10, 24


@dataclass(frozen=True)
class OrientRule:
    """How ``up: auto`` orients a category's meshes and whether the canonical-frame check
    applies: ``orient`` (``neck_up``, ``opening_up``, ``heavier_down``: a symmetry axis, see
    :func:`auto_symmetric`; ``resting``: :func:`auto_resting`), ``symmetric`` (round about y:
    continuous symmetry or the mug rule) and ``handle`` (the mug rule: the handle is turned to
    +x and left out of the roundness check)."""

    orient: str = "resting"
    symmetric: bool = False
    handle: bool = False

    @classmethod
    def of(cls, category: str, cats: CategorySet = NOCS) -> "OrientRule":
        """The rule of a category of ``cats`` (a distractor or unknown name: resting)."""
        c = cats.by_name.get(category)
        if c is None:
            return cls()
        kind = c.symmetry.kind
        return cls(c.orientation_rule, kind in ("continuous_y", "mug_rule"), kind == "mug_rule")

    def key(self) -> list:
        return [self.orient, self.symmetric, self.handle]


@dataclass
class Orientation:
    """A rotation (3, 3) taking source coordinates to the NOCS axes, and how it was found."""

    R: np.ndarray
    up: list[float]  # the source's up, in source coordinates (unit)
    front: list[float]  # the source's front
    how: str  # "auto" (geometry), "stable_pose", "folder", "override"
    handle_found: bool | None = None
    detail: str = ""


def samples(vertices: np.ndarray, faces: np.ndarray, n: int = _N_SAMPLES) -> np.ndarray:
    """Area-weighted surface samples, seeded (the result must be the same every run)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=np.random.default_rng(0))
    return np.asarray(pts, np.float64)


def _basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, h)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


@dataclass
class Profile:
    """The samples about one axis: height, radius from the fitted axis line, angle, score."""

    score: float
    height: np.ndarray
    radius: np.ndarray
    xy: np.ndarray  # offsets from the axis line, in the axis' (u, v) basis
    body_r: np.ndarray  # per sample: its height bin's median outermost radius


def _outer_radii(xy: np.ndarray, b: np.ndarray, centre: np.ndarray):
    """About the axis line through ``centre``: offsets ``d`` (N, 2), radii ``r`` (N,), the
    index of the outermost sample of each (height bin, angle sector) cell, and each height
    bin's median outermost radius (NaN for a bin with under half its sectors occupied)."""
    d = xy - centre
    r = np.hypot(d[:, 0], d[:, 1])
    s = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * _N_SECTORS).astype(int) % _N_SECTORS
    cell = b * _N_SECTORS + s
    order = np.lexsort((r, cell))
    idx = order[np.r_[cell[order][1:] != cell[order][:-1], True]]  # outermost of each cell
    med = np.full(_N_BINS, np.nan)
    for k in range(_N_BINS):
        rk = r[idx][b[idx] == k]
        if len(rk) >= _N_SECTORS // 2:
            med[k] = np.median(rk)
    return d, r, idx, med


def profile(pts: np.ndarray, a: np.ndarray) -> Profile:
    """Roundness of the samples ``pts`` (N, 3) about the axis direction ``a`` (module docstring)."""
    a = a / np.linalg.norm(a)
    u, v = _basis(a)
    h = pts @ a
    xy = np.stack([pts @ u, pts @ v], 1)
    lo, hi = h.min(), h.max()
    b = np.clip(((h - lo) / max(hi - lo, 1e-12) * _N_BINS).astype(int), 0, _N_BINS - 1)
    centre = (xy.min(0) + xy.max(0)) / 2
    for _ in range(4):
        d, r, idx, med = _outer_radii(xy, b, centre)
        mb = med[b[idx]]
        ok = np.isfinite(mb) & (np.abs(r[idx] - mb) <= 0.15 * mb)
        if ok.sum() < 12:
            break
        p, col = xy[idx[ok]], np.unique(b[idx[ok]], return_inverse=True)[1]
        A = np.zeros((len(p), 2 + col.max() + 1))
        A[:, :2] = 2 * p
        A[np.arange(len(p)), 2 + col] = 1.0
        sol, *_ = np.linalg.lstsq(A, (p ** 2).sum(1), rcond=None)
        if np.linalg.norm(sol[:2] - centre) < 1e-7:
            centre = sol[:2]
            break
        centre = sol[:2]
    d, r, idx, med = _outer_radii(xy, b, centre)
    mb = med[b[idx]]
    good = np.isfinite(mb) & (mb > 1e-9)
    # Bins with too few occupied sectors (an off-centre axis, a thin plate seen edge-on) count
    # as not round at all.
    dev = np.where(good, np.abs(r[idx] - mb) / np.where(good, mb, 1.0), 1.0)
    score = float(np.median(dev)) if len(dev) else 1.0
    return Profile(score, h, r, d, np.nan_to_num(med[b], nan=0.0))


def symmetry_axis(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """The best symmetry axis of samples ``pts`` (unit, sign arbitrary) and its score."""
    c = pts - pts.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)
    cands = [vecs[:, i] for i in range(3)] + [np.eye(3)[i] for i in range(3)]
    scores = [profile(pts, a).score for a in cands]
    best = int(np.argmin(scores))
    a = cands[best] / np.linalg.norm(cands[best])
    k = int(np.argmax(np.abs(a)))
    if np.degrees(np.arccos(min(abs(a[k]), 1.0))) <= SNAP_DEG:
        a = np.eye(3)[k] * np.sign(a[k])
    return a, float(scores[best])


def _end_fractions(p: Profile, slab: float = 0.06) -> tuple[float, float]:
    """Fraction of samples near the axis (radius < 0.6 of the largest) in the bottom and top
    slabs: a closed end (a floor) has many, an open rim none."""
    lo, hi = p.height.min(), p.height.max()
    rmax = float(p.body_r.max()) or p.radius.max()  # the body's, not a handle's
    out = []
    for sel in (p.height <= lo + slab * (hi - lo), p.height >= hi - slab * (hi - lo)):
        out.append(float((p.radius[sel] < 0.6 * rmax).mean()) if sel.any() else 0.0)
    return out[0], out[1]


def _end_radii(p: Profile, slab: float = 0.15) -> tuple[float, float]:
    lo, hi = p.height.min(), p.height.max()
    bot, top = p.height <= lo + slab * (hi - lo), p.height >= hi - slab * (hi - lo)
    return float(np.percentile(p.radius[bot], 90)), float(np.percentile(p.radius[top], 90))


def _rotation_to_y(a: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit ``a`` to +y (Rodrigues); a half turn about x for -y."""
    y = np.array([0.0, 1.0, 0.0])
    v, c = np.cross(a, y), float(a @ y)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + vx + vx @ vx / (1 + c)
    return np.round(R, 12)


def _rot_y(phi: float) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def frame_from_axes(up: np.ndarray, front: np.ndarray) -> np.ndarray:
    """Rotation whose rows are the NOCS axes in source coordinates: y = up, z = -front."""
    y = up / np.linalg.norm(up)
    z = -(front - (front @ y) * y)
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z])


def _snap(a: np.ndarray, deg: float) -> np.ndarray:
    k = int(np.argmax(np.abs(a)))
    return np.eye(3)[k] * np.sign(a[k]) if np.degrees(np.arccos(min(abs(a[k]), 1.0))) <= deg else a


def _principal(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes (rows, largest extent first) and their extents of samples ``pts``."""
    c = pts - pts.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)
    axes = vecs.T[::-1]
    ext = np.ptp(c @ axes.T, axis=0)
    order = np.argsort(-ext)
    return axes[order], ext[order]


def long_axis(pts: np.ndarray) -> np.ndarray | None:
    """The long axis (unit, sign arbitrary) of an elongated sample set, None when the largest
    principal extent is under ``ELONGATION`` times the next."""
    axes, ext = _principal(pts)
    return axes[0] if ext[0] >= ELONGATION * ext[1] else None


def flat_base(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """The outward normal (unit) of the largest flat face region of the convex hull when it
    holds at least ``FLAT_BASE_AREA`` of the hull's area (a base the object stands on)."""
    hull = trimesh.Trimesh(vertices, faces, process=False).convex_hull
    n, area = hull.face_normals, hull.area_faces
    best, best_area = None, 0.0
    for k in np.argsort(-area)[:32]:
        same = (n @ n[k]) > np.cos(np.radians(10))
        if area[same].sum() > best_area:
            best, best_area = n[k], float(area[same].sum())
    return None if best is None or best_area < FLAT_BASE_AREA * hull.area else best / np.linalg.norm(best)


def widest_face_rotation(pts_y: np.ndarray) -> np.ndarray:
    """A rotation about y (3, 3) turning the widest horizontal extent of ``pts_y`` (already
    y-up) onto NOCS x, with the third moment along x positive (module docstring)."""
    xz = pts_y[:, [0, 2]] - pts_y[:, [0, 2]].mean(0)
    _, vecs = np.linalg.eigh(xz.T @ xz)
    major = vecs[:, -1]
    if np.sum((xz @ major) ** 3) < 0:
        major = -major
    phi = np.arctan2(major[1], major[0])  # angle of the major axis from +x toward +z
    return _rot_y(phi)


def _settle_up(pts: np.ndarray, vertices: np.ndarray, faces: np.ndarray, rule: OrientRule):
    """(up direction, how) of a non-round mesh: its long axis or its flat base; None if neither."""
    a = long_axis(pts)
    if a is not None:
        return a, "long axis"
    n = flat_base(vertices, faces)
    if n is not None:
        return -n, "flat base"
    return None, ""


def auto_symmetric(vertices: np.ndarray, faces: np.ndarray, rule: OrientRule | str) -> Orientation:
    """``up: auto`` for bottle / bowl / can / mug, or any category of a rule with a symmetry
    axis (module docstring); ``rule`` may be a NOCS category name. A mesh round about no axis
    takes its long axis or flat base and its widest face (module docstring); ValueError when
    neither is found."""
    rule = OrientRule.of(rule) if isinstance(rule, str) else rule
    pts = samples(vertices, faces)
    a, score = symmetry_axis(pts)
    # A handle the trimmed circle fit does not fully drop adds spread (a round mug measured
    # 0.042 in one of 12 axis conventions): such a rule gets half as much again before its
    # mesh counts as not round, since taking the long axis would lay a mug on its side.
    if score > ROUND_TOL * (1.5 if rule.handle else 1.0):
        return _auto_not_round(vertices, faces, pts, rule, score)
    p = profile(pts, a)
    detail = f"axis score {score:.3f}"
    if rule.orient == "opening_up":
        bottom, top = _end_fractions(p)
        flip = top > bottom + 0.05  # the top end is the closed one: the opening is at -a
        detail += f", closed-end fractions {bottom:.2f}/{top:.2f}"
    elif rule.orient == "neck_up":
        rb, rt = _end_radii(p)
        flip = rt > rb  # the neck (narrower end) goes up
        detail += f", end radii {rb:.3f}/{rt:.3f}"
    else:  # a can's ends look alike: the heavier half (labels, rims) goes down
        mid = (p.height.min() + p.height.max()) / 2
        flip = float((p.height > mid).mean()) > 0.55
    a = -a if flip else a
    R = _rotation_to_y(a)
    handle = None
    if rule.handle:
        q = profile(pts @ R.T, np.array([0.0, 1.0, 0.0]))
        out = q.radius > 1.12 * np.maximum(q.body_r, 1e-9)
        handle = bool(out.sum() >= 0.01 * len(out))
        if handle:
            u, v = _basis(np.array([0.0, 1.0, 0.0]))  # q.xy is in this (u, v) basis
            d = q.xy[out].mean(0)
            direction = d[0] * u + d[1] * v  # NOCS x-z offset of the handle from the axis
            phi = np.arctan2(direction[2], direction[0])  # angle from +x toward +z
            R = _rot_y(phi) @ R  # turns the handle onto +x
    up = a
    front = -R[2]  # NOCS -z in source coordinates
    return Orientation(R, up.tolist(), front.tolist(), "auto", handle, detail)


def _auto_not_round(vertices, faces, pts, rule: OrientRule, score: float) -> Orientation:
    a, how = _settle_up(pts, vertices, faces, rule)
    if a is None:
        raise ValueError(f"not round about any axis (best spread {score:.3f} > {ROUND_TOL}), not elongated and "
                         f"without a flat base: no up found (give up / front, or a per-file override)")
    a = _snap(a / np.linalg.norm(a), SNAP_DEG)
    if how == "long axis":  # which end is up: the category's end rule, as for round meshes
        p = profile(pts, a)
        if rule.orient == "neck_up":
            rb, rt = _end_radii(p)
            flip = rt > rb
        elif rule.orient == "opening_up":
            bottom, top = _end_fractions(p)
            flip = top > bottom + 0.05
        else:
            mid = (p.height.min() + p.height.max()) / 2
            flip = float((p.height > mid).mean()) > 0.55
        a = -a if flip else a
    R = _rotation_to_y(a)
    R = widest_face_rotation(pts @ R.T) @ R
    detail = f"not round (axis score {score:.3f} > {ROUND_TOL}): up from the {how}, front from the widest face"
    return Orientation(R, a.tolist(), (-R[2]).tolist(), f"auto ({how})", None, detail)


def auto_resting(vertices: np.ndarray, faces: np.ndarray, front: np.ndarray) -> Orientation:
    """``up: auto`` for the other categories: up from trimesh's most probable stable pose;
    front: ``front`` made perpendicular to it (the first of -z, +x, -y, +z, -x, +y that is
    not parallel when ``front`` is)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    hull = mesh.convex_hull
    transforms, probs = trimesh.poses.compute_stable_poses(hull, n_samples=1, threshold=0.0)
    # Of the likely poses, the one resting on the most real surface: the hull face an open
    # laptop "rests" on (lid top edge to base front edge) touches the table along two lines.
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    tol = 0.005 * float(np.linalg.norm(np.ptp(vertices, 0)))
    best, best_key = 0, None
    for i in np.argsort(-np.asarray(probs))[:8]:
        z = tri @ np.asarray(transforms[i])[:3, :3].T[:, 2] + transforms[i][2, 3]
        contact = float(area[(z < z.min() + tol).all(1)].sum()) if len(z) else 0.0
        key = (contact / max(area.sum(), 1e-30) * float(probs[i]), float(probs[i]))
        if best_key is None or key > best_key:
            best, best_key = int(i), key
    T = transforms[best]
    up = _snap(np.asarray(T[:3, :3]).T @ np.array([0.0, 0.0, 1.0]), 10.0)
    how, f = "stable_pose", np.asarray(front, np.float64)
    if abs(f @ up) > 0.9:
        for cand in ((0, 0, -1), (1, 0, 0), (0, -1, 0), (0, 0, 1), (-1, 0, 0), (0, 1, 0)):
            if abs(np.asarray(cand) @ up) < 0.5:
                f = np.asarray(cand, np.float64)
                break
        how = "stable_pose (front fallback)"
    R = frame_from_axes(up, f)
    return Orientation(R, up.tolist(), (-R[2]).tolist(), how, None,
                       f"pose probability {float(probs[best]):.2f}, contact x probability {best_key[0]:.3f}")


def frame_measures(vertices: np.ndarray, faces: np.ndarray, handle_faces: np.ndarray | None = None) -> dict:
    """How round a normalised mesh (NOCS frame) is about y and how far its axes are from y:
    ``roundness`` (the radial spread about y, 0 for a solid of revolution), ``xz_ratio``
    (smaller / larger x-z extent of the body), ``axis_from_y_deg`` (its best symmetry axis),
    ``long_axis_from_y_deg`` (its long axis, None when not elongated)."""
    body = faces if handle_faces is None or not np.any(handle_faces) else faces[~np.asarray(handle_faces, bool)]
    pts = samples(vertices, body)
    y = np.array([0.0, 1.0, 0.0])
    a, _ = symmetry_axis(pts)
    la = long_axis(pts)
    used = vertices[np.unique(body)]
    ex, ez = np.ptp(used[:, 0]), np.ptp(used[:, 2])
    deg = lambda v: round(float(np.degrees(np.arccos(min(abs(float(v @ y)), 1.0)))), 2)  # noqa: E731
    return {"roundness": round(profile(pts, y).score, 4), "xz_ratio": round(float(min(ex, ez) / max(ex, ez, 1e-12)), 4),
            "axis_from_y_deg": deg(a), "long_axis_from_y_deg": None if la is None else deg(la)}


def frame_check(vertices: np.ndarray, faces: np.ndarray, rule: OrientRule | str,
                handle_faces: np.ndarray | None = None, up_from: str = "folder") -> tuple[str | None, dict]:
    """The canonical-frame check as a measure: (why the mesh must be skipped or None, the
    measures of :func:`frame_measures` with ``frame_check``: what decided). A round mesh passes
    (``round``); a non-round one passes when a per-file override gave its up (``override``),
    when ``up: auto`` settled it from the long axis or base (``auto``), or when its long axis
    lies within ``LONG_AXIS_DEG`` of y (``long axis on y``, a folder's up agreeing with the
    geometry); otherwise it is lying down or has no axis and is skipped."""
    rule = OrientRule.of(rule) if isinstance(rule, str) else rule
    if not rule.symmetric:
        return None, {}
    why = check_canonical(vertices, faces, rule, handle_faces)
    m = frame_measures(vertices, faces, handle_faces)
    if why is None:
        return None, {**m, "frame_check": "round"}
    if up_from == "override":
        return None, {**m, "frame_check": f"override (measured: {why})"}
    if up_from.startswith("auto"):
        return None, {**m, "frame_check": f"auto (measured: {why})"}
    if m["long_axis_from_y_deg"] is not None and m["long_axis_from_y_deg"] <= LONG_AXIS_DEG:
        return None, {**m, "frame_check": f"long axis on y (measured: {why})"}
    return why, {**m, "frame_check": "failed"}


def check_canonical(vertices: np.ndarray, faces: np.ndarray, rule: OrientRule | str,
                    handle_faces: np.ndarray | None = None) -> str | None:
    """The canonical-frame check of a normalised mesh (NOCS frame): None when it passes, else
    why not. Symmetric categories: the radial spread about y (median relative deviation of the
    outermost radius, a fitted vertical axis) below ``ROUND_TOL`` and the x / z extents of the
    body (a mug without its handle faces) equal within ``EXTENT_TOL``. Other categories: none.
    ``rule``: the category's :class:`OrientRule` or a NOCS category name."""
    rule = OrientRule.of(rule) if isinstance(rule, str) else rule
    if not rule.symmetric:
        return None
    body = faces if handle_faces is None or not np.any(handle_faces) else faces[~np.asarray(handle_faces, bool)]
    pts = samples(vertices, body)
    score = profile(pts, np.array([0.0, 1.0, 0.0])).score
    if score > ROUND_TOL:
        return f"not round about NOCS y: radial spread {score:.3f} > {ROUND_TOL} (symmetry axis elsewhere?)"
    if not rule.handle or (handle_faces is not None and np.any(handle_faces)):
        used = vertices[np.unique(body)]
        ex, ez = np.ptp(used[:, 0]), np.ptp(used[:, 2])
        if abs(ex - ez) > EXTENT_TOL * max(ex, ez):
            return f"x / z extents {ex:.3f} / {ez:.3f} differ by more than {EXTENT_TOL:.0%}"
    return None


# -- axes given by name (mesh folders' up / front, per-file overrides, BOP category maps) --

AXES: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}


def canonical_rotation(up: str, front: str) -> np.ndarray:
    """(3, 3) rotation taking the source's ``up`` axis to NOCS +y and ``front`` to NOCS -z.

    up, front: one of ``+x -x +y -y +z -z``, perpendicular. Always a proper rotation (det +1):
    a mirror would turn a mug's handle to the other side, so it is not expressible here.
    """
    for name, ax in (("up", up), ("front", front)):
        if ax not in AXES:
            raise ValueError(f"{name} axis {ax!r} is not one of {list(AXES)}")
    u, f = np.array(AXES[up]), np.array(AXES[front])
    if abs(u @ f) > 0.5:
        raise ValueError(f"up {up!r} and front {front!r} must be perpendicular axes")
    # Rows are the NOCS axes written in source coordinates: y = up, z = -front, x = y cross z.
    y, z = u, -f
    return np.stack([np.cross(y, z), y, z])


def orientation(vertices, faces, up: str, front: str, rule: "OrientRule | str"):
    """The rotation to NOCS and what it records: ``up`` / ``front`` given as axes (an ``up`` along
    ``front`` takes the first perpendicular of -z, +x, -y, +z, -x, +y as front), or "auto"
    (:func:`auto_symmetric` for a category whose ``rule`` orients by a symmetry axis, else
    :func:`auto_resting`). ``rule``: an :class:`OrientRule` or a NOCS category name.
    ``vertices``: centred, unit diagonal (the scale the thresholds assume)."""
    rule = OrientRule.of(rule) if isinstance(rule, str) else rule
    if up != "auto":
        f = "-z" if front == "auto" else front
        if abs(np.dot(AXES[up], AXES[f])) > 0.5:  # e.g. an override's up along the folder's front
            f = next(a for a in ("-z", "+x", "-y", "+z", "-x", "+y") if abs(np.dot(AXES[up], AXES[a])) < 0.5)
        R = canonical_rotation(up, f)
        return Orientation(R, list(AXES[up]), list(AXES[f]), "given")
    if rule.orient != "resting":
        return auto_symmetric(vertices, faces, rule)
    return auto_resting(vertices, faces, np.array(AXES["-z" if front == "auto" else front]))
