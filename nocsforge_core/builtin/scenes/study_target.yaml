# The target domain of the default synthetic-to-real study (configs/study_default.yaml): it
# differs from the training data (scenes/default.yaml, clean object depth) the way real
# REAL275-style data differs from CAMERA25-style training data, with built-in assets only.
#
# - Shapes: the study generates every frame into the val split (val_frames = frames), so only
#   the built-in held-out instance pool (procedural_meshes POOL_SIZES[...]["val"], disjoint
#   from the training pool) appears, and object sizes follow other box-diagonal ranges than
#   the category defaults of datagen/categories.py (real objects are not drawn from the
#   synthetic size prior). No shape augmentation (it would apply to train instances only).
# - Depth: Kinect-v1-class structured-light depth on the objects (augment/depth/,
#   simkinect of Handa et al. 2016 + Nguyen et al. 2012 axial noise, projector shadows and
#   dot-window holes), as a real sensor would measure them; the training data has the clean
#   rendered object depth over sensor-like background depth (as CAMERA25 does).
# - Camera and backgrounds: REAL275 intrinsics and the built-in held-out (val) backgrounds,
#   re-rendered for that camera; dimmer, warmer indoor lighting; stronger harmonisation.
#
#   nocsforge generate --scene scenes/study_target.yaml --out out/study/data/target \
#       --frames 120 --val-frames 120 --seed 1
name: study_target
description: default-study target domain - held-out shapes and sizes, structured-light depth, REAL275 camera, other lighting
camera:
  width: 640
  height: 480
  intrinsics: real
objects:
  source: builtin
  count: [3, 6]
  distractors: [1, 3]
  categories: {bottle: 1, bowl: 1, camera: 1, can: 1, laptop: 1, mug: 1}
  max_per_category: 3
  # Category defaults are bottle 0.16-0.32, bowl 0.13-0.24, camera 0.12-0.20, can 0.12-0.20,
  # laptop 0.30-0.48, mug 0.12-0.18 m: each range here overlaps the default one only in part.
  diagonal_m:
    bottle: [0.22, 0.36]
    bowl: [0.11, 0.19]
    camera: [0.15, 0.23]
    can: [0.10, 0.16]
    laptop: [0.38, 0.52]
    mug: [0.14, 0.20]
backgrounds:
  source: builtin
lights:
  ambient: [0.15, 0.35]
  directional: [1, 1]
  point: [1, 3]
  directional_intensity: [1.0, 2.5]
  point_intensity: [0.5, 1.5]
  color_temperature_k: [2700, 4500]
  match_background: true
placement:
  margin_m: 0.01
harmonize:
  enabled: true
  color_jitter: 0.1
  blur_sigma_px: [0.3, 1.2]
  match_noise: true
output:
  val_fraction: 1.0
  depth_sensor:
    - {name: depth, model: structured_light, p: 1.0}
