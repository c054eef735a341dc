# The default synthetic-to-real study: which augmentations close how much of the gap between
# clean-depth synthetic training data and a target domain that differs the way real data does.
#
#   nocsforge audit --config configs/studies/study_default.yaml
#
# Sized for a 2-core CPU machine: about 1 hour in all (data ~12 min, 15 trainings ~40 min in
# 2 parallel single-thread jobs, evaluation ~3 min; see the numbers in the project report).
# Rerunning resumes: generated data, extracted instances, finished runs and evaluations are
# reused. Results: out/study_default/report.html (+ report.md, readme_table.md, *.csv).
#
# - Training data ("source"): scenes/default.yaml, built-in procedural meshes and backgrounds;
#   clean rendered object depth over sensor-like background depth, as CAMERA25 composes it.
# - source_val: the source's own val split (held-out instances and backgrounds, clean depth),
#   the reference of the gap.
# - target: scenes/study_target.yaml - held-out shapes and other sizes, structured-light object
#   depth, REAL275 camera, other lighting (see that file).
# - Variants: none / +linear shape (FS-Net box scaling) / +non-linear shape (GPV-Pose box cage
#   and RBP-Pose cubic warp, as Query6DoF mixes them) / +depth sensor / all. Training applies the
#   augment block to point batches, after back-projection, so a depth-sensor model cannot run
#   there: the "+depth sensor" variants train on the same train frames rendered with
#   structured-light object depth (same scene and seed; only output.depth_sensor differs, so
#   poses, masks, NOCS maps and colour are identical and only the depth changes). "+fitted
#   sensor" trains on the same frames generated from the scene `nocsforge fit` tuned to the
#   target's frames (depth sensor and harmonize; the target's labels unused). objects_only: the
#   target's background depth is the built-in backgrounds' own sensor depth, as the source's is.
name: study_default
out: out/study_default

sources:
  - {split: train, generate: {scene: scenes/default.yaml, out: out/study_default/data/source,
                              frames: 360, val_frames: 60, seed: 0, workers: 2}}
targets:
  source_val: {split: val, generate: {scene: scenes/default.yaml, out: out/study_default/data/source,
                                      frames: 360, val_frames: 60, seed: 0, workers: 2}}
  target: {split: val, generate: {scene: scenes/study_target.yaml, out: out/study_default/data/target,
                                  frames: 120, val_frames: 120, seed: 1, workers: 2}}
gap_reference: source_val
baseline: none

variants:
  none:
    label: none
    augment: []
  linear:
    label: +linear shape
    description: FS-Net box scaling (p 0.3, U(0.8, 1.2) per axis, one x-z factor for symmetric objects)
    augment: [{name: box_scale, p: 0.3, range: [0.8, 1.2]}]
  nonlinear:
    label: +non-linear shape
    description: GPV-Pose box cage (bowl, mug) or else RBP-Pose cubic warp, p 0.3 each
    augment: [{name: box_cage, p: 0.3}, {name: nonlinear, p: 0.3, skip_if: box_cage}]
  sensor:
    label: +depth sensor
    description: the same train frames rendered with structured-light object depth (a dataset, not a batch step)
    augment: []
    sources:
      - {split: train, generate: {scene: scenes/default.yaml, out: out/study_default/data/source_sensor,
                                  frames: 300, val_frames: 0, seed: 0, workers: 2,
                                  overrides: {output: {depth_sensor: [{name: depth, model: structured_light, p: 1.0}]}}}}
  fitted:
    label: +fitted sensor
    description: the same train frames from the scene that nocsforge fit tuned to the target's depth and colour (its labels unused)
    augment: []
    sources:
      - {split: train, generate: {scene: scenes/default.yaml, out: out/study_default/data/source_fitted,
                                  frames: 300, val_frames: 0, seed: 0, workers: 2,
                                  fit: {target: "out/study_default/data/target:nocsforge:val", frames: 24,
                                        max_frames: 120, budget: 60, seed: 0,
                                        objects_only: true}}}
  all:
    label: all
    description: linear + non-linear shape augmentation on the structured-light copy of the train frames
    augment: [{name: box_scale, p: 0.3, range: [0.8, 1.2]}, {name: box_cage, p: 0.3},
              {name: nonlinear, p: 0.3, skip_if: box_cage}]
    sources:
      - {split: train, generate: {scene: scenes/default.yaml, out: out/study_default/data/source_sensor,
                                  frames: 300, val_frames: 0, seed: 0, workers: 2,
                                  overrides: {output: {depth_sensor: [{name: depth, model: structured_light, p: 1.0}]}}}}

seeds: [0, 1, 2]
jobs: 2                      # two trainings at once, one torch thread each (faster than 1 x 2 threads here)
train:
  device: cpu
  threads: 1
  data: {n_points: 512, n_model_points: 512, batch_size: 32, num_workers: 0}
  model:
    name: baseline
    params: {n_sample: 256, width: 48, centres: [64, 16], neighbours: [16, 16], embed_dim: 32}
  optim: {lr: 2.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}
  schedule: {epochs: 40, kind: cosine, warmup_steps: 50}
predict: {seed: 0, min_pixels: 32, pose_source: direct}
iou_methods: [aligned, legacy]
metrics: [IoU50, IoU75, legacy/IoU50, legacy/IoU75, 5deg2cm, 5deg5cm, 10deg5cm]
confidence: 0.95
