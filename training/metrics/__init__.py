"""The NOCS evaluation metric: 3D IoU, rotation / translation errors, matching, VOC AP.

Modules: :mod:`~training.metrics.frames` (the results of a frame), :mod:`~training.metrics.iou`
(with :mod:`~training.metrics.box_intersection`), :mod:`~training.metrics.pose_errors`,
:mod:`~training.metrics.matching`, :mod:`~training.metrics.ap` and the monocular diagnostic
:mod:`~training.metrics.depth_errors`; every public name is imported here.

This is the protocol behind the published REAL275 / CAMERA25 tables: the NOCS evaluation
code (Wang et al., "Normalized Object Coordinate Space for Category-Level 6D Object Pose and
Size Estimation", CVPR 2019) as copied into SPD (Tian et al., "Shape Prior Deformation for
Categorical 6D Object Pose and Size Estimation", ECCV 2020), re-implemented from its
description and vectorised.

Conventions
- Poses ``RT``: (4, 4) with ``s R`` in the 3x3 block and ``t`` in metres, mapping the NOCS
  frame (+y up, front -z, unit box diagonal) to the OpenCV camera frame (x right, y down,
  z forward). ``scales``: (3,) NOCS box extents (norm 1). The box of an instance is the
  axis-aligned box of extents ``scales`` centred at the NOCS origin, mapped by ``RT``.
- Class ids are 1-based (1 bottle ... 6 mug, :mod:`nocsforge_core.categories`). Bottle, bowl and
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
from training.metrics.ap import (DEGREE_THRESHOLDS, IOU_THRESHOLDS, METRICS, POSE_IOU_THRESHOLD, SHIFT_THRESHOLDS,
                                 APResult, ap_from_matches, compute_ap_tables, voc_ap)
from training.metrics.box_intersection import intersection_volume
from training.metrics.depth_errors import DEPTH_STATS, DEPTH_TOLERANCES, depth_error_table, depth_errors, pair_by_ray
from training.metrics.frames import N_CLASSES, FrameResult, valid_similarity
from training.metrics.iou import (IOU_METHOD_LABELS, IOU_METHODS, N_SYMMETRY_ROTATIONS, IoUMethod, box_corners_cam,
                                  iou_3d, iou_3d_batch)
from training.metrics.matching import match_by_iou, match_by_pose
from training.metrics.pose_errors import rot_trans_error, rot_trans_error_batch

__all__ = ["DEGREE_THRESHOLDS", "IOU_THRESHOLDS", "METRICS", "POSE_IOU_THRESHOLD", "SHIFT_THRESHOLDS", "APResult",
           "ap_from_matches", "compute_ap_tables", "voc_ap", "intersection_volume", "DEPTH_STATS", "DEPTH_TOLERANCES",
           "depth_error_table", "depth_errors", "pair_by_ray", "N_CLASSES", "FrameResult",
           "valid_similarity", "IOU_METHOD_LABELS", "IOU_METHODS", "N_SYMMETRY_ROTATIONS", "IoUMethod",
           "box_corners_cam", "iou_3d", "iou_3d_batch", "match_by_iou", "match_by_pose", "rot_trans_error",
           "rot_trans_error_batch"]
