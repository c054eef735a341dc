# SGPA (Chen & Dou, ICCV 2021; code github ck-kai/SGPA): structure-guided prior adaptation from
# depth points, an RGB crop and a category shape prior (training/models/sgpa.py).
#   nocsforge train --config configs/models/sgpa.yaml --recipe gpu   # the published recipe
#   nocsforge train --config configs/models/sgpa.yaml                # cpu (default)
# Published recipe (code): Adam lr 1e-4, batch 24, 15 epochs x 8000 iterations, lr x0.6 from
# epoch 6 and x0.3 from epoch 11; CAMERA:Real 3:1; colour jitter, +-1 cm shift, 1 mm point
# jitter; 192 x 192 crops; the prior is SPD's decoded mean embedding (1024 points).
# The gpu recipe is that in optimiser steps: 120k steps in epochs of 8,000, x0.6 after 40k
# and x0.3 after 80k (schedule.milestone_steps), whatever the dataset size. SGPA's code
# re-creates Adam at each decay (its moments restart); here they carry on (`nocsforge models`).
default_recipe: cpu
seed: 0
device: auto
augment:
  - {name: pose, p: 1.0, max_angle_deg: 0, max_shift_m: 0.01}
  - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
  - {name: canonicalize_symmetric}
  - {name: color_jitter}             # SPD's ColorJitter(0.2, 0.2, 0.2, 0.05), as SGPA's code
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:
    reference: {batch: 24, steps: 120000, figure: "15 epochs x 8,000 iterations of batch 24, lr x0.6 / x0.3 after epochs 5 / 10",
                source: "ck-kai/SGPA train.py"}
    out_dir: out/runs/sgpa_gpu
    data:
      train:
        - {layout: camera25, root: data/NOCS, split: train, weight: 3}
        - {layout: real275, root: data/NOCS, split: train, weight: 1}
      val: [{layout: real275, root: data/NOCS, split: test, max_frames: 500}]
      n_points: 1024
      n_model_points: 1024
      batch_size: 24
      num_workers: 8
      cache_dir: out/cache
      with_rgb: true
      crop_size: 192
      prior: {kind: mean_embedding, points: 1024}
    model: {name: sgpa}
    optim: {kind: adam, lr: 1.0e-4, weight_decay: 0.0, grad_clip: null}
    schedule: {steps: 120000, epoch_steps: 8000, kind: step, milestone_steps: [40000, 80000], factors: [0.6, 0.3]}
    val: {every_epochs: 1, max_batches: 50}
  cpu:                        # the quick dataset, ~1/40 of the width; README: 40 min (prior included) on a loaded 2-core VM
    reference: {figure: "this project's budget: 1,272 steps of 16 (12 passes over the quick dataset's 1,707 instances)",
                source: "README, The CPU recipes on the quick dataset"}
    threads: 1
    out_dir: out/runs/sgpa_cpu
    data:
      train: [{layout: nocsforge, root: out/quick, split: train}]
      val: [{layout: nocsforge, root: out/quick, split: val}]
      n_points: 384
      n_model_points: 256
      batch_size: 16
      num_workers: 1
      cache_dir: out/cache
      with_rgb: true
      crop_size: 64
      prior: {kind: mean_embedding, points: 256, autoencoder: {epochs: 20, width: 4}}
    model:
      name: sgpa
      params: {psp_width: 8, psp_dim: 16, n_prior: 256, n_keypoints: 32, feat_dim: 32, keypoint_hidden: 64,
               global_dim: 256, global_hidden: 64, head_hidden: [128, 64], pn_npoints: [128, 32],
               pn_radii: [[0.02, 0.04], [0.05, 0.1]], pn_nsamples: [[8, 16], [8, 16]],
               pn_sa_mlps: [[[16, 32], [16, 32]], [[32, 64], [32, 64]]], pn_fp_mlps: [[32, 32], [64, 64]]}
    optim: {kind: adam, lr: 1.0e-3, weight_decay: 0.0, grad_clip: 5.0}
    schedule: {steps: 1272, epoch_steps: 106, kind: cosine, warmup_steps: 50, min_lr_ratio: 0.0}
    val: {every_epochs: 12}
