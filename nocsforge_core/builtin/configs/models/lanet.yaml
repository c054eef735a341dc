# LA-Net (Electronics 2024; built on HS-Pose, Zheng et al., CVPR 2023): HS-Pose's 3D graph
# convolutions with LS-Layers, Pyramid Split Attention and max-pooling (training/models/lanet.py;
# no public code: the choices where the paper is silent are listed by `nocsforge models`).
#   nocsforge train --config configs/models/lanet.yaml                 # cpu (default)
#   nocsforge train --config configs/models/lanet.yaml --recipe gpu   # the published recipe
# Published recipe: Ranger, batch 16, 150 epochs, HS-Pose's schedule (lr 1e-4, 1000 warm-up
# iterations, flat, then cosine from 72 %); HS-Pose's losses and augmentation; 1028 points.
default_recipe: cpu
seed: 0
device: auto
augment:
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: canonicalize_symmetric}
log: {every_steps: 25, tensorboard: true, progress: true}
recipes:
  gpu:
    out_dir: out/runs/lanet_gpu
    data:
      train:
        - {layout: camera25, root: data/NOCS, split: train, weight: 3}
        - {layout: real275, root: data/NOCS, split: train, weight: 1}
      val: [{layout: real275, root: data/NOCS, split: test, max_frames: 500}]
      n_points: 1028
      n_model_points: 1024
      batch_size: 16
      num_workers: 8
      cache_dir: out/cache
    model: {name: lanet}
    optim: {kind: ranger, lr: 1.0e-4, weight_decay: 0.0, grad_clip: null}
    schedule: {epochs: 150, kind: flat_anneal, warmup_steps: 1000, anneal_start: 0.72}
    val: {every_epochs: 5, max_batches: 50}
  cpu:                        # the quick dataset, 256 points, ~1/60 of the width; README: 12.0 min on one core of a 2-core VM (35 min loaded)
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
    schedule: {epochs: 20, kind: flat_anneal, warmup_steps: 50, anneal_start: 0.72}
    val: {every_epochs: 20}
