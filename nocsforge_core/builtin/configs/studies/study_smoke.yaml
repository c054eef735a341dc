# A smoke version of configs/studies/study_default.yaml: the same variants, data recipe and
# report, with 1 seed, tiny data and 2 epochs, to check the pipeline end to end in a few
# minutes (its numbers mean nothing; the report says so).
#   nocsforge audit --config configs/studies/study_smoke.yaml
name: study_smoke
out: out/study_smoke
sources:
  - &source {generate: {scene: scenes/default.yaml, out: out/study_smoke/data/source, frames: 30, val_frames: 6, seed: 0, workers: 2}, split: train}
targets:
  source_val: {generate: {scene: scenes/default.yaml, out: out/study_smoke/data/source, frames: 30, val_frames: 6, seed: 0, workers: 2}, split: val}
  target: {generate: {scene: scenes/study_target.yaml, out: out/study_smoke/data/target, frames: 12, val_frames: 12, seed: 1, workers: 2}, split: val}
gap_reference: source_val
baseline: none
variants:
  none: {label: none, augment: []}
  linear: {label: +linear shape, augment: [{name: box_scale, p: 0.3, range: [0.8, 1.2]}]}
  nonlinear:
    label: +non-linear shape
    augment: [{name: box_cage, p: 0.3}, {name: nonlinear, p: 0.3, skip_if: box_cage}]
  sensor:
    label: +depth sensor
    description: trains on the same train frames rendered with structured-light object depth
    augment: []
    sources:
      - {generate: {scene: scenes/default.yaml, out: out/study_smoke/data/source_sensor, frames: 24, val_frames: 0, seed: 0, workers: 2,
                    overrides: {output: {depth_sensor: [{name: depth, model: structured_light, p: 1.0}]}}}, split: train}
  fitted:
    label: +fitted sensor
    augment: []
    sources:
      - {generate: {scene: scenes/default.yaml, out: out/study_smoke/data/source_fitted, frames: 24, val_frames: 0, seed: 0, workers: 2,
                    fit: {target: "out/study_smoke/data/target:nocsforge:val", frames: 3, max_frames: 12, budget: 12, objects_only: true}}, split: train}
  all:
    label: all
    augment: [{name: box_scale, p: 0.3, range: [0.8, 1.2]}, {name: box_cage, p: 0.3}, {name: nonlinear, p: 0.3, skip_if: box_cage}]
    sources:
      - {generate: {scene: scenes/default.yaml, out: out/study_smoke/data/source_sensor, frames: 24, val_frames: 0, seed: 0, workers: 2,
                    overrides: {output: {depth_sensor: [{name: depth, model: structured_light, p: 1.0}]}}}, split: train}
seeds: [0]
jobs: 2
train:
  device: cpu
  threads: 1
  data: {n_points: 256, n_model_points: 256, batch_size: 16}
  model: {name: baseline, params: {n_sample: 64, width: 16, centres: [16, 8], neighbours: [8, 4], embed_dim: 8}}
  optim: {lr: 2.0e-3}
  schedule: {epochs: 2, kind: cosine}
predict: {seed: 0}
