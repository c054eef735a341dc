"""Building blocks of the built-in procedural meshes: closed shells with outward faces and
RGBA vertex colours, and the 2-D profile tools that shape them.

Every part is built in the NOCS axis convention (+y up, front -z, see
:mod:`nocsforge_core.geometry`) but in free "build units"; :func:`assemble` concatenates the shells
and applies the NOCS normalisation of Wang et al. (CVPR 2019): tight box centred at the
origin, space diagonal 1. Shells may overlap (a handle sunk into a mug wall): each one is
watertight on its own, so no boolean union is needed.

Revolution angle ``theta`` (radians) puts a profile point of radius r at
``(r cos theta, y, r sin theta)``: theta = 0 faces +x, theta = 3 pi / 2 faces the front (-z).

Why one module of about 500 lines: it is a toolbox of some thirty small functions (colours,
profiles, shells, label designs) that every family calls as ``mp.<name>``, in the order a
part is built; split, each family would import from three modules instead of one.
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

FRONT_THETA = 1.5 * np.pi  # revolution angle of the -z (front) direction


@dataclass
class Part:
    """One closed shell.

    vertices: (V, 3) float64, build units. faces: (F, 3) int64, counter-clockwise seen from
    outside. colours: (V, 4) uint8 RGBA. name: what it is ("body", "handle", "lens", ...).
    """

    vertices: np.ndarray
    faces: np.ndarray
    colours: np.ndarray
    name: str = "body"

    def moved(self, R: np.ndarray | None = None, t=None, scale=None) -> "Part":
        """Scaled per axis (3,), then turned by R (3, 3), then translated (3,); faces are
        re-wound after a reflection so they stay outward."""
        v, f = self.vertices, self.faces
        if scale is not None:
            s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,))
            v = v * s
            if np.prod(np.sign(s)) < 0:  # a reflection turns the shell inside out
                f = f[:, ::-1]
        if R is not None:
            R = np.asarray(R, dtype=np.float64)
            v = v @ R.T
            if np.linalg.det(R) < 0:
                f = f[:, ::-1]
        if t is not None:
            v = v + np.asarray(t, dtype=np.float64)
        return Part(v, f, self.colours, self.name)


# --- colours ----------------------------------------------------------------------------


def rgba(rgb, alpha: int = 255) -> np.ndarray:
    """(4,) uint8 from an RGB triple of floats in [0, 1]."""
    c = np.clip(np.asarray(rgb, dtype=np.float64)[:3], 0.0, 1.0)
    return np.append(np.round(c * 255.0), alpha).astype(np.uint8)


def hsv(h: float, s: float, v: float) -> np.ndarray:
    """(4,) uint8 RGBA from hue (wraps), saturation and value in [0, 1]."""
    return rgba(colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1))))


def jitter(rng: np.random.Generator, colour: np.ndarray, amount: float = 0.05) -> np.ndarray:
    """The colour with each RGB channel moved by up to +-amount (of full scale)."""
    c = colour[:3].astype(np.float64) / 255.0 + rng.uniform(-amount, amount, 3)
    return rgba(c, int(colour[3]))


def fill(colour, n: int) -> np.ndarray:
    """(n, 4) uint8: one RGBA colour repeated, or an (n, 4) array passed through."""
    c = np.asarray(colour, dtype=np.uint8)
    return np.ascontiguousarray(np.broadcast_to(c, (n, 4)) if c.ndim == 1 else c)


# --- 2-D profiles (r, y) ----------------------------------------------------------------


def clean(poly: np.ndarray, tags: np.ndarray | None = None, tol: float = 1e-9):
    """Drop points that repeat their predecessor (zero-length segments make degenerate faces)."""
    p = np.asarray(poly, dtype=np.float64)
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > tol
    return (p[keep], None if tags is None else np.asarray(tags)[keep])


def fillet(points, setbacks, n_arc=8) -> np.ndarray:
    """Round the interior corners of a polyline with quadratic Bezier arcs.

    points: (K, D) corners. setbacks: scalar or (K,) distance from each corner at which its
    arc starts (about the arc radius for a right angle); clamped so that neighbouring arcs
    never overlap (a shared segment gives each corner half of it). n_arc: points per arc,
    scalar or (K,). The end points stay.
    """
    p = np.asarray(points, dtype=np.float64)
    k = len(p)
    s = np.array(np.broadcast_to(np.asarray(setbacks, dtype=np.float64), (k,)))
    arcs = np.broadcast_to(np.asarray(n_arc, dtype=np.int64), (k,))
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    out = [p[:1]]
    for i in range(1, k - 1):
        avail_prev = seg[i - 1] * (0.95 if i == 1 else 0.5)
        avail_next = seg[i] * (0.95 if i == k - 2 else 0.5)
        d = min(s[i], avail_prev, avail_next)
        if d <= 0.0 or arcs[i] < 2:
            out.append(p[i : i + 1])
            continue
        t = np.linspace(0.0, 1.0, int(arcs[i]))[:, None]
        a = p[i] - (p[i] - p[i - 1]) / seg[i - 1] * d
        b = p[i] + (p[i + 1] - p[i]) / seg[i] * d
        out.append((1 - t) ** 2 * a + 2 * t * (1 - t) * p[i] + t**2 * b)
    out.append(p[-1:])
    return clean(np.concatenate(out))[0]


def resample(poly, step: float, tags=None, y_range=None):
    """Split every segment longer than ``step`` into equal pieces (end points kept).

    tags: optional (P,) carried to new points from the segment start (then returns
    ``(points, tags)``). y_range: optional (lo, hi): only the profile between these heights
    is refined (points are first inserted where it crosses lo and hi).
    """
    p = np.asarray(poly, dtype=np.float64)
    tg = np.zeros(len(p), dtype=np.int64) if tags is None else np.asarray(tags)
    if y_range is not None:
        p, tg = insert_heights(p, tg, y_range)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    n = np.maximum(1, np.ceil(seg / step).astype(int))
    if y_range is not None:
        lo, hi = y_range
        inside = (np.minimum(p[:-1, 1], p[1:, 1]) >= lo - 1e-12) & (np.maximum(p[:-1, 1], p[1:, 1]) <= hi + 1e-12)
        n = np.where(inside, n, 1)
    idx = np.repeat(np.arange(len(seg)), n)
    frac = np.concatenate([np.arange(m) / m for m in n])
    pts = np.vstack([p[idx] + (p[idx + 1] - p[idx]) * frac[:, None], p[-1:]])
    if tags is None:
        return pts
    return pts, np.concatenate([tg[idx], tg[-1:]])


def offset_left(poly, distance: float) -> np.ndarray:
    """The polyline moved ``distance`` to the left of its direction of travel (a wall's other
    side: a profile travelled with the material on its left offsets into the material).
    Vertex normals average the adjacent segments' normals, mitred to keep the distance."""
    p = np.asarray(poly, dtype=np.float64)
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    seg_n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n = np.vstack([seg_n[:1], seg_n[:-1] + seg_n[1:], seg_n[-1:]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    cos_half = np.ones(len(p))
    cos_half[1:-1] = np.einsum("ij,ij->i", n[1:-1], seg_n[1:])
    return p + distance * n / np.clip(cos_half, 0.5, 1.0)[:, None]


def join(*pieces, eps: float = 1e-3):
    """Concatenate ``(poly (K, 2), tag)`` pieces into one profile and its (P,) int tags.

    Where a piece starts on the previous piece's last point, its first point is pushed
    ``eps`` along its first segment: the colour change at the joint stays one thin ring wide
    and no segment has zero length.
    """
    polys, tags = [], []
    for poly, tag in pieces:
        q = clean(np.array(poly, dtype=np.float64))[0]
        if polys and np.linalg.norm(q[0] - polys[-1][-1]) < 1e-9:
            step = q[1] - q[0]
            q[0] = q[0] + step * min(eps / np.linalg.norm(step), 0.3)
        polys.append(q)
        tags.append(np.full(len(q), tag, dtype=np.int64))
    return clean(np.concatenate(polys), np.concatenate(tags))


def insert_heights(poly, tags, heights):
    """Insert a point wherever a segment crosses one of ``heights`` (y values), strictly
    inside the segment. poly: (P, 2) (r, y); tags: (P,) carried from the segment start."""
    p = np.asarray(poly, dtype=np.float64)
    tg = np.asarray(tags)
    targets = np.asarray(heights, dtype=np.float64).ravel()
    if targets.size == 0:
        return p, tg
    y0, y1 = p[:-1, 1], p[1:, 1]
    dy = y1 - y0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (targets[None, :] - y0[:, None]) / dy[:, None]
    seg, col = np.nonzero((t > 1e-6) & (t < 1 - 1e-6) & (np.abs(dy)[:, None] > 0))
    key = np.concatenate([np.arange(len(p), dtype=np.float64), seg + t[seg, col]])
    src = np.concatenate([np.arange(len(p)), seg])
    frac = np.concatenate([np.zeros(len(p)), t[seg, col]])
    order = np.argsort(key, kind="stable")
    src, frac = src[order], frac[order]
    nxt = np.minimum(src + 1, len(p) - 1)
    pts = p[src] + (p[nxt] - p[src]) * frac[:, None]
    return pts, tg[src]


def add_levels(poly, tags, levels, eps: float = 1e-3):
    """Insert points at heights ``level - eps`` and ``level + eps`` on every segment that
    crosses a level, so that colours switched by height change sharply there."""
    lv = np.asarray(levels, dtype=np.float64).ravel()
    return insert_heights(poly, tags, np.concatenate([lv - eps, lv + eps]))


def section_angles(sections: int) -> np.ndarray:
    """(S,) revolution angles theta_j = 2 pi j / S."""
    return 2.0 * np.pi * np.arange(sections) / sections


# --- shells ------------------------------------------------------------------------------


def _outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces of one closed shell wound so that its signed volume is positive (the cheap half
    of trimesh's fix_normals: the builders below already wind consistently)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    volume = np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0
    return faces if volume >= 0 else np.ascontiguousarray(faces[:, ::-1])


def revolve(profile, colours, sections: int = 48, loop: bool = False, name: str = "body") -> Part:
    """Surface of revolution of a 2-D profile about +y.

    profile: (P, 2) (r, y), r >= 0; r = 0 only at its ends, where the ring shrinks to one
    pole vertex (two poles close the shell). loop=True joins the last point to the first (a
    ring, e.g. a torus; no poles then). colours: (P, 4) per profile point or (P, S, 4) per
    vertex of the (profile point, angle) grid, uint8 RGBA.
    Hand-written rather than trimesh.creation.revolve: that one turns about z, repeats a
    vertex per section on the axis (not watertight until merged) and has no per-ring colours.
    """
    prof = np.asarray(profile, dtype=np.float64)
    r, y = prof[:, 0], prof[:, 1]
    p, s = len(prof), int(sections)
    if p < 2 or s < 3 or (r < 0).any():
        raise ValueError(f"revolve needs >= 2 profile points with r >= 0 and >= 3 sections, got {p}, {s}")
    pole = r <= 1e-12
    if pole[1:-1].any() or (loop and pole.any()):
        raise ValueError("revolve: r = 0 is allowed only at the two ends of an open profile")
    cols = np.asarray(colours, dtype=np.uint8)
    if cols.ndim == 2:
        cols = np.broadcast_to(cols[:, None, :], (p, s, 4))
    theta = section_angles(s)
    keep = ~pole[:, None] | (np.arange(s) == 0)[None, :]
    idx = (np.cumsum(keep.ravel()) - 1).reshape(p, s)
    idx = np.where(pole[:, None], idx[:, :1], idx)
    grid = np.stack(
        [r[:, None] * np.cos(theta)[None, :], np.broadcast_to(y[:, None], (p, s)), r[:, None] * np.sin(theta)[None, :]],
        axis=-1,
    )
    verts, vcol = grid[keep], cols[keep]
    i0 = np.arange(p if loop else p - 1)
    i1 = (i0 + 1) % p
    j0 = np.arange(s)
    j1 = (j0 + 1) % s
    a, b = idx[i0][:, j0], idx[i1][:, j0]
    c, d = idx[i1][:, j1], idx[i0][:, j1]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    ok = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    faces = tris[ok].astype(np.int64)
    return Part(verts, _outward(verts, faces), np.ascontiguousarray(vcol), name)


def tube(path, half_width, half_thickness, colour, sides: int = 16, binormal=(0.0, 0.0, 1.0), name: str = "tube") -> Part:
    """A tube swept along a planar path, with flat end caps: one closed shell.

    path: (K, 3) build units, lying in a plane of normal ``binormal``. half_width (along the
    binormal) and half_thickness (in the plane): scalars or (K,) for a taper. colour: (4,)
    or (K, 4) per ring. Cross-section: an ellipse.
    """
    pth = np.asarray(path, dtype=np.float64)
    k = len(pth)
    tang = np.gradient(pth, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    bn = np.asarray(binormal, dtype=np.float64)
    bn = bn / np.linalg.norm(bn)
    nrm = np.cross(bn, tang)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    hw = np.broadcast_to(np.asarray(half_width, dtype=np.float64), (k,))
    ht = np.broadcast_to(np.asarray(half_thickness, dtype=np.float64), (k,))
    phi = 2.0 * np.pi * np.arange(sides) / sides
    rings = (
        pth[:, None, :]
        + (ht[:, None] * np.cos(phi)[None, :])[..., None] * nrm[:, None, :]
        + (hw[:, None] * np.sin(phi)[None, :])[..., None] * bn[None, None, :]
    )
    verts = np.vstack([rings.reshape(-1, 3), pth[:1], pth[-1:]])
    ring = np.arange(k * sides).reshape(k, sides)
    j1 = np.roll(np.arange(sides), -1)
    a, b, c, d = ring[:-1], ring[1:], ring[1:][:, j1], ring[:-1][:, j1]
    side = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    start, end = k * sides, k * sides + 1
    cap0 = np.stack([np.full(sides, start), ring[0], ring[0][j1]], -1)
    cap1 = np.stack([np.full(sides, end), ring[-1][j1], ring[-1]], -1)
    faces = np.concatenate([side, cap0, cap1]).astype(np.int64)
    col = np.asarray(colour, dtype=np.uint8)
    vcol = fill(col, len(verts)) if col.ndim == 1 else np.vstack([np.repeat(col, sides, axis=0), col[:1], col[-1:]])
    return Part(verts, _outward(verts, faces), vcol, name)


def hull(points, colour, name: str = "body") -> Part:
    """Convex hull of points (qhull via scipy) as one closed shell, faces oriented by qhull's
    outward facet normals. colour: (4,) or (N, 4) per input point."""
    pts = np.asarray(points, dtype=np.float64)
    h = ConvexHull(pts)
    simp = h.simplices.copy()
    v = pts[simp]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    flip = np.einsum("ij,ij->i", n, h.equations[:, :3]) < 0
    simp[flip] = simp[flip][:, [0, 2, 1]]
    used, inverse = np.unique(simp, return_inverse=True)
    col = np.asarray(colour, dtype=np.uint8)
    vcol = fill(col, len(used)) if col.ndim == 1 else col[used]
    return Part(pts[used], inverse.reshape(-1, 3).astype(np.int64), np.ascontiguousarray(vcol), name)


@lru_cache(maxsize=4)
def unit_sphere_points(n_lat: int) -> np.ndarray:
    """Points of the unit sphere on n_lat latitude steps per quadrant, with the six axis
    points exactly, so a hull of shifted copies keeps flat faces at exact positions."""
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 2 * n_lat + 1)[1:-1]
    lon = np.linspace(0.0, 2.0 * np.pi, 4 * n_lat, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    pts = np.stack([np.cos(la) * np.cos(lo), np.sin(la), np.cos(la) * np.sin(lo)], -1).reshape(-1, 3)
    pts = np.vstack([pts, [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]])
    pts[np.abs(pts) < 1e-12] = 0.0
    return pts


def rounded_box(centre, half_extents, radius, colour, R=None, name: str = "body", detail: int = 3) -> Part:
    """A box with rounded edges: hull of eight corner ellipsoids.

    half_extents: (3,) build units; radius: scalar or (3,) rounding per axis (clamped below
    the half extents). R: optional (3, 3) rotation about the centre.
    """
    half = np.asarray(half_extents, dtype=np.float64)
    rad = np.minimum(np.broadcast_to(np.asarray(radius, dtype=np.float64), (3,)), 0.98 * half)
    rad = np.maximum(rad, 1e-6)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    corners = signs * (half - rad)
    ball = unit_sphere_points(detail)
    # Only each corner's own octant of its ellipsoid can be on the hull: 8x fewer points for qhull.
    octant = (ball[None, :, :] * signs[:, None, :] >= 0.0).all(axis=2)  # (8, n)
    pts = (corners[:, None, :] + ball[None] * rad)[octant]
    part = hull(pts, colour, name)
    return part.moved(R=R, t=centre)


_BOX = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
# (8, 3) corner signs and (12, 3) outward faces of trimesh's box, the template of boxes()
BOX_SIGNS = np.asarray(_BOX.vertices, dtype=np.float64)
BOX_FACES = np.asarray(_BOX.faces, dtype=np.int64)


def boxes(centres, half_extents, colours, name: str = "box", R=None) -> Part:
    """Many axis-aligned boxes at once (one shell each, 8 vertices and 12 faces).

    centres, half_extents: (K, 3); colours: (4,), (K, 4) or (K, 8, 4) per corner; R: an
    optional (3, 3) rotation applied to the whole set about the origin.
    """
    c = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    h = np.broadcast_to(np.asarray(half_extents, dtype=np.float64), c.shape)
    k = len(c)
    verts = (c[:, None, :] + BOX_SIGNS[None] * h[:, None, :]).reshape(-1, 3)
    faces = (BOX_FACES[None] + 8 * np.arange(k)[:, None, None]).reshape(-1, 3)
    col = np.asarray(colours, dtype=np.uint8)
    if col.ndim == 1:
        vcol = fill(col, 8 * k)
    elif col.ndim == 2:
        vcol = np.repeat(col, 8, axis=0)
    else:
        vcol = col.reshape(-1, 4)
    return Part(verts, faces, np.ascontiguousarray(vcol), name).moved(R=R)


def _y_to(axis: str) -> np.ndarray:
    """Rotation taking +y to the named axis ('y', '-y', 'x', '-x', 'z', '-z')."""
    table = {
        "y": np.eye(3),
        "-y": np.diag([1.0, -1.0, -1.0]),
        "x": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
        "-x": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
        "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
        "-z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    }
    return table[axis]


def cylinder(base, radius: float, height: float, colour, axis: str = "y", sections: int = 24, name: str = "body") -> Part:
    """A closed cylinder from ``base`` (3,) along ``axis`` for ``height`` build units."""
    prof = [(0.0, 0.0), (radius, 0.0), (radius, height), (0.0, height)]
    return revolve(prof, fill(colour, 4), sections, name=name).moved(R=_y_to(axis), t=base)


def along(axis: str, part: Part, base) -> Part:
    """A part built about +y (e.g. a lens profile) turned to point along ``axis`` from ``base``."""
    return part.moved(R=_y_to(axis), t=base)


# --- assembly ----------------------------------------------------------------------------


def assemble(parts: list[Part]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Concatenate shells into one NOCS-normalised mesh (tight box centred at the origin,
    space diagonal 1) with RGBA vertex colours.

    Returns the mesh and ``face_part`` (F,) int, the index in ``parts`` of each face.
    Built with process=False: merging vertices would join touching shells and could drop
    the vertex colours.
    """
    if not parts:
        raise ValueError("assemble needs at least one part")
    counts = np.array([len(p.vertices) for p in parts])
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    verts = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    cols = np.concatenate([p.colours for p in parts])
    face_part = np.concatenate([np.full(len(p.faces), i, dtype=np.int64) for i, p in enumerate(parts)])
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diag) or diag <= 0:
        raise ValueError(f"assemble: degenerate parts (bounding box {lo} .. {hi})")
    verts = (verts - 0.5 * (lo + hi)) / diag
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, vertex_colors=cols, process=False, validate=False)
    return mesh, face_part


# --- printed patterns on surfaces of revolution -------------------------------------------

LABEL_KINDS = ("solid", "bands", "stripes", "logo", "checker", "diagonal")


def label_design(rng: np.random.Generator, lo: float, hi: float) -> dict:
    """A random print for the height range [lo, hi] of a revolved surface (a bottle or can
    label, a mug decoration). ``levels`` are the heights where its colour switches, to pass
    to :func:`add_levels` before revolving."""
    kind = LABEL_KINDS[int(rng.integers(len(LABEL_KINDS)))]
    d: dict = {"kind": kind, "lo": lo, "hi": hi, "levels": [lo, hi]}
    span = hi - lo
    if kind == "bands":
        cuts = np.sort(rng.uniform(0.1, 0.9, 2 * int(rng.integers(1, 3))))
        d["bands"] = (lo + span * cuts).tolist()
        d["levels"] += d["bands"]
    elif kind == "stripes":
        d["n"] = int(rng.choice([6, 8, 12, 16]))
        d["duty"] = float(rng.uniform(0.3, 0.7))
    elif kind == "logo":
        d["theta"] = FRONT_THETA + float(rng.uniform(-0.3, 0.3))
        d["half_angle"] = float(rng.uniform(0.3, 0.9))
        a, b = np.sort(rng.uniform(0.15, 0.85, 2))
        b = max(b, a + 0.25)
        d["y"] = [lo + span * a, lo + span * min(b, 0.95)]
        d["levels"] += d["y"]
    elif kind == "checker":
        d["n"] = int(rng.choice([8, 12, 16]))
        rows = int(rng.integers(2, 5))
        d["rows"] = (lo + span * np.arange(1, rows) / rows).tolist()
        d["levels"] += d["rows"]
    elif kind == "diagonal":
        d["n"] = int(rng.integers(3, 9))
        d["slope"] = float(rng.uniform(-2.0, 2.0)) / max(span, 1e-9)
    return d


def paint_label(grid: np.ndarray, design: dict, y: np.ndarray, theta: np.ndarray, rows: np.ndarray, colours) -> None:
    """Paint ``design`` in place on ``grid`` (P, S, 4), on the profile points where ``rows``
    (P,) is True and lo <= y <= hi. colours: (base, accent, extra) RGBA; theta: (S,)."""
    base, accent, extra = colours
    yy = y[:, None]
    inside = (rows & (y >= design["lo"]) & (y <= design["hi"]))[:, None] & np.ones(len(theta), dtype=bool)[None, :]
    pick = np.zeros(inside.shape, dtype=np.int64)  # 0 base, 1 accent, 2 extra
    kind = design["kind"]
    if kind == "bands":
        pick[:] = np.searchsorted(np.asarray(design["bands"]), yy, side="right") % 2
    elif kind == "stripes":
        phase = (theta[None, :] * design["n"] / (2 * np.pi)) % 1.0
        pick[:] = phase < design["duty"]
    elif kind == "logo":
        dth = np.abs((theta[None, :] - design["theta"] + np.pi) % (2 * np.pi) - np.pi)
        a, b = design["y"]
        pick[:] = np.where((dth < design["half_angle"]) & (yy >= a) & (yy <= b), 2, 0)
    elif kind == "checker":
        cell = np.floor(theta[None, :] * design["n"] / (2 * np.pi)).astype(np.int64)
        pick[:] = (cell + np.searchsorted(np.asarray(design["rows"]), yy)) % 2
    elif kind == "diagonal":
        phase = (theta[None, :] * design["n"] / (2 * np.pi) + design["slope"] * (yy - design["lo"])) % 1.0
        pick[:] = phase < 0.5
    palette = np.stack([np.asarray(c, dtype=np.uint8) for c in (base, accent, extra)])
    grid[inside] = palette[pick[inside]]
