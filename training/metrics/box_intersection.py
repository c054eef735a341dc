"""Exact volume of the intersection of two oriented boxes, vectorised over box pairs (the
``"oriented"`` IoU of :mod:`training.metrics.iou`; Objectron's construction, Ahmadyan et al.,
CVPR 2021)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from nocsforge_core.geometry import box_corners

BOX_SIGNS = box_corners(np.full(3, 2.0))  # (8, 3) corner signs in {-1, +1}
# The 12 box edges as (start, end) corner indices: corners differing in exactly one sign.
_EDGES = np.array([(a, b) for a in range(8) for b in range(8)
                   if a < b and np.sum(BOX_SIGNS[a] != BOX_SIGNS[b]) == 1])
_INSIDE_TOL = 1e-9  # in box-local units (half extents = 1): a point on a face counts as inside
_DEGENERATE_TOL = 1e-7  # box-local units: a candidate this close to a 4th plane is degenerate
_CHUNK = 1024  # box pairs per vectorised chunk of the oriented IoU (bounds memory to ~20 MB)


def _candidate_plane_table() -> np.ndarray:
    """(160, 12) bool: the three face planes each intersection candidate lies on.

    Candidates, in :func:`intersection_volume`'s order: the 8 corners of box A, the 8 of B,
    A's 12 edges x B's 6 faces, B's 12 edges x A's 6 faces (edge-major, then axis, side).
    Planes: ``2k + side`` for A's face ``u_k = -1 / +1``, 6 more for B.
    """
    table = np.zeros((160, 12), dtype=bool)
    plane = lambda k, sign: 2 * k + int(sign > 0)  # noqa: E731
    for box in (0, 1):
        for v in range(8):
            for k in range(3):
                table[8 * box + v, 6 * box + plane(k, BOX_SIGNS[v, k])] = True
        for e, (a, b) in enumerate(_EDGES):
            fixed = [k for k in range(3) if BOX_SIGNS[a, k] == BOX_SIGNS[b, k]]
            for k in range(3):
                for s, sign in enumerate((-1.0, 1.0)):
                    row = 16 + 72 * box + 6 * e + 2 * k + s
                    table[row, 6 * (1 - box) + plane(k, sign)] = True
                    for j in fixed:
                        table[row, 6 * box + plane(j, BOX_SIGNS[a, j])] = True
    return table


_CANDIDATE_PLANES = _candidate_plane_table()
# Candidates that can lie on each plane: 4 corners, 4 edges x 6 faces, 12 crossing edges.
_PLANE_MEMBERS = np.stack([np.nonzero(_CANDIDATE_PLANES[:, f])[0] for f in range(12)])  # (12, 40)


def intersection_volume(c1: np.ndarray, E1: np.ndarray, c2: np.ndarray, E2: np.ndarray) -> np.ndarray:
    """Exact volume (N,) of the intersection of two boxes ``{c + E u : |u|_inf <= 1}``.

    c1, c2: (N, 3) centres; E1, E2: (N, 3, 3) half-edge vectors as columns (metres).

    Hand-written because no installed library intersects oriented boxes in bulk (pytorch3d's
    ``box3d_overlap`` is not a dependency; one scipy qhull call per pair costs ~0.1 ms, i.e.
    10 s for the ~100k box pairs of a REAL275 evaluation with its symmetry rotations).
    The intersection is a convex polytope whose vertices are the corners of each box inside
    the other and the crossings of each box's edges with the other's faces (Objectron's
    construction); every such candidate lies on three known face planes. In general position
    each face of the polytope is the polygon of the valid candidates on its plane, and the
    volume follows from the divergence theorem, all vectorised. Degenerate pairs (a candidate
    on a fourth plane: coplanar faces, touching corners) go to qhull's hull of the
    candidates; containment (identical, concentric boxes) and far-apart pairs are direct.
    """
    N = len(c1)
    out = np.zeros(N)
    det1, det2 = np.linalg.det(E1), np.linalg.det(E2)
    vol1, vol2 = 8.0 * np.abs(det1), 8.0 * np.abs(det2)
    radius1 = np.linalg.norm(E1 @ BOX_SIGNS.T, axis=1).max(axis=1)  # farthest corner
    radius2 = np.linalg.norm(E2 @ BOX_SIGNS.T, axis=1).max(axis=1)
    scale = np.maximum(radius1, radius2)
    # Degenerate boxes have no volume; bounding spheres apart means no overlap.
    todo = np.nonzero((np.abs(det1) > 1e-12 * scale**3) & (np.abs(det2) > 1e-12 * scale**3)
                      & (np.linalg.norm(c1 - c2, axis=1) < radius1 + radius2))[0]
    for start in range(0, len(todo), _CHUNK):
        idx = todo[start:start + _CHUNK]
        a_c, a_E, b_c, b_E = c1[idx], E1[idx], c2[idx], E2[idx]
        a_inv, b_inv = np.linalg.inv(a_E), np.linalg.inv(b_E)
        a_V = a_c[:, None] + BOX_SIGNS @ np.swapaxes(a_E, 1, 2)  # (n, 8, 3) world corners
        b_V = b_c[:, None] + BOX_SIGNS @ np.swapaxes(b_E, 1, 2)
        a_in_b = (a_V - b_c[:, None]) @ np.swapaxes(b_inv, 1, 2)  # A's corners, B-local
        b_in_a = (b_V - a_c[:, None]) @ np.swapaxes(a_inv, 1, 2)
        a_inside = np.all(np.abs(a_in_b) <= 1 + _INSIDE_TOL, axis=2)  # (n, 8)
        b_inside = np.all(np.abs(b_in_a) <= 1 + _INSIDE_TOL, axis=2)
        a_pts, a_ok = _edge_face_crossings(a_in_b)  # A's edges x B's faces, B-local
        b_pts, b_ok = _edge_face_crossings(b_in_a)
        points = np.concatenate([  # (n, 160, 3) world, in the order of _CANDIDATE_PLANES
            a_V, b_V, b_c[:, None] + a_pts @ np.swapaxes(b_E, 1, 2),
            a_c[:, None] + b_pts @ np.swapaxes(a_E, 1, 2)], axis=1)
        ok = np.concatenate([a_inside, b_inside, a_ok, b_ok], axis=1)
        vol = np.zeros(len(idx))
        a_all, b_all = a_inside.all(axis=1), b_inside.all(axis=1)
        vol[a_all] = vol1[idx][a_all]
        vol[b_all & ~a_all] = vol2[idx][b_all & ~a_all]
        # Planes each candidate lies on (within a tolerance): 3 in general position.
        u_a = (points - a_c[:, None]) @ np.swapaxes(a_inv, 1, 2)
        u_b = (points - b_c[:, None]) @ np.swapaxes(b_inv, 1, 2)
        n_planes = (np.sum(np.abs(u_a) >= 1 - _DEGENERATE_TOL, axis=2)
                    + np.sum(np.abs(u_b) >= 1 - _DEGENERATE_TOL, axis=2))
        degenerate = np.any(ok & (n_planes != 3), axis=1)
        rest = ~a_all & ~b_all & (ok.sum(axis=1) >= 4)
        general = np.nonzero(rest & ~degenerate)[0]
        if len(general):
            normals = np.concatenate([_outward_normals(a_inv[general]), _outward_normals(b_inv[general])], axis=1)
            vol[general] = _face_volume(points[general], ok[general], normals)
        for k in np.nonzero(rest & degenerate)[0]:
            vol[k] = _hull_volume(points[k, ok[k]])
        out[idx] = vol
    return out


def _outward_normals(inv_E: np.ndarray) -> np.ndarray:
    """Unit outward normals (n, 6, 3) of a box's faces ``u_k = -1, +1`` (plane id 2k + side):
    the gradient of the local coordinate ``u_k`` is row k of ``E^-1``."""
    rows = inv_E / np.linalg.norm(inv_E, axis=2, keepdims=True)  # (n, 3, 3)
    return np.stack([-rows, rows], axis=2).reshape(-1, 6, 3)


def _face_volume(points: np.ndarray, ok: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Volume (n,) of the convex polytope with vertices ``points[ok]`` (n, 160, 3) whose faces
    lie on the 12 planes of outward unit ``normals`` (n, 12, 3), for pairs in general
    position: ``V = 1/3 sum_f area_f * n_f . (g_f - ref)``, each face polygon ordered by
    angle about its centroid ``g_f``."""
    w = ok.astype(np.float64)
    ref = np.sum(points * w[..., None], axis=1) / w.sum(axis=1)[:, None]
    # Valid members of each plane first, cut to the largest face (a box face clipped by the
    # other box's 6 planes has at most 10 vertices): (n, 12, K) instead of (n, 12, 40).
    m = ok[:, _PLANE_MEMBERS]  # (n, 12, 40)
    cnt = m.sum(axis=2)
    first = np.argsort(~m, axis=2, kind="stable")[:, :, :max(int(cnt.max()), 1)]
    m = np.take_along_axis(m, first, axis=2)
    member = np.take_along_axis(np.broadcast_to(_PLANE_MEMBERS, ok.shape[:1] + _PLANE_MEMBERS.shape), first, axis=2)
    P = points[np.arange(len(points))[:, None, None], member] - ref[:, None, None]  # (n, 12, K, 3)
    cnt = np.maximum(cnt, 1)
    g = np.sum(P * m[..., None], axis=2) / cnt[..., None]  # (n, 12, 3) face centroids
    helper = np.where(np.abs(normals[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=2, keepdims=True)
    e2 = np.cross(normals, e1)  # (e1, e2, n) right-handed: angles increase anticlockwise about n
    d = P - g[:, :, None]
    angle = np.arctan2(np.sum(d * e2[:, :, None], axis=3), np.sum(d * e1[:, :, None], axis=3))
    order = np.argsort(np.where(m, angle, np.inf), axis=2)
    d = np.take_along_axis(d, order[..., None], axis=2)
    m = np.take_along_axis(m, order, axis=2)
    d = np.where(m[..., None], d, d[:, :, :1])  # pad with the first vertex: zero-area steps
    area = 0.5 * np.sum(np.cross(d, np.roll(d, -1, axis=2)).sum(axis=2) * normals, axis=2)
    height = np.sum(normals * g, axis=2)  # signed distance of each plane from ref
    return np.sum(np.abs(area) * height, axis=1) / 3.0


def _edge_face_crossings(corners_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of the 12 edges of a box, given by its corners (n, 8, 3) in the other box's
    local frame, with that box's 6 faces ``u_k = +-1``. Returns points (n, 72, 3) in that
    local frame and (n, 72) bool: the crossing lies on the edge and inside the face."""
    start = corners_local[:, _EDGES[:, 0]]  # (n, 12, 3)
    delta = corners_local[:, _EDGES[:, 1]] - start
    sides = np.array([-1.0, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        # tau[n, e, k, s]: edge parameter where coordinate k reaches side s (inf / NaN for
        # edges parallel to the face: their crossings are other edges' or corners).
        tau = (sides[None, None, None, :] - start[..., None]) / delta[..., None]
        pts = start[:, :, None, None, :] + tau[..., None] * delta[:, :, None, None, :]  # (n,12,3,2,3)
        ok = (np.isfinite(tau) & (tau >= -_INSIDE_TOL) & (tau <= 1 + _INSIDE_TOL)
              & np.all(np.abs(pts) <= 1 + _INSIDE_TOL, axis=-1))
    n = len(corners_local)
    return np.where(ok[..., None], pts, 0.0).reshape(n, 72, 3), ok.reshape(n, 72)


def _hull_volume(points: np.ndarray) -> float:
    """Volume of the convex hull of (M, 3) points; 0 for flat sets (touching boxes)."""
    p = points - points.mean(axis=0)
    try:
        return float(ConvexHull(p).volume)
    except QhullError:
        sv = np.linalg.svd(p, compute_uv=False)
        if sv[-1] <= 1e-9 * sv[0]:  # flat (boxes touching along a face, edge or corner)
            return 0.0
        return float(ConvexHull(p, qhull_options="QJ").volume)  # nearly duplicate points

