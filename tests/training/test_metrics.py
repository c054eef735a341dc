"""Tests of training.metrics: hand-computed IoUs and errors, an independent volume oracle,
the matching rules, VOC AP, and the whole AP pipeline against a plain loop reference."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from nocsforge_core.categories import BY_NAME
from nocsforge_core.geometry import make_RT, rotation_y
from training import metrics as M
from training.metrics import (DEGREE_THRESHOLDS, IOU_METHODS, SHIFT_THRESHOLDS, FrameResult,
                              ap_from_matches, compute_ap_tables, intersection_volume, iou_3d,
                              match_by_iou, match_by_pose, rot_trans_error, voc_ap)

BOTTLE, CAMERA, MUG = BY_NAME["bottle"].cls_id, BY_NAME["camera"].cls_id, BY_NAME["mug"].cls_id
I4 = np.eye(4)
ONES = np.ones(3)


def pose(R=np.eye(3), t=(0.0, 0.0, 0.0), s=1.0):
    return make_RT(R, np.asarray(t, float), s)


# ------------------------------------------------------------------ 3D IoU, hand-computed


def test_identical_boxes():
    # At the origin every corner of the unit box has a coordinate triple whose max - min is
    # 0 for (+,+,+) and (-,-,-): the legacy 8-D volumes are 0 and the IoU is 0 / 0.
    for m in ("aligned", "oriented"):
        assert iou_3d(I4, I4, ONES, ONES, CAMERA, method=m) == pytest.approx(1.0)
    assert math.isnan(iou_3d(I4, I4, ONES, ONES, CAMERA, method="legacy"))
    # At t = (0, 0, 2) the per-corner extents are [2, 1, 3, 2, 3, 2, 3, 2] (product 432 > 0):
    # intersection = union = 432, so legacy gives 1 too; also under any rotation.
    T = pose(Rotation.from_euler("xyz", [20, 30, 40], degrees=True).as_matrix(), (0.1, -0.2, 2.0), 0.3)
    for m in IOU_METHODS:
        assert iou_3d(pose(t=(0, 0, 2)), pose(t=(0, 0, 2)), ONES, ONES, CAMERA, method=m) == pytest.approx(1.0)
        assert iou_3d(T, T, [0.3, 0.8, 0.52], [0.3, 0.8, 0.52], CAMERA, method=m) == pytest.approx(1.0)


def test_concentric_unit_and_half_box():
    # The half box fills 1/8 of the unit box: corrected IoU 0.125; legacy NaN (documented).
    for m in ("aligned", "oriented"):
        assert iou_3d(I4, I4, ONES, ONES / 2, CAMERA, method=m) == pytest.approx(0.125)
    assert math.isnan(iou_3d(I4, I4, ONES, ONES / 2, CAMERA, method="legacy"))
    # Moved to z = 2 the legacy value is finite and wrong. Per corner (box_corners order),
    # unit box [min, max] of (x, y, z): extents [2, 1, 3, 2, 3, 2, 3, 2]; half box:
    # [2, 1.5, 2.5, 2, 2.5, 2, 2.5, 2]; overlaps [1.75, 1, 2.5, 1.75, 2.5, 1.75, 2.5, 1.75].
    T = pose(t=(0, 0, 2))
    inter = 1.75**4 * 2.5**3
    union = (2 * 1 * 3 * 2 * 3 * 2 * 3 * 2) + (2 * 1.5 * 2.5 * 2 * 2.5 * 2 * 2.5 * 2) - inter
    assert iou_3d(T, T, ONES / 2, ONES, CAMERA, method="legacy") == pytest.approx(inter / union)
    for m in ("aligned", "oriented"):
        assert iou_3d(T, T, ONES / 2, ONES, CAMERA, method=m) == pytest.approx(0.125)


def test_disjoint_boxes():
    # Unit boxes at x = 0 and x = 1.5 (a 0.5 m gap): no overlap. Legacy 8-D boxes: extents
    # [2, 1, 3, 2, 3, 2, 3, 2] and [2, 1.5, 3, 2.5, 2, 1, 3, 2], overlaps [2, 1, 3, 2, 2, 1, 3, 2]:
    # 144 / (432 + 270 - 144) = 8 / 31.
    A, B = pose(t=(0, 0, 2)), pose(t=(1.5, 0, 2))
    assert iou_3d(B, A, ONES, ONES, CAMERA, method="legacy") == pytest.approx(8 / 31)
    for m in ("aligned", "oriented"):
        assert iou_3d(B, A, ONES, ONES, CAMERA, method=m) == 0.0
        assert iou_3d(pose(t=(1.0, 0, 2)), A, ONES, ONES, CAMERA, method=m) == 0.0  # touching faces


def test_cube_rotated_45_degrees_about_y():
    # Two unit cubes, one turned 45 deg about y: the intersection is a regular octagonal
    # prism of inradius 1/2, area 8 tan(pi/8) / 4 = 2 (sqrt 2 - 1), so
    # IoU = 2 (sqrt 2 - 1) / (2 - 2 (sqrt 2 - 1)) = 1 / sqrt 2. Its axis-aligned box is
    # sqrt 2 x 1 x sqrt 2 (volume 2) containing the cube: corrected IoU 1 / 2.
    A, B = pose(t=(0, 0, 1)), pose(rotation_y(math.pi / 4), (0, 0, 1))
    assert iou_3d(B, A, ONES, ONES, CAMERA, method="oriented") == pytest.approx(1 / math.sqrt(2), abs=1e-12)
    assert iou_3d(B, A, ONES, ONES, CAMERA, method="aligned") == pytest.approx(0.5, abs=1e-12)
    # Swapping roles or moving both boxes rigidly leaves the exact IoU unchanged.
    G = pose(Rotation.from_rotvec([0.3, -1.1, 0.4]).as_matrix(), (0.2, 0.1, 0.9))
    assert iou_3d(A, B, ONES, ONES, CAMERA, method="oriented") == pytest.approx(1 / math.sqrt(2), abs=1e-12)
    assert iou_3d(G @ B, G @ A, ONES, ONES, CAMERA, method="oriented") == pytest.approx(1 / math.sqrt(2), abs=1e-12)


def test_symmetric_objects_rotated_about_y():
    size = np.array([0.3, 0.9, 0.31])
    size /= np.linalg.norm(size)
    gt = pose(rotation_y(0.4), (0.05, -0.02, 0.8), 0.2)
    pred = gt @ np.block([[rotation_y(math.radians(36)), np.zeros((3, 1))], [np.zeros((1, 3)), 1]])
    # 36 deg = 2 of the 20 symmetry steps: the bottle is matched exactly, the camera is not.
    assert rot_trans_error(pred, gt, BOTTLE) == pytest.approx((0.0, 0.0), abs=1e-6)
    deg, cm = rot_trans_error(pred, gt, CAMERA)
    assert deg == pytest.approx(36.0) and cm == pytest.approx(0.0)
    for m in IOU_METHODS:
        assert iou_3d(pred, gt, size, size, BOTTLE, method=m) == pytest.approx(1.0)
        assert iou_3d(pred, gt, size, size, CAMERA, method=m) < 0.95
    # Any turn about y costs a bottle nothing in rotation; a tilt costs its angle.
    for angle in (0.3, 1.7, 3.0):
        turned = gt @ np.block([[rotation_y(angle), np.zeros((3, 1))], [np.zeros((1, 3)), 1]])
        assert rot_trans_error(turned, gt, BOTTLE)[0] == pytest.approx(0.0, abs=1e-5)
    tilt = pose(Rotation.from_euler("x", 30, degrees=True).as_matrix()) @ gt
    tilt[:3, 3] = gt[:3, 3] + [0.03, 0.04, 0.0]
    assert rot_trans_error(tilt, gt, BOTTLE) == pytest.approx((30.0, 5.0))


def test_mug_with_and_without_visible_handle():
    size = np.array([0.8, 0.5, 0.3])
    size /= np.linalg.norm(size)
    gt = pose(rotation_y(1.0), (0.0, 0.0, 0.7), 0.15)
    pred = gt @ np.block([[rotation_y(math.radians(72)), np.zeros((3, 1))], [np.zeros((1, 3)), 1]])
    assert rot_trans_error(pred, gt, MUG, handle_visible=True)[0] == pytest.approx(72.0)
    assert rot_trans_error(pred, gt, MUG, handle_visible=False)[0] == pytest.approx(0.0, abs=1e-6)
    for m in IOU_METHODS:
        assert iou_3d(pred, gt, size, size, MUG, handle_visible=False, method=m) == pytest.approx(1.0)
        assert iou_3d(pred, gt, size, size, MUG, handle_visible=True, method=m) < 0.9


def test_rotation_error_normalises_scale_and_clips():
    R = Rotation.from_rotvec([0.0, 0.0, math.pi / 2]).as_matrix()
    deg, cm = rot_trans_error(pose(R, (0.1, 0.2, 0.3), 0.25), pose(np.eye(3), (0.1, 0.2, 0.3), 3.0), CAMERA)
    assert deg == pytest.approx(90.0) and cm == 0.0
    # Identical rotations: rounding puts the cosine a hair above 1; clipping gives 0, not NaN.
    Rs = Rotation.random(200, random_state=3).as_matrix()
    for R in Rs:
        T = pose(R, (0, 0, 1), 0.137)
        assert rot_trans_error(T, T, CAMERA)[0] == pytest.approx(0.0, abs=1e-5)
        assert rot_trans_error(T, T, BOTTLE)[0] == pytest.approx(0.0, abs=1e-5)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="RT1 must have shape"):
        iou_3d(np.eye(3), I4, ONES, ONES, CAMERA)
    with pytest.raises(ValueError, match="unknown IoU method 'exact'"):
        iou_3d(I4, I4, ONES, ONES, CAMERA, method="exact")
    # A prediction that is not a similarity never gets an IoU.
    assert math.isnan(iou_3d(np.zeros((4, 4)), I4, ONES, ONES, CAMERA, method="aligned"))


# ------------------------------------------------------------- legacy: loop transcription


def legacy_iou_loop(RT1, RT2, s1, s2, symmetric):
    """evaluation.md's description of NOCS compute_3d_iou_new, written as plain loops."""
    def one(A, B):
        def corners(RT, s):  # (3, 8): columns are camera-frame corners
            pts = [[sx * s[0] / 2, sy * s[1] / 2, sz * s[2] / 2, 1.0]
                   for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
            return (RT @ np.array(pts).T)[:3]
        c1, c2 = corners(A, s1), corners(B, s2)
        mx1, mn1, mx2, mn2 = c1.max(0), c1.min(0), c2.max(0), c2.min(0)  # axis 0: the bug
        lo, hi = np.maximum(mn1, mn2), np.minimum(mx1, mx2)
        inter = 0.0 if np.min(hi - lo) < 0 else float(np.prod(hi - lo))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.float64(inter) / (np.prod(mx1 - mn1) + np.prod(mx2 - mn2) - inter)
    if not symmetric:
        return one(RT1, RT2)
    best = 0
    for i in range(20):
        Ry = np.eye(4)
        Ry[:3, :3] = rotation_y(2 * math.pi * i / 20)
        best = max(best, one(RT1 @ Ry, RT2))  # Python max: a NaN never replaces
    return best


def test_legacy_iou_matches_loop_transcription():
    rng = np.random.default_rng(7)
    for k in range(60):
        gt = pose(Rotation.random(random_state=k).as_matrix(), rng.normal(0, 0.1, 3) + [0, 0, 0.8], 0.2)
        pred = pose(Rotation.random(random_state=100 + k).as_matrix(), gt[:3, 3] + rng.normal(0, 0.03, 3), 0.22)
        s1, s2 = rng.uniform(0.2, 1, 3), rng.uniform(0.2, 1, 3)
        for cls in (CAMERA, BOTTLE):
            ref = legacy_iou_loop(pred, gt, s1, s2, cls == BOTTLE)
            assert iou_3d(pred, gt, s1, s2, cls, method="legacy") == pytest.approx(ref, rel=1e-12)
    # At the origin the unrotated term is NaN: the symmetric max skips it, the asymmetric
    # IoU is NaN.
    ref = legacy_iou_loop(I4, I4, ONES, ONES / 2, True)
    assert np.isfinite(ref) and iou_3d(I4, I4, ONES, ONES / 2, BOTTLE, method="legacy") == pytest.approx(ref)


# ------------------------------------------------------ oriented IoU: independent oracle


def oracle_volume(c1, E1, c2, E2):
    """Intersection volume by scipy's halfspace intersection (Chebyshev centre by linprog)."""
    rows = []
    for c, E in ((c1, E1), (c2, E2)):
        for n in np.linalg.inv(E):  # local coordinate u_k = n . (x - c) in [-1, 1]
            rows += [np.r_[n, -n @ c - 1], np.r_[-n, n @ c - 1]]
    H = np.array(rows)
    norms = np.linalg.norm(H[:, :3], axis=1)
    res = linprog([0, 0, 0, -1], A_ub=np.c_[H[:, :3], norms], b_ub=-H[:, 3],
                  bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    if res.status == 2 or res.x[3] < 1e-9:  # infeasible or flat: no common interior
        return 0.0
    assert res.status == 0, res.message
    return ConvexHull(HalfspaceIntersection(H, res.x[:3]).intersections).volume


def test_oriented_volume_matches_halfspace_oracle():
    rng = np.random.default_rng(11)
    n = 150
    R1, R2 = Rotation.random(n, random_state=1).as_matrix(), Rotation.random(n, random_state=2).as_matrix()
    E1 = R1 * rng.uniform(0.05, 0.5, (n, 1, 3))
    E2 = R2 * rng.uniform(0.05, 0.5, (n, 1, 3))
    E2[:10] = E2[:10] @ np.array([[1, 0.4, 0], [0, 1, 0], [0.2, 0, 1]])  # parallelepipeds too
    c1, c2 = rng.normal(0, 0.2, (n, 3)), rng.normal(0, 0.2, (n, 3))
    got = intersection_volume(c1, E1, c2, E2)
    want = np.array([oracle_volume(c1[k], E1[k], c2[k], E2[k]) for k in range(n)])
    assert 30 < np.count_nonzero(want) < n  # the sample has overlapping and separate pairs
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12)


def test_oriented_volume_degenerate_configurations():
    # Coplanar tops and bottoms (a turn about the shared y axis), a shared face, a box inside
    # another, a corner touching a face: each against the oracle.
    h = np.array([0.2, 0.3, 0.1])
    cases = [
        (np.zeros(3), np.diag(h), np.zeros(3), rotation_y(0.5) * h),
        (np.zeros(3), np.diag(h), np.array([0.1, 0.0, 0.05]), rotation_y(1.2) * h),
        (np.zeros(3), np.diag(h), np.array([0.2, 0.0, 0.0]), np.diag(h)),  # half overlap, shared faces
        (np.zeros(3), np.diag(h), np.array([0.4, 0.0, 0.0]), np.diag(h)),  # touching: zero volume
        (np.zeros(3), np.diag(h), np.array([0.01, 0.02, 0.0]), np.diag(h / 3)),  # inside
    ]
    for c1, E1, c2, E2 in cases:
        got = intersection_volume(c1[None], E1[None], c2[None], E2[None])[0]
        assert got == pytest.approx(oracle_volume(c1, E1, c2, E2), rel=1e-7, abs=1e-12)


# ----------------------------------------------------------------------------- matching


def test_iou_matching_rules():
    thr = np.array([0.25, 0.5])
    # Strict >: an IoU equal to the threshold does not match.
    p, g = match_by_iou(np.array([[0.5]], np.float32), thr)
    assert p.tolist() == [[0], [-1]] and g.tolist() == [[0], [-1]]
    # Greedy by score: the first prediction takes its best ground truth, the second skips
    # the taken one and matches the next above threshold.
    p, g = match_by_iou(np.array([[0.9, 0.3], [0.95, 0.6]]), thr)
    assert p.tolist() == [[0, 1], [0, 1]]
    # Below the threshold: no match at 0.5 though 0.45 > 0.25 matches.
    p, _ = match_by_iou(np.array([[0.45, 0.4]]), thr)
    assert p.tolist() == [[0], [-1]]
    # A taken ground truth is skipped even when its IoU is below threshold.
    p, _ = match_by_iou(np.array([[0.9, 0.0], [0.2, 0.6]]), np.array([0.5]))
    assert p.tolist() == [[0, 1]]
    # NaN (legacy) is skipped without stopping the search.
    p, _ = match_by_iou(np.array([[np.nan, 0.6]]), thr)
    assert p.tolist() == [[1], [1]]


def test_pose_matching_rules():
    # Prediction 0 takes gt 1 (3 deg + 1 cm = 4 < 1 deg + 9 cm = 10, though gt 0 has the
    # smaller rotation error); prediction 1 then finds its only candidate taken.
    deg = np.array([[1.0, 3.0], [50.0, 2.0]])
    cm = np.array([[9.0, 1.0], [50.0, 1.0]])
    p, g = match_by_pose(deg, cm, np.array([10.0]), np.array([10.0]))
    assert p[0, 0].tolist() == [1, -1] and g[0, 0].tolist() == [-1, 0]
    # At 2 deg gt 1 is out of reach of prediction 0 (it takes gt 0 only without the 2 cm
    # bound) and goes to prediction 1.
    p, _ = match_by_pose(deg, cm, np.array([2.0, 10.0]), np.array([2.0, 100.0]))
    assert p[:, :, 0].tolist() == [[-1, 0], [1, 1]] and p[:, :, 1].tolist() == [[1, 1], [-1, -1]]
    # Inclusive thresholds: 5 deg and 2 cm match at (5, 2), not at (4.9, 2).
    p, _ = match_by_pose(np.array([[5.0]]), np.array([[2.0]]), np.array([4.9, 5.0]), np.array([2.0]))
    assert p[:, 0, 0].tolist() == [-1, 0]
    p, _ = match_by_pose(np.array([[np.nan]]), np.array([[0.0]]), np.array([360.0]), np.array([100.0]))
    assert p.ravel().tolist() == [-1]


# ----------------------------------------------------------------------------- AP


def test_voc_ap_tiny_example():
    # Ranked hits [TP, FP, TP] of 2 ground truths: recall [.5, .5, 1], precision [1, .5, 2/3];
    # monotone precision [1, 2/3, 2/3]: AP = .5 * 1 + .5 * 2/3.
    assert voc_ap([0.5, 0.5, 1.0], [1.0, 0.5, 2 / 3]) == pytest.approx(0.5 + 1 / 3)
    assert voc_ap([], []) == 0.0
    assert voc_ap([0.5, 0.5], [1.0, 0.5]) == pytest.approx(0.5)  # recall never reaches 1
    batch = voc_ap(np.array([[0.5, 0.5, 1.0], [0.0, 0.5, 1.0]]), np.array([[1.0, 0.5, 2 / 3], [0.0, 0.5, 2 / 3]]))
    np.testing.assert_allclose(batch, [0.5 + 1 / 3, 2 / 3])
    # Scores rank the hits, whatever their input order.
    ap = ap_from_matches(np.array([0.2, 0.9, 0.5]), np.array([[True, True, False]]), 2)
    assert ap[0] == pytest.approx(0.5 + 1 / 3)
    with pytest.raises(ValueError, match="one shape"):
        voc_ap([0.5], [1.0, 0.5])


def test_tied_scores_are_one_block():
    # [TP, FP] of 2 ground truths with one score: a single point (recall .5, precision .5),
    # AP .25 in either order (ranked TP first it would be .5, FP first .25).
    for matched in ([True, False], [False, True]):
        assert ap_from_matches(np.array([1.0, 1.0]), np.array([matched]), 2)[0] == pytest.approx(0.25)
    # A tie inside a longer ranking: [.9 TP], [.5 FP, .5 TP] -> points (1/3, 1), (2/3, 2/3).
    ap = ap_from_matches(np.array([0.5, 0.9, 0.5]), np.array([[True, True, False]]), 3)
    assert ap[0] == pytest.approx(1 / 3 * 1 + 1 / 3 * 2 / 3)
    # Frames in another order, constant scores: same AP.
    frames = random_frames(np.random.default_rng(21), 12)
    flat = [FrameResult(f.gt_class_ids, f.gt_RTs, f.gt_scales, f.pred_class_ids, f.pred_RTs, f.pred_scales,
                        np.ones(len(f.pred_scores)), f.gt_handle_visibility) for f in frames]
    a, b = compute_ap_tables(flat, "aligned"), compute_ap_tables(flat[::-1], "aligned")
    np.testing.assert_allclose(a.iou_ap, b.iou_ap)
    np.testing.assert_allclose(a.pose_ap, b.pose_ap)


def frame(gt=(), pred=(), source="test"):
    """gt: (cls, RT, scales[, handle_visible]); pred: (cls, RT, scales, score)."""
    return FrameResult(
        gt_class_ids=[g[0] for g in gt], gt_RTs=[g[1] for g in gt], gt_scales=[g[2] for g in gt],
        gt_handle_visibility=[g[3] if len(g) > 3 else 1 for g in gt],
        pred_class_ids=[p[0] for p in pred], pred_RTs=[p[1] for p in pred],
        pred_scales=[p[2] for p in pred], pred_scores=[p[3] for p in pred], source=source)


SIZE = np.array([0.5, 0.6, 0.62]) / np.linalg.norm([0.5, 0.6, 0.62])
GT_POSE = pose(rotation_y(0.3), (0.0, 0.05, 0.9), 0.2)


def test_empty_predictions_give_zero_ap():
    res = compute_ap_tables([frame(gt=[(CAMERA, GT_POSE, SIZE), (BOTTLE, GT_POSE, SIZE)])], "aligned")
    for name, row in res.table().items():
        assert row["camera"] == 0.0 and row["bottle"] == 0.0 and row["mean"] == 0.0, name
        assert math.isnan(row["laptop"])  # no ground truth: no AP, not in the mean
    assert res.num_gt.tolist() == [1, 0, 1, 0, 0, 0] and res.num_pred.sum() == 0


def test_more_predictions_than_ground_truths():
    # One camera; predictions by score: 0.9 concentric at 0.7 x the size (IoU 0.343), 0.8
    # and 0.7 exact. IoU50: [FP, TP, FP] -> precision [0, 1/2, 1/3] at recall [0, 1, 1]:
    # AP 0.5. IoU25: [TP, FP, FP]: AP 1. Pose: only the 0.9 prediction passed the IoU 0.1
    # gate (the others found the ground truth taken) and its pose is exact: AP 1.
    preds = [(CAMERA, GT_POSE, 0.7 * SIZE, 0.9), (CAMERA, GT_POSE, SIZE, 0.8), (CAMERA, GT_POSE, SIZE, 0.7)]
    for m in ("aligned", "oriented"):
        res = compute_ap_tables([frame(gt=[(CAMERA, GT_POSE, SIZE)], pred=preds)], m)
        assert res.iou_at(0.25)[2] == pytest.approx(1.0)
        assert res.iou_at(0.30)[2] == pytest.approx(1.0)
        assert res.iou_at(0.35)[2] == pytest.approx(0.5)
        assert res.iou_at(0.5)[2] == pytest.approx(0.5)
        assert res.pose_at(5, 2)[2] == pytest.approx(1.0)
        assert res.num_pose_gt[2] == 1
    # Two frames, two cameras: pooled ranking [TP .9, FP .8, TP .6, FP .5] at IoU50 ->
    # precision [1, 1/2, 2/3, 1/2], recall [.5, .5, 1, 1]: AP = .5 * 1 + .5 * 2/3.
    f1 = frame(gt=[(CAMERA, GT_POSE, SIZE)], pred=[(CAMERA, GT_POSE, SIZE, 0.9), (CAMERA, GT_POSE, 0.7 * SIZE, 0.5)])
    f2 = frame(gt=[(CAMERA, GT_POSE, SIZE)], pred=[(CAMERA, GT_POSE, 0.7 * SIZE, 0.8), (CAMERA, GT_POSE, SIZE, 0.6)])
    res = compute_ap_tables([f1, f2], "aligned")
    assert res.iou_at(0.5)[2] == pytest.approx(0.5 + 1 / 3)
    assert res.iou_at(0.5)[-1] == pytest.approx(0.5 + 1 / 3)  # mean over the one class present


def test_symmetry_and_handle_in_the_pipeline():
    turn = np.eye(4)
    turn[:3, :3] = rotation_y(math.radians(108))
    frames = [frame(gt=[(BOTTLE, GT_POSE, SIZE), (CAMERA, GT_POSE, SIZE), (MUG, GT_POSE, SIZE, 0),
                        (MUG, pose(t=(0.5, 0, 1.2), s=0.2), SIZE, 1)],
                    pred=[(BOTTLE, GT_POSE @ turn, SIZE, 0.9), (CAMERA, GT_POSE @ turn, SIZE, 0.9),
                          (MUG, GT_POSE @ turn, SIZE, 0.8), (MUG, pose(t=(0.5, 0, 1.2), s=0.2) @ turn, SIZE, 0.7)])]
    res = compute_ap_tables(frames, "oriented")
    assert res.iou_at(0.75)[[0, 2]].tolist() == [1.0, 0.0]  # bottle symmetric, camera not
    assert res.pose_at(5, 2)[[0, 2]].tolist() == [1.0, 0.0]
    # Mugs: the hidden-handle one is matched (recall 1/2 at rank 1), the visible one not.
    assert res.pose_at(5, 2)[5] == pytest.approx(0.5)
    assert res.pose_at(360, 100)[5] == pytest.approx(1.0)  # its position alone is right


def test_legacy_nan_never_matches():
    # Concentric camera boxes at the origin: legacy IoU NaN -> never matched; the corrected
    # IoU 0.125 matches at 0.1 but not at 0.25.
    f = frame(gt=[(CAMERA, I4, ONES)], pred=[(CAMERA, I4, ONES / 2, 0.5)])
    legacy, aligned = compute_ap_tables([f], "legacy"), compute_ap_tables([f], "aligned")
    assert legacy.iou_at(0.1)[2] == 0.0 and legacy.num_pose_gt[2] == 0
    assert aligned.iou_at(0.1)[2] == 1.0 and aligned.iou_at(0.25)[2] == 0.0
    assert aligned.pose_at(360, 100)[2] == 1.0 and legacy.pose_at(360, 100)[2] == 0.0


def test_iou_is_rounded_to_float32_before_the_threshold_test():
    # Concentric boxes with volume ratio 0.5 + 1e-10: IoU > 0.5 in float64 but 0.5 in the
    # float32 array NOCS stores, so not a match at 0.5 (strict >), as in the published code.
    k = np.cbrt(0.5 + 1e-10)
    assert iou_3d(GT_POSE, GT_POSE, k * SIZE, SIZE, CAMERA, method="aligned") > 0.5
    res = compute_ap_tables([frame(gt=[(CAMERA, GT_POSE, SIZE)], pred=[(CAMERA, GT_POSE, k * SIZE, 0.5)])], "aligned")
    assert res.iou_at(0.49)[2] == 1.0 and res.iou_at(0.5)[2] == 0.0


def test_invalid_prediction_pose_never_matches():
    f = frame(gt=[(CAMERA, GT_POSE, SIZE)], pred=[(CAMERA, np.zeros((4, 4)), SIZE, 0.9), (CAMERA, GT_POSE, SIZE, 0.1)])
    res = compute_ap_tables([f], "oriented")
    assert res.num_invalid_pred == 1
    assert res.iou_at(0.5)[2] == pytest.approx(0.5)  # [FP, TP]


def test_frame_validation_names_the_key():
    with pytest.raises(ValueError, match=r"f\.pkl: 'pred_RTs' has shape \(1, 3, 4\)"):
        FrameResult([3], [I4], [ONES], [3], [np.eye(4)[:3]], [ONES], [0.5], source="f.pkl")
    with pytest.raises(ValueError, match="1-based class ids"):
        FrameResult([0], [I4], [ONES], [], [], [], [], source="f.pkl")
    with pytest.raises(ValueError, match="'gt_RTs'\\[0\\] is not a similarity"):
        FrameResult([3], [np.zeros((4, 4))], [ONES], [], [], [], [], source="f.pkl")


# ------------------------------------------------------------ pipeline vs loop reference


def reference_tables(frames, method, iou_thr, pose_thr):
    """evaluation.md's protocol as plain loops, one threshold at a time: (IoU AP, pose AP)
    per class index, NaN for classes without ground truth."""
    def voc(hits, n_gt):
        if n_gt == 0:
            return 0.0
        tp, rec, prec = 0, [], []
        for k, h in enumerate(hits):
            tp += h
            rec.append(tp / n_gt)
            prec.append(tp / (k + 1))
        mrec, mpre = [0.0] + rec + [1.0], [0.0] + prec + [0.0]
        for i in range(len(mpre) - 2, -1, -1):
            mpre[i] = max(mpre[i], mpre[i + 1])
        return sum((mrec[i + 1] - mrec[i]) * mpre[i + 1] for i in range(len(mrec) - 1) if mrec[i + 1] != mrec[i])

    def iou_match(P, G, iou, thr):
        taken, got = set(), {}
        for i in P:
            got[i] = None
            for j in sorted(G, key=lambda j: -math.inf if math.isnan(iou[i, j]) else -iou[i, j]):
                if j in taken:
                    continue
                if iou[i, j] < thr:
                    break
                if iou[i, j] > thr:
                    taken.add(j)
                    got[i] = j
                    break
        return got, taken

    out_iou, out_pose = np.full(6, np.nan), np.full(6, np.nan)
    for c in range(1, 7):
        iou_recs, pose_recs, n_gt, n_pose_gt = [], [], 0, 0
        for fr in frames:
            G = [j for j in range(len(fr.gt_class_ids)) if fr.gt_class_ids[j] == c]
            P = sorted((i for i in range(len(fr.pred_class_ids)) if fr.pred_class_ids[i] == c),
                       key=lambda i: -fr.pred_scores[i])
            n_gt += len(G)
            iou, err = {}, {}
            for i in P:
                for j in G:
                    hv = fr.gt_handle_visibility[j]
                    iou[i, j] = np.float32(iou_3d(fr.pred_RTs[i], fr.gt_RTs[j], fr.pred_scales[i],
                                                  fr.gt_scales[j], c, hv, method))
                    err[i, j] = rot_trans_error(fr.pred_RTs[i], fr.gt_RTs[j], c, hv)
            got, _ = iou_match(P, G, iou, iou_thr)
            iou_recs += [(fr.pred_scores[i], got[i] is not None) for i in P]
            got, taken = iou_match(P, G, iou, 0.1)
            PP, GG = [i for i in P if got[i] is not None], [j for j in G if j in taken]
            n_pose_gt += len(GG)
            used = set()
            for i in PP:
                hit = False
                for j in sorted(GG, key=lambda j: err[i, j][0] + err[i, j][1]):
                    if j not in used and err[i, j][0] <= pose_thr[0] and err[i, j][1] <= pose_thr[1]:
                        used.add(j)
                        hit = True
                        break
                pose_recs.append((fr.pred_scores[i], hit))
        if n_gt:
            out_iou[c - 1] = voc([h for _, h in sorted(iou_recs, key=lambda r: -r[0])], n_gt)
            out_pose[c - 1] = voc([h for _, h in sorted(pose_recs, key=lambda r: -r[0])], n_pose_gt)
    return out_iou, out_pose


def random_frames(rng, n):
    frames = []
    for f in range(n):
        gt, pred = [], []
        for _ in range(rng.integers(0, 5)):
            c = int(rng.integers(1, 7))
            R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ rotation_y(rng.uniform(0, 6.3))
            T = pose(R, rng.normal(0, 0.15, 3) + [0, 0, 0.9], rng.uniform(0.1, 0.3))
            e = rng.uniform(0.3, 1, 3)
            gt.append((c, T, e / np.linalg.norm(e), int(rng.integers(0, 2))))
            for _ in range(rng.integers(0, 3)):  # 0-2 detections of it, noisy
                dR = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
                P = pose(dR @ R, T[:3, 3] + rng.normal(0, 0.02, 3), np.cbrt(np.linalg.det(T[:3, :3])) * rng.uniform(0.85, 1.15))
                pred.append((c, P, gt[-1][2] * rng.uniform(0.9, 1.1, 3), float(rng.uniform())))
        if rng.uniform() < 0.5:  # a false positive of a random class
            pred.append((int(rng.integers(1, 7)), pose(t=rng.normal(0, 0.2, 3) + [0, 0, 1], s=0.2), SIZE, float(rng.uniform())))
        frames.append(frame(gt, pred, source=f"random/{f}"))
    return frames


@pytest.mark.parametrize("method", IOU_METHODS)
def test_pipeline_matches_loop_reference(method):
    frames = random_frames(np.random.default_rng(5), 40)
    res = compute_ap_tables(frames, method)
    for thr in (0.25, 0.5, 0.75):
        ref_iou, _ = reference_tables(frames, method, thr, (360, 100))
        np.testing.assert_allclose(res.iou_at(thr)[:6], ref_iou, atol=1e-12)
    for pose_thr in ((5, 2), (10, 5), (360, 100)):
        _, ref_pose = reference_tables(frames, method, 0.5, pose_thr)
        np.testing.assert_allclose(res.pose_at(*pose_thr)[:6], ref_pose, atol=1e-12)
    # The sample is not trivial: APs strictly between 0 and 1 occur.
    assert np.any((res.iou_at(0.5)[:6] > 0.05) & (res.iou_at(0.5)[:6] < 0.95))


def test_pipeline_is_deterministic_and_thresholds_are_spds():
    frames = random_frames(np.random.default_rng(9), 15)
    a, b = compute_ap_tables(frames, "legacy"), compute_ap_tables(frames, "legacy")
    assert a.iou_ap.tobytes() == b.iou_ap.tobytes() and a.pose_ap.tobytes() == b.pose_ap.tobytes()
    assert len(M.IOU_THRESHOLDS) == 101 and M.IOU_THRESHOLDS[10] == 0.1
    assert DEGREE_THRESHOLDS[-1] == 360 and len(DEGREE_THRESHOLDS) == 62
    assert SHIFT_THRESHOLDS[-1] == 100 and SHIFT_THRESHOLDS[4] == 2.0 and len(SHIFT_THRESHOLDS) == 22
    with pytest.raises(KeyError, match="degree threshold 7.5 was not evaluated"):
        a.pose_at(7.5, 2)


# ------------------------------------------------------------------ depth errors (monocular)


def test_depth_errors_pair_by_ray_and_are_hand_computed():
    """Camera 1 at (0, 0.05, 0.9), diagonal 0.2 (angular radius 0.111 rad): the best-scored
    prediction looks 0.2 rad beside it and pairs with nothing; the next sits on its ray at
    1.08 x its depth (e = +0.08); the last also looks at camera 1, already taken, and stays
    unpaired. Camera 2 at (0.3, 0, 1): a prediction at 0.96 x (e = -0.04). A bottle has no
    prediction. An invalid pose never pairs."""
    cam1, cam2 = GT_POSE, pose(np.eye(3), (0.3, 0.0, 1.0), 0.2)
    t1 = cam1[:3, 3]
    beside = pose(np.eye(3), Rotation.from_euler("y", -0.2).apply(t1), 0.2)  # away from camera 2
    invalid = np.full((4, 4), np.nan)
    fr = frame(gt=[(CAMERA, cam1, SIZE), (CAMERA, cam2, SIZE), (BOTTLE, pose(t=(-0.3, 0, 1.2), s=0.2), SIZE)],
               pred=[(CAMERA, beside, SIZE, 0.95), (CAMERA, pose(rotation_y(1.0), 1.08 * t1, 0.3), SIZE, 0.9),
                     (CAMERA, pose(t=1.01 * t1, s=0.2), SIZE, 0.3), (CAMERA, pose(t=0.96 * cam2[:3, 3], s=0.2), SIZE, 0.5),
                     (BOTTLE, invalid, SIZE, 0.9)])
    e, cls, unpaired = M.depth_errors([fr])
    np.testing.assert_allclose(np.sort(e), [-0.04, 0.08], atol=1e-12)
    assert cls.tolist() == [CAMERA, CAMERA] and unpaired[CAMERA - 1] == 0 and unpaired[BOTTLE - 1] == 1
    table = M.depth_error_table([fr])
    row = table["classes"]["camera"]
    assert row["pairs"] == 2 and row["median_abs"] == pytest.approx(0.06) and row["median"] == pytest.approx(0.02)
    assert row["within_5"] == 0.5 and row["within_10"] == 1.0
    assert table["classes"]["bottle"] == {"pairs": 0, "unpaired_gt": 1, "median_abs": None, "median": None,
                                          "within_5": None, "within_10": None}
    assert table["mean"] == {k: row[k] for k in M.DEPTH_STATS}  # the one class with pairs
    # Greedy by score: the better-scored of two predictions on one ray takes the object.
    assert M.pair_by_ray(np.array([1.2 * t1, t1]), t1[None], np.array([0.2])).tolist() == [0, -1]
    assert M.pair_by_ray(np.zeros((1, 3)), t1[None], np.array([0.2])).tolist() == [-1]  # no ray at all
