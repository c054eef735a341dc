# The baseline estimator (training/models/baseline.py): a PointNet++-style encoder with
# category conditioning, 6D rotation, residual translation and size. No paper: both recipes
# are this project's.
#   nocsforge train --config configs/models/baseline.yaml                 # cpu (default)
#   nocsforge train --config configs/models/baseline.yaml --recipe gpu
# Data: the quick dataset (README, "The quick recipe"); point data.train / data.val elsewhere
# for CAMERA25 / REAL275 (training/data_config.py).
default_recipe: cpu
seed: 0
device: auto
data:
  train: [{layout: nocsforge, root: out/quick, split: train}]
  val: [{layout: nocsforge, root: out/quick, split: val}]
  n_points: 1024
  n_model_points: 256
  cache_dir: out/cache
augment:                      # augment.pipeline.DEFAULT_PIPELINE
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: box_cage, p: 0.3}
  - {name: nonlinear, p: 0.3, skip_if: box_cage}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
  - {name: outliers, p: 0.1}
  - {name: canonicalize_symmetric}
model: {name: baseline}
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:                        # the default model widths; not a published recipe (there is none)
    reference: {figure: "none published (this project's model): 100 passes over the training instances",
                source: "training/models/baseline.py"}
    out_dir: out/runs/baseline_gpu
    data: {batch_size: 64, num_workers: 8}
    optim: {kind: adamw, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}
    schedule: {epochs: 100, kind: cosine, warmup_steps: 500}
    val: {every_epochs: 5}
  cpu:                        # configs/quick.yaml: about 10 minutes on 2 cores
    reference: {figure: "this project's budget: 2,120 steps of 32 (40 passes over the quick dataset's 1,707 instances)",
                source: "configs/quick.yaml"}
    threads: 1
    out_dir: out/runs/baseline_cpu
    data: {batch_size: 32, num_workers: 1}
    model: {params: {n_sample: 256, width: 64, centres: [64, 16], neighbours: [16, 16], embed_dim: 32}}
    optim: {kind: adamw, lr: 2.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}
    schedule: {steps: 2120, epoch_steps: 53, kind: cosine, warmup_steps: 100}
    val: {every_epochs: 5}
