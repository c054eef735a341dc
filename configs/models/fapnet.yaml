# FAP-Net (training/models/fapnet.py): pose and size from RGB only at test time (a 256 x 256
# crop, its box and the intrinsics); depth and NOCS supervise training through PointNet++
# teachers, with a two-phase loss switched at epoch 10. No public code: the choices where the
# paper is silent are listed by `nocsforge models`. Its metrics are the paper's: IoU25/50/75,
# 10 cm, 10 deg, 10deg10cm (nocsforge evaluate computes them).
#   nocsforge train --config configs/models/fapnet.yaml                 # cpu (default)
#   nocsforge train --config configs/models/fapnet.yaml --recipe gpu   # the published recipe
# Published recipe: batch 24, 20 epochs (phase two from epoch 10); the paper gives no iteration
# count, so the gpu recipe is the one given in epochs (passes over the training instances).
default_recipe: cpu
seed: 0
device: auto
# The ground truth of y-symmetric instances canonicalised about y (SPD's rule): without it the L2
# rotation loss asks for an arbitrary spin about y.
augment: [{name: canonicalize_symmetric}]
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:
    reference: {batch: 24, figure: "20 epochs of batch 24, phase two from epoch 10 (iterations not stated)",
                source: "FAP-Net paper, implementation details"}
    out_dir: out/runs/fapnet_gpu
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
      crop_size: 256
      with_intrinsics: true
    model: {name: fapnet}
    optim: {kind: adam, lr: 1.0e-4, weight_decay: 0.0, grad_clip: null}
    schedule: {epochs: 20, kind: cosine, warmup_steps: 0}
    val: {every_epochs: 1, max_batches: 50}
  cpu:                        # the quick dataset, 64 x 64 crops, ~1/60 of the width; README: 13.8 min on one core of a 2-core VM, one other training beside it
    reference: {figure: "this project's budget: 1,696 steps of 16 (16 passes over the quick dataset's 1,707 instances)",
                source: "README, The CPU recipes on the quick dataset"}
    threads: 1
    out_dir: out/runs/fapnet_cpu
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
      with_intrinsics: true
    model:
      name: fapnet
      params: {feature_dim: 32, cnn_base: 8, psp_channels: 32, gfa_neighbours: 8, attn_heads: 2, head_dim: 64,
               pn2_npoints: [128, 32], pn2_radii: [[0.02, 0.04], [0.05, 0.1]], pn2_nsamples: [[8, 16], [8, 16]],
               pn2_sa_mlps: [[[16, 32], [16, 32]], [[32, 64], [32, 64]]], pn2_fp_mlps: [[32, 32], [64, 64]],
               switch_epoch: 4, feature_weight: 1.0}   # chosen on out/quick val (the tuning split); README: symmetric up-axis error 18 -> 9 deg
    optim: {kind: adam, lr: 1.0e-3, weight_decay: 0.0, grad_clip: 5.0}
    schedule: {steps: 1696, epoch_steps: 106, kind: cosine, warmup_steps: 50, min_lr_ratio: 0.0}
    val: {every_epochs: 16}
