# GSNet (training/models/gsnet.py): RGB + points + a category prior; reconstructs the instance
# model M and a correspondence matrix A (NOCS = A M); pose by RANSAC + Umeyama, refined against M
# by a non-paper similarity ICP (model.params.refine_iters: 0 and extent_quantile: 1.0 turn it off;
# its 20 iterations and 98th-percentile size were chosen on out/quick val, the tuning split).
# No public code and no published widths or recipe: an SPD-sized re-design, its choices listed
# by `nocsforge models`. GSNet publishes no recipe; the gpu recipe is SPD's (Tian et al., ECCV
# 2020; mentian/object-deformnet train_deform.py), which GSNet's losses (Chamfer x5 +
# correspondence smooth-L1 x1) come from: Adam lr 1e-4, batch 32, 50 epochs x 1,500 iterations
# (75k steps), lr x0.6 / 0.3 / 0.1 / 0.01 after epochs 10 / 20 / 30 / 40, CAMERA:Real 3:1,
# SPD's colour jitter, +-1 cm shift and 1 mm point jitter, its decoded mean-embedding prior.
#   nocsforge train --config configs/models/gsnet.yaml                 # cpu (default)
#   nocsforge train --config configs/models/gsnet.yaml --recipe gpu
default_recipe: cpu
seed: 0
device: auto
augment:
  - {name: pose, p: 1.0, max_angle_deg: 0, max_shift_m: 0.01}
  - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
  - {name: canonicalize_symmetric}
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:
    reference: {batch: 32, steps: 75000, figure: "SPD: 50 epochs x 1,500 iterations of batch 32, lr x0.6 / 0.3 / 0.1 / 0.01 after epochs 10 / 20 / 30 / 40",
                source: "mentian/object-deformnet train_deform.py (GSNet publishes no recipe)"}
    out_dir: out/runs/gsnet_gpu
    data:
      train:
        - {layout: camera25, root: data/NOCS, split: train, weight: 3}
        - {layout: real275, root: data/NOCS, split: train, weight: 1}
      val: [{layout: real275, root: data/NOCS, split: test, max_frames: 500}]
      n_points: 1024
      n_model_points: 1024
      batch_size: 32
      num_workers: 8
      cache_dir: out/cache
      with_rgb: true
      crop_size: 192
      prior: {kind: mean_embedding, points: 1024}
    augment:
      - {name: pose, p: 1.0, max_angle_deg: 0, max_shift_m: 0.01}
      - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
      - {name: canonicalize_symmetric}
      - {name: color_jitter}             # SPD's ColorJitter(0.2, 0.2, 0.2, 0.05)
    model: {name: gsnet}
    optim: {kind: adam, lr: 1.0e-4, weight_decay: 0.0, grad_clip: null}
    schedule: {steps: 75000, epoch_steps: 1500, kind: step, milestone_steps: [15000, 30000, 45000, 60000],
               factors: [0.6, 0.3, 0.1, 0.01]}
    val: {every_epochs: 1, max_batches: 50}
  cpu:                        # the quick dataset, 256 points, ~1/25 of the width; README: 18 min on a loaded 2-core VM
    reference: {figure: "this project's budget: 848 steps of 16 (8 passes over the quick dataset's 1,707 instances)",
                source: "README, The CPU recipes on the quick dataset"}
    threads: 1
    out_dir: out/runs/gsnet_cpu
    data:
      train: [{layout: nocsforge, root: out/quick, split: train}]
      val: [{layout: nocsforge, root: out/quick, split: val}]
      n_points: 256
      n_model_points: 256
      batch_size: 16
      num_workers: 1
      cache_dir: out/cache
      with_rgb: true
      crop_size: 64
      prior: {kind: medoid, points: 256}
    model:
      name: gsnet
      params: {n_prior: 256, rgb_dim: 8, cnn_base: 8, psp_channels: 32, gcn_dims: [16, 32], supports: 3,
               neighbours: 6, sph_dim: 16, sph_grid: [8, 16], local_dim: 64, global_dim: 256, head_dims: [128, 64],
               per_category_heads: false}   # as its README row was measured (SPD's per-category heads: true)
    optim: {kind: adam, lr: 1.0e-3, weight_decay: 0.0, grad_clip: 5.0}
    schedule: {steps: 848, epoch_steps: 106, kind: cosine, warmup_steps: 50, min_lr_ratio: 0.0}
    val: {every_epochs: 8}
