# The quick recipe: trains the baseline on a 2-core CPU in about 10 minutes.
#   nocsforge generate --out out/quick --frames 500 --seed 0 --workers 2   # 400 train + 100 val frames
#   nocsforge train --config configs/quick.yaml
#   nocsforge predict --data out/quick --split val --checkpoint out/runs/quick/checkpoint.pt --out out/runs/quick/pred
#   nocsforge predict --data out/quick --split val --model trivial --cache-dir out/cache --out out/runs/quick/pred_trivial
#   nocsforge evaluate out/runs/quick/pred ; nocsforge evaluate out/runs/quick/pred_trivial
# The val split uses held-out object instances (obj_models/val): it measures category-level
# generalisation, and it is the tuning split (this recipe was chosen on it). The test split
# nothing is tuned on: a second seed's frames of those instances, read as its own folder's val:
#   nocsforge generate --out out/quick_test --frames 100 --val-frames 100 --seed 1 --workers 2
#   nocsforge predict --data out/quick_test --split val --checkpoint out/runs/quick/checkpoint.pt --out out/runs/quick/test
# Predictions use ground-truth masks as detections (training/predict.py).
# One run (seed 0, a shared 2-core CPU, an earlier generator: 1611 training instances), 2000 steps, 10.4 min;
# val mAP (aligned IoU; 5deg/cm with it) IoU50 / IoU75 / 5deg5cm / 10deg5cm = 90.9 / 59.8 /
# 38.2 / 55.2 against 38.0 / 0.2 / 0.1 / 2.3 for the trivial predictor (on today's data, README).
seed: 0
device: auto
threads: 1                    # one core for the model, one for the DataLoader worker (2-core CPU)
out_dir: out/runs/quick
data:
  train: [{layout: nocsforge, root: out/quick, split: train}]
  val: [{layout: nocsforge, root: out/quick, split: val}]
  n_points: 1024
  n_model_points: 256         # model surface points: the shape steps recompute size from them
  batch_size: 32
  num_workers: 1
  cache_dir: out/cache        # extracted frames are reused by later runs and by predict
augment:                      # augment.pipeline.DEFAULT_PIPELINE, applied per batch
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: box_cage, p: 0.3}
  - {name: nonlinear, p: 0.3, skip_if: box_cage}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
  - {name: outliers, p: 0.1}
  - {name: canonicalize_symmetric}
model:
  name: baseline
  params: {n_sample: 256, width: 64, centres: [64, 16], neighbours: [16, 16], embed_dim: 32}
optim: {lr: 2.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}
schedule: {epochs: 40, kind: cosine, warmup_steps: 100}
log: {every_steps: 25, tensorboard: true, progress: true}
val: {every_epochs: 5}
