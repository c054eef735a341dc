# The default study's baseline measured on real frames nocsforge did not make: the three "none"
# models of configs/studies/study_default.yaml (run that audit first; nothing is trained here)
# evaluated on the source's validation split and on YCB-V's real test frames (BOP format,
# bop.felk.cvut.cz/datasets: ycbv_base.zip, ycbv_models.zip, ycbv_test_bop19.zip unpacked into
# data/ycbv), labelled by the built-in category map configs/bop/ycbv.yaml (cans, bottles, the
# bowl and the mug; the other objects are distractors). HOPE: a target
# `{layout: bop, root: data/hope, split: val}` (configs/bop/hope.yaml). See docs/bop.md for what
# the numbers mean: YCB-V's objects are a handful of instances, not unseen shapes.
#   nocsforge transfer --config configs/studies/transfer_ycbv.yaml
# Without `checkpoints` it would train its own models (one per seed) from `sources` + `augment`.
name: transfer_ycbv
out: out/transfer_ycbv
sources:
  - {split: train, generate: {scene: scenes/default.yaml, out: out/study_default/data/source,
                              frames: 360, val_frames: 60, seed: 0, workers: 2}}
source_val: {split: val, generate: {scene: scenes/default.yaml, out: out/study_default/data/source,
                                    frames: 360, val_frames: 60, seed: 0, workers: 2}}
targets:
  ycbv: {layout: bop, root: data/ycbv, split: test}   # the 900 images of test_targets_bop19.json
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
