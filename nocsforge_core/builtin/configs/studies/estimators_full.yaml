# The full estimators study: all six estimators x none / +linear shape / +non-linear shape /
# +depth sensor x 3 seeds (72 trainings), 360 source frames, each model with its cpu recipe's own
# steps (configs/models/<name>.yaml: 636-2,120 steps of 16, which clear the trivial predictor on
# the quick dataset, README). Not run: from the cpu recipes' measured walls (22-51 min each on a
# loaded 2-core VM, about 3.5 h for the six) x 12 runs per model, a cluster job:
#   nocsforge audit --config configs/studies/estimators_full.yaml --executor ray --address auto
# The small default that runs on 2 cores: configs/studies/estimators_default.yaml.
name: estimators_full
out: out/estimators_full

sources:
  - {split: train, generate: {scene: scenes/default.yaml, out: out/estimators_full/data/source,
                              frames: 360, val_frames: 60, seed: 0, workers: 2}}
targets:
  source_val: {split: val, generate: {scene: scenes/default.yaml, out: out/estimators_full/data/source,
                                      frames: 360, val_frames: 60, seed: 0, workers: 2}}
  target: {split: val, generate: {scene: scenes/study_target.yaml, out: out/estimators_full/data/target,
                                  frames: 60, val_frames: 60, seed: 1, workers: 2}}
gap_reference: source_val
baseline: none

variants:
  none: {label: none, augment: []}
  linear:
    label: +linear shape
    description: FS-Net box scaling (p 0.3, U(0.8, 1.2) per axis)
    augment: [{name: box_scale, p: 0.3, range: [0.8, 1.2]}]
  nonlinear:
    label: +non-linear shape
    description: GPV-Pose box cage (bowl, mug) or else RBP-Pose cubic warp, p 0.3 each
    augment: [{name: box_cage, p: 0.3}, {name: nonlinear, p: 0.3, skip_if: box_cage}]
  sensor:
    label: +depth sensor
    description: the same train frames rendered with structured-light object depth
    augment: []
    sources:
      - {split: train, generate: {scene: scenes/default.yaml, out: out/estimators_full/data/source_sensor,
                                  frames: 300, val_frames: 0, seed: 0, workers: 2,
                                  overrides: {output: {depth_sensor: [{name: depth, model: structured_light, p: 1.0}]}}}}

models:                      # each with its cpu recipe's own steps (636-2,120 of 16)
  baseline: {recipe: configs/models/baseline.yaml, label: baseline}
  query6dof: {recipe: configs/models/query6dof.yaml, label: Query6DoF}
  sgpa: {recipe: configs/models/sgpa.yaml, label: SGPA}
  lanet: {recipe: configs/models/lanet.yaml, label: LA-Net}
  gsnet: {recipe: configs/models/gsnet.yaml, label: GSNet}
  fapnet: {recipe: configs/models/fapnet.yaml, label: FAP-Net}
executor: local

seeds: [0, 1, 2]
jobs: 2
train:
  device: cpu
  threads: 1
  data: {n_points: 512, n_model_points: 512, batch_size: 16, num_workers: 0}
predict: {seed: 0, min_pixels: 32, pose_source: direct}
iou_methods: [aligned, legacy]
metrics: [IoU25, IoU50, 5deg5cm, 10deg5cm, 10deg10cm]
confidence: 0.95
