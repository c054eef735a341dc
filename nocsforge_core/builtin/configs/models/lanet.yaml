# LA-Net (Electronics 2024; built on HS-Pose, Zheng et al., CVPR 2023): HS-Pose's 3D graph
# convolutions with LS-Layers, Pyramid Split Attention and max-pooling (training/models/lanet.py;
# no public code: the choices where the paper is silent are listed by `nocsforge models`).
#   nocsforge train --config configs/models/lanet.yaml                        # cpu (default)
#   nocsforge train --config configs/models/lanet.yaml --recipe gpu           # REAL275, as published
#   nocsforge train --config configs/models/lanet.yaml --recipe gpu_camera    # CAMERA25, as published
# Published recipe (LA-Net's text, HS-Pose's code for what it leaves open): CAMERA25 and REAL275
# trained separately (one recipe each), batch 16, 150 epochs of HS-Pose's 1,500 iterations
# (train_steps) = 225k steps, Ranger (lessw2020's defaults as HS-Pose uses them: betas 0.95 /
# 0.999, eps 1e-5, Lookahead k 6, alpha 0.5), lr 1e-4 with 1,000 warm-up iterations, flat, then
# cosine from 28 % of the run (LA-Net's text; HS-Pose's code anneals from 72 %: anneal_start: 0.72),
# gradient clip 5, HS-Pose's augmentation (box scale, R/t perturbation, box cage, point noise;
# its 2-D mask erosion is not available to training here, see `nocsforge models`); 1028 points.
default_recipe: cpu
seed: 0
device: auto
augment:                      # the cpu recipe's (box scale and R/t only; the gpu recipes add the rest)
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: canonicalize_symmetric}
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:                        # REAL275: trained on its own training split (LA-Net trains each dataset separately)
    reference: {batch: 16, steps: 225000, figure: "150 epochs x 1,500 iterations of batch 16, per dataset",
                source: "LA-Net paper, implementation details; HS-Pose config (train_steps 1500)"}
    out_dir: out/runs/lanet_gpu
    data:
      train: [{layout: real275, root: data/NOCS, split: train}]
      val: [{layout: real275, root: data/NOCS, split: test, max_frames: 500}]
      n_points: 1028
      n_model_points: 1024
      batch_size: 16
      num_workers: 8
      cache_dir: out/cache
    augment:                  # HS-Pose's (GPV-Pose's probabilities): box scale, R/t, box cage (bowl, mug), point noise
      - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
      - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
      - {name: box_cage, p: 0.3}
      - {name: jitter, p: 0.2, sigma_m: 0.001, clip_m: 0.005}
      - {name: canonicalize_symmetric}
    model: {name: lanet}
    optim: {kind: ranger, lr: 1.0e-4, weight_decay: 0.0, betas: [0.95, 0.999], eps: 1.0e-5, grad_clip: 5.0}
    schedule: {steps: 225000, epoch_steps: 1500, kind: flat_anneal, warmup_steps: 1000, anneal_start: 0.28}
    val: {every_epochs: 5, max_batches: 50}
  gpu_camera:                 # CAMERA25: trained on its own training split
    reference: {batch: 16, steps: 225000, figure: "150 epochs x 1,500 iterations of batch 16, per dataset",
                source: "LA-Net paper, implementation details; HS-Pose config (train_steps 1500)"}
    out_dir: out/runs/lanet_gpu_camera
    data:
      train: [{layout: camera25, root: data/NOCS, split: train}]
      val: [{layout: camera25, root: data/NOCS, split: val, max_frames: 500}]
      n_points: 1028
      n_model_points: 1024
      batch_size: 16
      num_workers: 8
      cache_dir: out/cache
    augment:                  # HS-Pose's (GPV-Pose's probabilities): box scale, R/t, box cage (bowl, mug), point noise
      - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
      - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
      - {name: box_cage, p: 0.3}
      - {name: jitter, p: 0.2, sigma_m: 0.001, clip_m: 0.005}
      - {name: canonicalize_symmetric}
    model: {name: lanet}
    optim: {kind: ranger, lr: 1.0e-4, weight_decay: 0.0, betas: [0.95, 0.999], eps: 1.0e-5, grad_clip: 5.0}
    schedule: {steps: 225000, epoch_steps: 1500, kind: flat_anneal, warmup_steps: 1000, anneal_start: 0.28}
    val: {every_epochs: 5, max_batches: 50}
  cpu:                        # the quick dataset, 256 points, ~1/60 of the width; README: 12.0 min on one core of a 2-core VM (35 min loaded)
    reference: {figure: "this project's budget: 2,120 steps of 16 (20 passes over the quick dataset's 1,707 instances)",
                source: "README, The CPU recipes on the quick dataset"}
    threads: 1
    out_dir: out/runs/lanet_cpu
    data:
      train: [{layout: nocsforge, root: out/quick, split: train}]
      val: [{layout: nocsforge, root: out/quick, split: val}]
      n_points: 256
      n_model_points: 256
      batch_size: 16
      num_workers: 1
      cache_dir: out/cache
    model:
      name: lanet
      params: {n_points: 256, widths: [16, 16, 32, 32, 64], supports: 3, neighbours: 8, psa_neighbours: [1, 2, 4],
               psa_reduction: 4, head_hidden: [128, 64]}
    optim: {kind: ranger, lr: 1.0e-3, weight_decay: 0.0, grad_clip: 5.0}
    schedule: {steps: 2120, epoch_steps: 106, kind: flat_anneal, warmup_steps: 50, anneal_start: 0.72}
    val: {every_epochs: 20}
