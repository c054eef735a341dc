# Does an augmentation or a generation setting help *my* architecture? Estimators x none /
# +linear shape / +non-linear shape / +depth sensor x 3 seeds, on the default source
# (scenes/default.yaml) and target (scenes/study_target.yaml) domains, each model trained with
# its own CPU recipe (configs/models/<name>.yaml, the `cpu` block), shortened here.
#
#   nocsforge audit --config configs/studies/estimators_default.yaml                 # local processes
#   nocsforge audit --config configs/studies/estimators_default.yaml --executor ray --address auto
#
# Every row is read against the trivial predictor on the source's val split (studies.floor): a
# model that does not clear it is reported as "did not learn in this budget", with its numbers.
# This default holds the two models that responded to the variants in the earlier 55-step run
# (baseline, Query6DoF; SGPA, LA-Net, GSNet and FAP-Net stayed at or near 0 there), 300 steps of
# 16 each: 2 models x 4 variants x 3 seeds = 24 trainings. Run on the 2-core VM with other jobs
# beside it: every (model, variant) cleared the trivial predictor on source_val; the baseline's
# runs took 33-170 s, Query6DoF's 524-710 s two at a time (README, "The default, as run").
# All six estimators with their recipes' own steps: configs/studies/estimators_full.yaml (not
# run; about 12 x 3.5 h of single trainings here, a cluster job).
# Results: out/estimators_default/report.html (models x variants tables: each variant's effect
# per model, and the share of each model's own gap closed), models/<model>/report.html.
name: estimators_default
out: out/estimators_default

sources:
  - {split: train, generate: {scene: scenes/default.yaml, out: out/estimators_default/data/source,
                              frames: 120, val_frames: 30, seed: 0, workers: 2}}
targets:
  source_val: {split: val, generate: {scene: scenes/default.yaml, out: out/estimators_default/data/source,
                                      frames: 120, val_frames: 30, seed: 0, workers: 2}}
  target: {split: val, generate: {scene: scenes/study_target.yaml, out: out/estimators_default/data/target,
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
      - {split: train, generate: {scene: scenes/default.yaml, out: out/estimators_default/data/source_sensor,
                                  frames: 90, val_frames: 0, seed: 0, workers: 2,
                                  overrides: {output: {depth_sensor: [{name: depth, model: structured_light, p: 1.0}]}}}}

models:                      # 300 steps of 16: ~27 passes over the 176 training instances of 120 frames
  baseline: {recipe: configs/models/baseline.yaml, label: baseline, train: {schedule: {steps: 300, epoch_steps: 11}}}
  query6dof: {recipe: configs/models/query6dof.yaml, label: Query6DoF, train: {schedule: {steps: 300, epoch_steps: 11}}}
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
