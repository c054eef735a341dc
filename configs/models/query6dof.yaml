# Query6DoF (Wang et al., ICCV 2023; code github hustvl/Query6DoF): learnable category queries
# on PointNet++ features of the depth points (training/models/query6dof.py).
#   nocsforge train --config configs/models/query6dof.yaml --recipe gpu   # the published recipe
#   nocsforge train --config configs/models/query6dof.yaml                # cpu (default)
# Published recipe: AdamW lr 1e-4, weight decay 1e-4, cosine decay per iteration, gradient
# clip 4, batch 60, 42k iterations, CAMERA25 + REAL275 train mixed; augmentation: box scale,
# R/t perturbation, box-cage, non-linear (p 0.3 each), point jitter (p 0.3), 1-10 outliers
# (p 0.1); symmetric classes bottle, bowl, can. Both recipes are given in optimiser steps
# (schedule.steps), so the gpu recipe runs the published 42k iterations whatever the dataset size.
default_recipe: cpu
seed: 0
device: auto
augment:
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: box_cage, p: 0.3}
  - {name: nonlinear, p: 0.3}
  - {name: jitter, p: 0.3, sigma_m: 0.001, clip_m: 0.005}
  - {name: outliers, p: 0.1}
  - {name: canonicalize_symmetric}
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:
    reference: {batch: 60, steps: 42000, figure: "42k iterations of batch 60 (2.52 M samples), cosine per iteration",
                source: "hustvl/Query6DoF config/run.py"}
    out_dir: out/runs/query6dof_gpu
    data:
      train:
        - {layout: camera25, root: data/NOCS, split: train, weight: 3}
        - {layout: real275, root: data/NOCS, split: train, weight: 1}
      val: [{layout: real275, root: data/NOCS, split: test, max_frames: 500}]
      n_points: 1024
      n_model_points: 1024
      batch_size: 60
      num_workers: 8
      cache_dir: out/cache
    model: {name: query6dof}
    optim: {kind: adamw, lr: 1.0e-4, weight_decay: 1.0e-4, grad_clip: 4.0}
    # The public code has no epochs: an epoch here (2,100 steps) only paces validation and checkpoints.
    schedule: {steps: 42000, epoch_steps: 2100, kind: cosine, warmup_steps: 0, min_lr_ratio: 0.0}
    val: {every_epochs: 1, max_batches: 50}
  cpu:                        # the quick dataset, ~1/25 of the width; README: 30 min on a loaded 2-core VM
    reference: {figure: "this project's budget: 636 steps of 16 (6 passes over the quick dataset's 1,707 instances)",
                source: "README, The CPU recipes on the quick dataset"}
    threads: 1
    out_dir: out/runs/query6dof_cpu
    data:
      train: [{layout: nocsforge, root: out/quick, split: train}]
      val: [{layout: nocsforge, root: out/quick, split: val}]
      n_points: 512
      n_model_points: 256
      batch_size: 16
      num_workers: 1
      cache_dir: out/cache
    model:
      name: query6dof
      params: {queries: 16, dim: 64, hidden: 128, point_hidden: 64, pose_dim: 256, head_hidden: 128,
               npoints: [128, 32], radii: [[0.02, 0.04], [0.05, 0.1]], nsamples: [[8, 16], [8, 16]],
               sa_mlps: [[[16, 32], [16, 32]], [[32, 64], [32, 64]]], fp_mlps: [[64, 64], [64, 64]]}
    optim: {kind: adamw, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 4.0}
    schedule: {steps: 636, epoch_steps: 106, kind: cosine, warmup_steps: 50, min_lr_ratio: 0.0}
    val: {every_epochs: 6}
