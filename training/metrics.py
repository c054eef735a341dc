"""The NOCS evaluation metric: 3D IoU, rotation / translation errors, matching, VOC AP.

This is the protocol behind the published REAL275 / CAMERA25 tables: the NOCS evaluation
code (Wang et al., "Normalized Object Coordinate Space for Category-Level 6D Object Pose and
Size Estimation", CVPR 2019) as copied into SPD (Tian et al., "Shape Prior Deformation for
Categorical 6D Object Pose and Size Estimation", ECCV 2020), re-implemented from its
description (see shared/reference/evaluation.md) and vectorised.

Conventions
- Poses ``RT``: (4, 4) with ``s R`` in the 3x3 block and ``t`` in metres, mapping the NOCS
  frame (+y up, front -z, unit box diagonal) to the OpenCV camera frame (x right, y down,
  z forward). ``scales``: (3,) NOCS box extents (norm 1). The box of an instance is the
  axis-aligned box of extents ``scales`` centred at the NOCS origin, mapped by ``RT``.
- Class ids are 1-based (1 bottle ... 6 mug, :mod:`nocsforge.categories`). Bottle, bowl and
  can are symmetric about their y axis; a mug only when its handle is not visible.
- In pair functions, argument 1 is the prediction and 2 the ground truth: for symmetric
  classes it is the prediction that is rotated about its own y axis.

3D IoU, three methods (all with the symmetric max over 20 rotations of the prediction):
- ``"legacy"``: NOCS ``compute_3d_iou_new`` exactly, including its bug (min/max of the
  transformed corners taken per corner over x/y/z, i.e. an "8-D box"). It gives NaN for
  concentric boxes at the origin, can be non-zero for disjoint boxes and is inflated on
  realistic cases; it is what the published tables report, so it is kept and labelled.
- ``"aligned"``: the corrected IoU (CATRE, Liu et al., ECCV 2022): the IoU of the
  camera-frame axis-aligned boxes of the transformed corners.
- ``"oriented"``: the exact IoU of the two oriented boxes (convex polytope intersection,
  as in Objectron's box IoU, Ahmadyan et al., CVPR 2021).

Matching and AP (per class, over the whole set): IoU matching by score with a strict ``>``
threshold; pose matching among the pairs matched at IoU 0.1; VOC all-point AP (Everingham
et al., IJCV 2010); mAP = mean over the six classes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from nocsforge.categories import CATEGORIES, CATEGORY_NAMES, MUG_ID, SYMMETRIC_IDS, is_symmetric
from nocsforge.geometry import box_corners, rotation_y

IoUMethod = Literal["legacy", "aligned", "oriented"]
IOU_METHODS: tuple[str, ...] = ("legacy", "aligned", "oriented")
IOU_METHOD_LABELS: dict[str, str] = {
    "legacy": "legacy IoU (NOCS compute_3d_iou_new, 8-D box bug; the published tables)",
    "aligned": "corrected IoU (axis-aligned boxes of the transformed corners, CATRE)",
    "oriented": "exact oriented-box IoU (convex polytope intersection)",
}

# Thresholds of SPD's evaluate.py: the IoU list has no sentinel; degrees and shifts end with
# the 360 deg / 100 cm sentinels that stand for "no rotation / translation condition".
IOU_THRESHOLDS = np.array([i / 100 for i in range(101)])
DEGREE_THRESHOLDS = np.array([float(d) for d in range(61)] + [360.0])
SHIFT_THRESHOLDS = np.array([i / 2 for i in range(21)] + [100.0])
POSE_IOU_THRESHOLD = 0.1  # pose matching only among pairs matched at IoU > 0.1
N_SYMMETRY_ROTATIONS = 20  # rotations of the prediction about its y axis for symmetric classes

# The reported metrics: name -> ("iou", threshold) or ("pose", degrees, cm).
METRICS: dict[str, tuple] = {
    "IoU25": ("iou", 0.25),
    "IoU50": ("iou", 0.50),
    "IoU75": ("iou", 0.75),
    "5deg2cm": ("pose", 5.0, 2.0),
    "5deg5cm": ("pose", 5.0, 5.0),
    "10deg2cm": ("pose", 10.0, 2.0),
    "10deg5cm": ("pose", 10.0, 5.0),
    "10deg10cm": ("pose", 10.0, 10.0),
}

N_CLASSES = len(CATEGORIES)
_SIGNS = box_corners(np.full(3, 2.0))  # (8, 3) corner signs in {-1, +1}
# The 12 box edges as (start, end) corner indices: corners differing in exactly one sign.
_EDGES = np.array([(a, b) for a in range(8) for b in range(8)
                   if a < b and np.sum(_SIGNS[a] != _SIGNS[b]) == 1])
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
                table[8 * box + v, 6 * box + plane(k, _SIGNS[v, k])] = True
        for e, (a, b) in enumerate(_EDGES):
            fixed = [k for k in range(3) if _SIGNS[a, k] == _SIGNS[b, k]]
            for k in range(3):
                for s, sign in enumerate((-1.0, 1.0)):
                    row = 16 + 72 * box + 6 * e + 2 * k + s
                    table[row, 6 * (1 - box) + plane(k, sign)] = True
                    for j in fixed:
                        table[row, 6 * box + plane(j, _SIGNS[a, j])] = True
    return table


_CANDIDATE_PLANES = _candidate_plane_table()
# Candidates that can lie on each plane: 4 corners, 4 edges x 6 faces, 12 crossing edges.
_PLANE_MEMBERS = np.stack([np.nonzero(_CANDIDATE_PLANES[:, f])[0] for f in range(12)])  # (12, 40)


# ----------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class FrameResult:
    """Ground truth and predictions of one frame, in the NOCS results format.

    gt_class_ids: (G,) int, 1-based. gt_RTs: (G, 4, 4) s R | t (metres). gt_scales: (G, 3)
    NOCS extents. gt_handle_visibility: (G,) 0/1, only read for mugs (None: all visible).
    pred_class_ids: (P,) int, 1-based. pred_RTs: (P, 4, 4). pred_scales: (P, 3).
    pred_scores: (P,) detection confidences. source: where the frame came from (errors).

    Arrays are converted and checked on construction; a bad one raises ``ValueError`` naming
    ``source`` and the key. Prediction poses that are not similarities (non-finite, last row
    not [0, 0, 0, 1], ``det(s R) <= 0``) are allowed: they never match (``valid_pred``).
    """

    gt_class_ids: np.ndarray
    gt_RTs: np.ndarray
    gt_scales: np.ndarray
    pred_class_ids: np.ndarray
    pred_RTs: np.ndarray
    pred_scales: np.ndarray
    pred_scores: np.ndarray
    gt_handle_visibility: np.ndarray | None = None
    source: str = ""
    valid_pred: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        where = self.source or "frame"
        G = _check_ids(self.gt_class_ids, "gt_class_ids", where)
        P = _check_ids(self.pred_class_ids, "pred_class_ids", where)
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("gt_class_ids", np.asarray(self.gt_class_ids, dtype=np.int64).reshape(-1))
        set_("pred_class_ids", np.asarray(self.pred_class_ids, dtype=np.int64).reshape(-1))
        set_("gt_RTs", _check_array(self.gt_RTs, "gt_RTs", (G, 4, 4), where))
        set_("gt_scales", _check_array(self.gt_scales, "gt_scales", (G, 3), where))
        set_("pred_RTs", _check_array(self.pred_RTs, "pred_RTs", (P, 4, 4), where))
        set_("pred_scales", _check_array(self.pred_scales, "pred_scales", (P, 3), where))
        set_("pred_scores", _check_array(self.pred_scores, "pred_scores", (P,), where))
        hv = np.ones(G) if self.gt_handle_visibility is None else self.gt_handle_visibility
        set_("gt_handle_visibility", _check_array(hv, "gt_handle_visibility", (G,), where).astype(bool))
        if not np.all(np.isfinite(self.pred_scores)):
            raise ValueError(f"{where}: 'pred_scores' must be finite, got {self.pred_scores}")
        bad_gt = np.nonzero(~valid_similarity(self.gt_RTs))[0]
        if len(bad_gt):
            raise ValueError(f"{where}: 'gt_RTs'[{int(bad_gt[0])}] is not a similarity transform "
                             f"(expected finite s R | t with last row [0, 0, 0, 1] and det > 0): "
                             f"{self.gt_RTs[bad_gt[0]].tolist()}")
        if not np.all(np.isfinite(self.gt_scales)) or np.any(self.gt_scales <= 0):
            raise ValueError(f"{where}: 'gt_scales' must be finite and positive (NOCS extents), got "
                             f"{self.gt_scales.tolist()}")
        set_("valid_pred", valid_similarity(self.pred_RTs) & np.all(np.isfinite(self.pred_scales), axis=1))


def _check_ids(ids, key: str, where: str) -> int:
    a = np.asarray(ids)
    if a.ndim > 1 or (a.size and not np.issubdtype(a.dtype, np.number)):
        raise ValueError(f"{where}: '{key}' must be a 1-D array of class ids, got shape {a.shape} dtype {a.dtype}")
    a = a.reshape(-1)
    if a.size and (np.any(a != np.round(a)) or a.min() < 1 or a.max() > N_CLASSES):
        raise ValueError(f"{where}: '{key}' holds {sorted(set(a.tolist()))}; expected 1-based class ids "
                         f"1..{N_CLASSES} ({', '.join(f'{c.cls_id}={c.name}' for c in CATEGORIES)})")
    return int(a.size)


def _check_array(value, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: '{key}' is not a numeric array ({e})") from None
    if a.size == 0 and shape[0] == 0:
        return a.reshape(shape)  # empty lists / (0,) arrays stand for "no instances"
    if a.shape != shape:
        raise ValueError(f"{where}: '{key}' has shape {a.shape}; expected {shape} "
                         f"(N = number of class ids)")
    return a


def valid_similarity(RTs: np.ndarray) -> np.ndarray:
    """(N,) bool: finite 4x4 ``s R | t`` with last row [0, 0, 0, 1] and ``det(s R) > 0``."""
    RTs = np.asarray(RTs, dtype=np.float64).reshape(-1, 4, 4)
    finite = np.all(np.isfinite(RTs), axis=(1, 2))
    last = np.all(np.abs(RTs[:, 3] - [0.0, 0.0, 0.0, 1.0]) < 1e-6, axis=1)
    with np.errstate(invalid="ignore"):
        det = np.linalg.det(np.where(finite[:, None, None], RTs, 0.0)[:, :3, :3])
    return finite & last & (det > 0)


# ----------------------------------------------------------------------------- 3D IoU


def box_corners_cam(RTs: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Camera-frame corners (N, 8, 3) of the boxes of extents ``scales`` (N, 3) under ``RTs``
    (N, 4, 4); corner order of :func:`nocsforge.geometry.box_corners`."""
    local = _SIGNS[None] * (scales[:, None, :] / 2.0)
    return local @ np.swapaxes(RTs[:, :3, :3], 1, 2) + RTs[:, None, :3, 3]


def _iou_legacy(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """NOCS ``compute_3d_iou_new`` on corners (N, 8, 3): min / max over x, y, z *per corner*
    (the published bug), then the IoU of the two resulting "8-D boxes". 0 / 0 gives NaN."""
    max1, min1 = c1.max(axis=2), c1.min(axis=2)  # (N, 8): the wrong axis, kept on purpose
    max2, min2 = c2.max(axis=2), c2.min(axis=2)
    overlap = np.minimum(max1, max2) - np.maximum(min1, min2)
    with np.errstate(invalid="ignore", divide="ignore"):
        inter = np.where(overlap.min(axis=1) < 0, 0.0, np.prod(overlap, axis=1))
        union = np.prod(max1 - min1, axis=1) + np.prod(max2 - min2, axis=1) - inter
        return inter / union


def _iou_aligned(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Corrected IoU: axis-aligned camera-frame boxes of the corners (N, 8, 3)."""
    max1, min1 = c1.max(axis=1), c1.min(axis=1)  # (N, 3): reduction over the points
    max2, min2 = c2.max(axis=1), c2.min(axis=1)
    inter = np.prod(np.clip(np.minimum(max1, max2) - np.maximum(min1, min2), 0.0, None), axis=1)
    union = np.prod(max1 - min1, axis=1) + np.prod(max2 - min2, axis=1) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _iou_oriented(RT1: np.ndarray, scales1: np.ndarray, RT2: np.ndarray, scales2: np.ndarray) -> np.ndarray:
    """Exact IoU (N,) of the oriented boxes (parallelepipeds if a 3x3 block is not a scaled
    rotation)."""
    c1, E1 = RT1[:, :3, 3], RT1[:, :3, :3] * (scales1[:, None, :] / 2.0)
    c2, E2 = RT2[:, :3, 3], RT2[:, :3, :3] * (scales2[:, None, :] / 2.0)
    vol1 = 8.0 * np.abs(np.linalg.det(E1))
    vol2 = 8.0 * np.abs(np.linalg.det(E2))
    inter = intersection_volume(c1, E1, c2, E2)
    union = vol1 + vol2 - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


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
    radius1 = np.linalg.norm(E1 @ _SIGNS.T, axis=1).max(axis=1)  # farthest corner
    radius2 = np.linalg.norm(E2 @ _SIGNS.T, axis=1).max(axis=1)
    scale = np.maximum(radius1, radius2)
    # Degenerate boxes have no volume; bounding spheres apart means no overlap.
    todo = np.nonzero((np.abs(det1) > 1e-12 * scale**3) & (np.abs(det2) > 1e-12 * scale**3)
                      & (np.linalg.norm(c1 - c2, axis=1) < radius1 + radius2))[0]
    for start in range(0, len(todo), _CHUNK):
        idx = todo[start:start + _CHUNK]
        a_c, a_E, b_c, b_E = c1[idx], E1[idx], c2[idx], E2[idx]
        a_inv, b_inv = np.linalg.inv(a_E), np.linalg.inv(b_E)
        a_V = a_c[:, None] + _SIGNS @ np.swapaxes(a_E, 1, 2)  # (n, 8, 3) world corners
        b_V = b_c[:, None] + _SIGNS @ np.swapaxes(b_E, 1, 2)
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


_PAIR_IOU = {"legacy": _iou_legacy, "aligned": _iou_aligned}


def _check_method(method: str) -> None:
    if method not in IOU_METHODS:
        raise ValueError(f"unknown IoU method {method!r}; expected one of {list(IOU_METHODS)}")


def iou_3d_batch(RT1: np.ndarray, RT2: np.ndarray, scales1: np.ndarray, scales2: np.ndarray,
                 symmetric: np.ndarray, method: IoUMethod = "legacy") -> np.ndarray:
    """3D IoU (N,) of predictions 1 and ground truths 2.

    RT1, RT2: (N, 4, 4) s R | t; scales1, scales2: (N, 3) NOCS extents; symmetric: (N,) bool
    (see :func:`nocsforge.categories.is_symmetric`). For symmetric pairs the IoU is the max over
    ``RT1 @ Ry(2 pi i / 20)``, i = 0..19. Legacy keeps NOCS's quirks: a NaN rotation is
    ignored by the max (which starts at 0, as Python's ``max`` does there), a NaN of an
    asymmetric pair is returned. A prediction that is not a similarity gets NaN.
    """
    _check_method(method)
    RT1, RT2 = np.asarray(RT1, np.float64), np.asarray(RT2, np.float64)
    scales1, scales2 = np.asarray(scales1, np.float64), np.asarray(scales2, np.float64)
    symmetric = np.asarray(symmetric, dtype=bool).reshape(-1)
    N = len(RT1)
    out = np.full(N, np.nan)
    valid = valid_similarity(RT1) & valid_similarity(RT2) & np.all(np.isfinite(scales1), axis=1)
    asym, sym = np.nonzero(valid & ~symmetric)[0], np.nonzero(valid & symmetric)[0]
    if len(asym):
        out[asym] = _iou_pairs(RT1[asym], RT2[asym], scales1[asym], scales2[asym], method)
    if len(sym):
        # Ry(theta + pi) maps a centred box onto itself, so the corrected IoUs repeat after 10
        # rotations; legacy pairs corners by index, which the half-turn permutes: all 20.
        n_rot = N_SYMMETRY_ROTATIONS if method == "legacy" else N_SYMMETRY_ROTATIONS // 2
        Ry = np.zeros((n_rot, 4, 4))
        Ry[:, 3, 3] = 1.0
        Ry[:, :3, :3] = [rotation_y(2 * math.pi * i / N_SYMMETRY_ROTATIONS) for i in range(n_rot)]
        rot_RT1 = (RT1[sym][:, None] @ Ry[None]).reshape(-1, 4, 4)  # (n * n_rot, 4, 4)
        rep = lambda a: np.repeat(a[sym], n_rot, axis=0)  # noqa: E731
        iou = _iou_pairs(rot_RT1, rep(RT2), rep(scales1), rep(scales2), method).reshape(-1, n_rot)
        # fmax skips NaN and the initial 0 mirrors NOCS's ``max_iou = 0`` loop.
        out[sym] = np.fmax.reduce(iou, axis=1, initial=0.0) if method == "legacy" else iou.max(axis=1)
    return out


def _iou_pairs(RT1, RT2, scales1, scales2, method: str) -> np.ndarray:
    if method == "oriented":
        return _iou_oriented(RT1, scales1, RT2, scales2)
    return _PAIR_IOU[method](box_corners_cam(RT1, scales1), box_corners_cam(RT2, scales2))


def iou_3d(RT1: np.ndarray, RT2: np.ndarray, scales1: np.ndarray, scales2: np.ndarray, cls_id: int,
           handle_visible: bool | int = True, method: IoUMethod = "legacy") -> float:
    """3D IoU of prediction 1 and ground truth 2 of class ``cls_id`` (1-based).

    RT1, RT2: (4, 4) s R | t (metres); scales1, scales2: (3,) NOCS extents; handle_visible:
    the ground-truth mug's handle visibility (a mug without visible handle is symmetric).
    method: "legacy" | "aligned" | "oriented" (module docstring). Legacy can return NaN.
    """
    RT1, RT2 = _as_shape(RT1, (4, 4), "RT1"), _as_shape(RT2, (4, 4), "RT2")
    s1, s2 = _as_shape(scales1, (3,), "scales1"), _as_shape(scales2, (3,), "scales2")
    sym = is_symmetric(int(cls_id), handle_visible)
    return float(iou_3d_batch(RT1[None], RT2[None], s1[None], s2[None], np.array([sym]), method)[0])


def _as_shape(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


# ----------------------------------------------------------------- rotation / translation


def rot_trans_error_batch(RT1: np.ndarray, RT2: np.ndarray, symmetric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (N,) in degrees and translation error (N,) in cm.

    RT1, RT2: (N, 4, 4) s R | t (metres). ``R = sR / cbrt(det(sR))``; symmetric pairs compare
    the y axes ``R e_y``, others use ``arccos((trace(R1 R2^T) - 1) / 2)``; the cosine is
    clipped to [-1, 1] (as SPD; NOCS did not clip and got NaN from rounding).
    """
    RT1, RT2 = np.asarray(RT1, np.float64), np.asarray(RT2, np.float64)
    symmetric = np.asarray(symmetric, dtype=bool).reshape(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        R1 = RT1[:, :3, :3] / np.cbrt(np.linalg.det(RT1[:, :3, :3]))[:, None, None]
        R2 = RT2[:, :3, :3] / np.cbrt(np.linalg.det(RT2[:, :3, :3]))[:, None, None]
        y1, y2 = R1[:, :, 1], R2[:, :, 1]
        cos_sym = np.sum(y1 * y2, axis=1) / (np.linalg.norm(y1, axis=1) * np.linalg.norm(y2, axis=1))
        cos_full = (np.einsum("nij,nij->n", R1, R2) - 1.0) / 2.0  # trace(R1 R2^T)
    cos = np.where(symmetric, cos_sym, cos_full)
    degrees = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    cm = np.linalg.norm(RT1[:, :3, 3] - RT2[:, :3, 3], axis=1) * 100.0
    return degrees, cm


def rot_trans_error(RT1: np.ndarray, RT2: np.ndarray, cls_id: int,
                    handle_visible: bool | int = True) -> tuple[float, float]:
    """(degrees, cm) between prediction 1 and ground truth 2 of class ``cls_id`` (1-based);
    RT: (4, 4) s R | t in metres; symmetric classes compare only the y axes."""
    RT1, RT2 = _as_shape(RT1, (4, 4), "RT1"), _as_shape(RT2, (4, 4), "RT2")
    sym = np.array([is_symmetric(int(cls_id), handle_visible)])
    deg, cm = rot_trans_error_batch(RT1[None], RT2[None], sym)
    return float(deg[0]), float(cm[0])


# ----------------------------------------------------------------------------- matching


def match_by_iou(ious: np.ndarray, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS IoU matching of one class in one frame, at every threshold at once.

    ious: (P, G) with predictions already sorted by decreasing score. thresholds: (T,).
    Each prediction takes ground truths by decreasing IoU, skips those already matched,
    stops at the first with IoU < threshold and matches when IoU > threshold (strict); equal
    IoU is skipped. NaN IoUs (legacy) compare False both ways, so they are skipped without
    stopping the search — what the legacy loop does with them.
    Returns ``pred_match (T, P)`` and ``gt_match (T, G)``: the matched index or -1.
    """
    P, G = ious.shape
    T = len(thresholds)
    pred_match = np.full((T, P), -1, dtype=np.int64)
    gt_match = np.full((T, G), -1, dtype=np.int64)
    if P == 0 or G == 0:
        return pred_match, gt_match
    # Descending order as NOCS's argsort(...)[::-1] (ties: later index first, NaN first).
    order = np.argsort(ious, axis=1, kind="stable")[:, ::-1]
    for i in range(P):
        searching = np.ones(T, dtype=bool)
        for j in order[i]:
            free = searching & (gt_match[:, j] < 0)
            v = ious[i, j]
            hit = free & (v > thresholds)
            gt_match[hit, j] = i
            pred_match[hit, i] = j
            searching &= ~(hit | (free & (v < thresholds)))
            if not searching.any():
                break
    return pred_match, gt_match


def match_by_pose(degrees: np.ndarray, cm: np.ndarray, degree_thresholds: np.ndarray,
                  shift_thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS pose matching of one class in one frame, at every threshold pair at once.

    degrees, cm: (P, G) errors, predictions sorted by decreasing score. Each prediction takes
    ground truths by increasing ``degrees + cm`` and matches the first unmatched one with
    ``degrees <= d`` and ``cm <= s``. NaN errors never match (NOCS's ``>`` tests would let
    them through; they only arise from invalid poses, which never pass the IoU matching).
    Returns ``pred_match (D, S, P)`` and ``gt_match (D, S, G)``: matched index or -1.
    """
    P, G = degrees.shape
    D, S = len(degree_thresholds), len(shift_thresholds)
    pred_match = np.full((D, S, P), -1, dtype=np.int64)
    gt_match = np.full((D, S, G), -1, dtype=np.int64)
    if P == 0 or G == 0:
        return pred_match, gt_match
    order = np.argsort(degrees + cm, axis=1, kind="stable")
    deg_ok = degrees[..., None] <= degree_thresholds  # (P, G, D)
    cm_ok = cm[..., None] <= shift_thresholds  # (P, G, S)
    for i in range(P):
        searching = np.ones((D, S), dtype=bool)
        for j in order[i]:
            hit = searching & (gt_match[:, :, j] < 0) & deg_ok[i, j][:, None] & cm_ok[i, j][None, :]
            gt_match[:, :, j][hit] = i
            pred_match[:, :, i][hit] = j
            searching &= ~hit
            if not searching.any():
                break
    return pred_match, gt_match


# ----------------------------------------------------------------------------- AP


def voc_ap(recall: np.ndarray, precision: np.ndarray) -> np.ndarray | float:
    """VOC all-point interpolated AP of score-ordered ``recall`` and ``precision`` (..., N).

    Adds the sentinels (recall 0 and 1 with precision 0), makes precision non-increasing
    from the right and sums ``delta recall * precision``. Vectorised over leading axes;
    returns a float for 1-D input. N = 0 (no predictions) gives 0.
    """
    recall, precision = np.asarray(recall, np.float64), np.asarray(precision, np.float64)
    if recall.shape != precision.shape:
        raise ValueError(f"recall {recall.shape} and precision {precision.shape} must have one shape")
    lead = recall.shape[:-1]
    r = np.concatenate([np.zeros(lead + (1,)), recall, np.ones(lead + (1,))], axis=-1)
    p = np.concatenate([np.zeros(lead + (1,)), precision, np.zeros(lead + (1,))], axis=-1)
    p = np.flip(np.maximum.accumulate(np.flip(p, -1), axis=-1), -1)
    ap = np.sum(np.diff(r, axis=-1) * p[..., 1:], axis=-1)
    return float(ap) if ap.ndim == 0 else ap


def ap_from_matches(scores: np.ndarray, matched: np.ndarray, n_gt: int) -> np.ndarray:
    """AP (K,) of predictions with ``scores`` (N,) and ``matched`` (K, N) bool (K threshold
    settings) against ``n_gt`` ground truths; predictions are ranked by decreasing score.

    Tied scores form one block: precision and recall are taken only after the whole block,
    so the AP does not depend on the order of ties (NOCS's order there is whatever numpy's
    quicksort gives; with distinct scores the two agree). This matters for predictions with
    a constant score, as ``nocsforge predict`` writes for ground-truth detections.
    """
    matched = np.asarray(matched, dtype=bool)
    matched = matched[None] if matched.ndim == 1 else matched
    if matched.ndim != 2 or matched.shape[1] != len(scores):
        raise ValueError(f"matched must be (K, {len(scores)}) for {len(scores)} scores, got {matched.shape}")
    if n_gt == 0:  # nothing to find: AP 0 if nothing was predicted either, else undefined
        return np.full(len(matched), 0.0 if len(scores) == 0 else np.nan)
    order = np.argsort(scores, kind="stable")[::-1]  # as NOCS's argsort(scores)[::-1]
    ranked = np.asarray(scores)[order]
    block_end = np.append(ranked[1:] != ranked[:-1], True)[:len(ranked)][None].repeat(len(matched), 0)
    tp = np.cumsum(matched[:, order], axis=1)
    precision = (tp / np.arange(1, len(scores) + 1))[block_end].reshape(len(matched), -1)
    recall = (tp / n_gt)[block_end].reshape(len(matched), -1)
    return np.atleast_1d(voc_ap(recall, precision))


@dataclass(frozen=True)
class APResult:
    """AP of one evaluation: per class (rows in ``CATEGORIES`` order, bottle .. mug).

    iou_ap: (6, T) over ``iou_thresholds``; pose_ap: (6, D, S) over ``degree_thresholds``
    (degrees, last = 360 sentinel) x ``shift_thresholds`` (cm, last = 100 sentinel). A class
    without ground truth has NaN rows and is left out of the means. num_gt, num_pred: (6,)
    instance counts; num_pose_gt: (6,) ground truths matched at IoU > ``pose_iou_threshold``,
    the recall denominator of pose AP (NOCS / SPD ``use_matches_for_pose``).
    """

    iou_method: str
    iou_thresholds: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds: np.ndarray
    iou_ap: np.ndarray
    pose_ap: np.ndarray
    num_gt: np.ndarray
    num_pred: np.ndarray
    num_pose_gt: np.ndarray
    num_invalid_pred: int
    pose_iou_threshold: float = POSE_IOU_THRESHOLD

    @property
    def mean_iou_ap(self) -> np.ndarray:
        """(T,) mean over the classes that have ground truth."""
        return _class_mean(self.iou_ap)

    @property
    def mean_pose_ap(self) -> np.ndarray:
        """(D, S) mean over the classes that have ground truth."""
        return _class_mean(self.pose_ap)

    def iou_at(self, threshold: float) -> np.ndarray:
        """(7,) AP per class then the mean, at one IoU threshold of ``iou_thresholds``."""
        k = _index(self.iou_thresholds, threshold, "IoU")
        return np.append(self.iou_ap[:, k], self.mean_iou_ap[k])

    def pose_at(self, degrees: float, cm: float) -> np.ndarray:
        """(7,) AP per class then the mean, at one (degrees, cm) threshold pair."""
        d = _index(self.degree_thresholds, degrees, "degree")
        s = _index(self.shift_thresholds, cm, "shift")
        return np.append(self.pose_ap[:, d, s], self.mean_pose_ap[d, s])

    def table(self) -> dict[str, dict[str, float]]:
        """The reported metrics (:data:`METRICS`): name -> {class name or "mean": AP in [0, 1]}."""
        out = {}
        for name, spec in METRICS.items():
            values = self.iou_at(spec[1]) if spec[0] == "iou" else self.pose_at(spec[1], spec[2])
            out[name] = dict(zip(list(CATEGORY_NAMES) + ["mean"], (float(v) for v in values)))
        return out


def _class_mean(per_class: np.ndarray) -> np.ndarray:
    present = ~np.isnan(per_class.reshape(len(per_class), -1)[:, 0])
    if not present.any():
        return np.full(per_class.shape[1:], np.nan)
    return per_class[present].mean(axis=0)


def _index(values: np.ndarray, x: float, what: str) -> int:
    hits = np.nonzero(np.isclose(values, x, rtol=0, atol=1e-9))[0]
    if not len(hits):
        raise KeyError(f"{what} threshold {x} was not evaluated; evaluated: {values.tolist()}")
    return int(hits[0])


def _stack(arrays: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    """Concatenate per-frame (n_f, *shape) arrays; (0, *shape) for none."""
    return np.concatenate([a.reshape((-1,) + shape) for a in arrays]) if arrays else np.zeros((0,) + shape)


def compute_ap_tables(frames: Sequence[FrameResult], iou_method: IoUMethod = "legacy", *,
                      iou_thresholds: np.ndarray = IOU_THRESHOLDS,
                      degree_thresholds: np.ndarray = DEGREE_THRESHOLDS,
                      shift_thresholds: np.ndarray = SHIFT_THRESHOLDS,
                      pose_iou_threshold: float = POSE_IOU_THRESHOLD) -> APResult:
    """NOCS IoU and pose AP of a set of frames, per class, over all thresholds.

    Per frame and class: predictions sorted by score; IoU matching (:func:`match_by_iou`) at
    each IoU threshold; pose matching (:func:`match_by_pose`) among the predictions and
    ground truths matched at IoU > ``pose_iou_threshold``. Matches of all frames are pooled
    per class and scored with VOC AP (:func:`ap_from_matches`).

    Legacy fidelity: IoUs are rounded to float32 before the threshold tests (NOCS stores them
    in a float32 array) and ties in scores or IoU are ordered as NOCS's reversed argsort.
    Departure: a class with no ground truth in the set gets NaN (NOCS: 0 or NaN) and is left
    out of the mean, so subsets without, e.g., laptops are not pulled down.
    """
    _check_method(iou_method)
    iou_thr = np.asarray(iou_thresholds, dtype=np.float64)
    deg_thr = np.asarray(degree_thresholds, dtype=np.float64)
    cm_thr = np.asarray(shift_thresholds, dtype=np.float64)
    match_thr = np.append(iou_thr, pose_iou_threshold)  # last row: the pose gate

    # All instances of the set in flat arrays; a group is one (frame, class) with its
    # predictions (score-sorted) and ground truths as flat indices, and its pairs' offset.
    pred_RTs = _stack([fr.pred_RTs for fr in frames], (4, 4))
    pred_scales = _stack([fr.pred_scales for fr in frames], (3,))
    pred_scores = _stack([fr.pred_scores for fr in frames], ())
    gt_RTs = _stack([fr.gt_RTs for fr in frames], (4, 4))
    gt_scales = _stack([fr.gt_scales for fr in frames], (3,))
    pred_start = np.cumsum([0] + [len(fr.pred_class_ids) for fr in frames])
    gt_start = np.cumsum([0] + [len(fr.gt_class_ids) for fr in frames])

    groups, pair_pred, pair_gt, pair_sym = [], [], [], []
    n_pairs = 0
    for f, fr in enumerate(frames):
        for c in range(1, N_CLASSES + 1):
            g = np.nonzero(fr.gt_class_ids == c)[0]
            p = np.nonzero(fr.pred_class_ids == c)[0]
            if not len(g) and not len(p):
                continue
            p = p[np.argsort(fr.pred_scores[p], kind="stable")[::-1]]  # as NOCS's reversed argsort
            groups.append((c, p + pred_start[f], g + gt_start[f], n_pairs))
            if len(p) and len(g):
                sym = ~fr.gt_handle_visibility[g] if c == MUG_ID else np.full(len(g), c in SYMMETRIC_IDS)
                pair_pred.append(np.repeat(p + pred_start[f], len(g)))
                pair_gt.append(np.tile(g + gt_start[f], len(p)))
                pair_sym.append(np.tile(sym, len(p)))
                n_pairs += len(p) * len(g)
    pair_pred = np.concatenate(pair_pred) if pair_pred else np.zeros(0, np.int64)
    pair_gt = np.concatenate(pair_gt) if pair_gt else np.zeros(0, np.int64)
    pair_sym = np.concatenate(pair_sym) if pair_sym else np.zeros(0, bool)
    pR, gR = pred_RTs[pair_pred], gt_RTs[pair_gt]
    ious = iou_3d_batch(pR, gR, pred_scales[pair_pred], gt_scales[pair_gt], pair_sym, iou_method)
    ious = ious.astype(np.float32)  # NOCS keeps IoUs in float32: same threshold tests
    degs, cms = rot_trans_error_batch(pR, gR, pair_sym)

    iou_scores = [[] for _ in range(N_CLASSES)]
    iou_hits = [[] for _ in range(N_CLASSES)]
    pose_scores = [[] for _ in range(N_CLASSES)]
    pose_hits = [[] for _ in range(N_CLASSES)]
    num_gt = np.zeros(N_CLASSES, dtype=np.int64)
    num_pred = np.zeros(N_CLASSES, dtype=np.int64)
    num_pose_gt = np.zeros(N_CLASSES, dtype=np.int64)
    for c, p, g, off in groups:
        k = c - 1
        P, G = len(p), len(g)
        num_gt[k] += G
        num_pred[k] += P
        if P == 0:
            continue
        scores = pred_scores[p]
        pair_iou = ious[off:off + P * G].reshape(P, G)
        pred_m, gt_m = match_by_iou(pair_iou, match_thr)
        iou_scores[k].append(scores)
        iou_hits[k].append(pred_m[:-1] >= 0)
        keep_p, keep_g = pred_m[-1] >= 0, gt_m[-1] >= 0
        num_pose_gt[k] += int(keep_g.sum())
        if not keep_p.any():
            continue
        sub = np.ix_(keep_p, keep_g)
        pose_m, _ = match_by_pose(degs[off:off + P * G].reshape(P, G)[sub],
                                  cms[off:off + P * G].reshape(P, G)[sub], deg_thr, cm_thr)
        pose_scores[k].append(scores[keep_p])
        pose_hits[k].append(pose_m >= 0)

    iou_ap = np.full((N_CLASSES, len(iou_thr)), np.nan)
    pose_ap = np.full((N_CLASSES, len(deg_thr), len(cm_thr)), np.nan)
    for k in range(N_CLASSES):
        if num_gt[k] == 0:
            continue
        s = np.concatenate(iou_scores[k]) if iou_scores[k] else np.zeros(0)
        m = np.concatenate(iou_hits[k], axis=1) if iou_hits[k] else np.zeros((len(iou_thr), 0), bool)
        iou_ap[k] = ap_from_matches(s, m, int(num_gt[k]))
        s = np.concatenate(pose_scores[k]) if pose_scores[k] else np.zeros(0)
        m = (np.concatenate(pose_hits[k], axis=2) if pose_hits[k]
             else np.zeros((len(deg_thr), len(cm_thr), 0), bool))
        pose_ap[k] = ap_from_matches(s, m.reshape(len(deg_thr) * len(cm_thr), len(s)),
                                     int(num_pose_gt[k])).reshape(len(deg_thr), len(cm_thr))
    n_invalid = int(sum(int((~fr.valid_pred).sum()) for fr in frames))
    return APResult(iou_method, iou_thr, deg_thr, cm_thr, iou_ap, pose_ap, num_gt, num_pred,
                    num_pose_gt, n_invalid, float(pose_iou_threshold))
