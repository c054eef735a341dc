# The synthetic-to-real gap of the default study's baseline, as a transfer report: the three
# "none" models of configs/studies/study_default.yaml (run that audit first; nothing is trained
# here) evaluated on the source's validation split and on the target domain, with the drop per
# metric and class.
#   nocsforge transfer --config configs/studies/transfer_default.yaml
# Without `checkpoints` it would train its own models (one per seed) from `sources` + `augment`.
name: transfer_default
out: out/transfer_default
sources:
  - {split: train, generate: {scene: scenes/default.yaml, out: out/study_default/data/source,
                              frames: 360, val_frames: 60, seed: 0, workers: 2}}
source_val: {split: val, generate: {scene: scenes/default.yaml, out: out/study_default/data/source,
                                    frames: 360, val_frames: 60, seed: 0, workers: 2}}
targets:
  target: {split: val, generate: {scene: scenes/study_target.yaml, out: out/study_default/data/target,
                                  frames: 120, val_frames: 120, seed: 1, workers: 2}}
augment: []
checkpoints:
  - out/study_default/runs/none/seed0/checkpoint.pt
  - out/study_default/runs/none/seed1/checkpoint.pt
  - out/study_default/runs/none/seed2/checkpoint.pt
train:
  device: cpu
  threads: 1
  data: {n_points: 512, n_model_points: 512, batch_size: 32}
  model:
    name: baseline
    params: {n_sample: 256, width: 48, centres: [64, 16], neighbours: [16, 16], embed_dim: 32}
  optim: {lr: 2.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}
  schedule: {epochs: 40, kind: cosine, warmup_steps: 50}
predict: {seed: 0, min_pixels: 32, pose_source: direct}
iou_methods: [aligned, legacy]
metrics: [IoU50, IoU75, legacy/IoU50, legacy/IoU75, 5deg2cm, 5deg5cm, 10deg5cm]
