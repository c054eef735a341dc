"""``nocsforge train --config FILE``: the training loop.

- Seeded: the model is initialised under ``seed`` (in a forked RNG, the global state is left
  alone), the draws of training instances are a function of (seed, epoch, rank)
  (training.datasets.MixSampler, sources mixed by weight), the points of an instance of
  (seed, source, epoch, index), the augmentation generator of (seed, epoch, rank) and its
  state is checkpointed, so a resumed run continues bit-exactly. An epoch is as many draws
  as there are training instances.
- Checkpoints: ``OUT/checkpoint.pt`` after every epoch and when ``--max-steps`` stops a run
  (written to a temporary file, then ``os.replace``), with model, optimiser, scheduler and
  augmentation-generator states, the position in the epoch and the config.
- Resume: automatic when ``OUT/checkpoint.pt`` exists and its config matches (everything but
  device, threads, workers, cache and logging); ``--resume`` insists on a checkpoint,
  ``--fresh`` starts over. A mismatching config is an error naming the first differing key.
- Logs (rank 0 only): ``train_log.csv`` (step, lr, losses, samples/s, time shares of data
  loading / augmentation / optimisation), ``val_log.csv`` (per validation: losses, per-instance
  errors, NOCS mAP), TensorBoard under ``OUT/tb`` when the ``tensorboard`` package is
  installed, a tqdm progress bar, ``summary.json`` at the end.
- Devices: ``device: auto|cpu|cuda``. Data parallel: when launched by torchrun (``WORLD_SIZE``
  > 1) each process joins a process group (gloo on CPU, nccl on CUDA), takes its share of
  the draws and DDP averages the gradients (``batch_size`` is per process); only rank 0
  writes files and validates. At the end the ranks compare SHA-256 digests of their weights
  (``summary.json``).
  ``torchrun --nproc_per_node 2 -m training.train --config FILE``.
- Augmentation: the config's ``augment`` block (augment.pipeline.build_pipeline) is applied
  per batch on the training device after the batch is moved there.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from tqdm import tqdm

from augment.pipeline import build_pipeline
from nocsforge.geometry import make_RT
from training.config import ConfigError, TrainConfig, load_config
from training.datasets import build_dataset, collate, to_device
from training.metrics import FrameResult, compute_ap_tables, iou_3d_batch, rot_trans_error_batch
from training.model import PoseModel, build_model, symmetric_mask
from training.trivial import category_means

CHECKPOINT = "checkpoint.pt"


# -- set-up ------------------------------------------------------------------------------
def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when available, else cpu; ``cuda`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: 'cuda' was asked for but torch sees no CUDA device")
    return torch.device(name)


class Dist:
    """The process group of a torchrun launch, or a single process."""

    def __init__(self, device_name: str) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = resolve_device(device_name)
        if self.world > 1:
            if self.device.type == "cuda":
                self.device = torch.device("cuda", self.local_rank)
                torch.cuda.set_device(self.device)
            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def close(self) -> None:
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()


def make_model(cfg: TrainConfig) -> PoseModel:
    """The configured model, initialised under ``cfg.seed`` without touching global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        return build_model(cfg.model.name, cfg.model.params)


def make_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig, total_steps: int):
    """Per-step LR schedule: linear warm-up, then cosine to ``min_lr_ratio`` (or constant);
    ``onecycle`` is torch's OneCycleLR over the whole run."""
    s = cfg.schedule
    if s.kind == "onecycle":
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.optim.lr, total_steps=max(total_steps, 2))

    def factor(step: int) -> float:
        if step < s.warmup_steps:
            return (step + 1) / s.warmup_steps
        if s.kind == "constant":
            return 1.0
        progress = min(1.0, (step - s.warmup_steps) / max(1, total_steps - s.warmup_steps))
        return s.min_lr_ratio + (1 - s.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


def stream_seed(seed: int, *parts: int) -> int:
    """A 63-bit seed for one stream (epoch, rank, ...) derived from the run seed."""
    return int(np.random.SeedSequence([seed, *parts]).generate_state(2, np.uint64)[0] >> np.uint64(1))


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 of the state dict's bytes, in key order (exact equality across ranks)."""
    h = hashlib.sha256()
    for k, v in model.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def first_difference(a, b, prefix: str = "") -> str | None:
    """Dotted key of the first difference between two JSON-like values, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = first_difference(a.get(k), b.get(k), f"{prefix}{k}.")
            if d:
                return d
        return None
    return None if a == b else prefix.rstrip(".") or "<config>"


# -- data --------------------------------------------------------------------------------
def build_datasets(cfg: TrainConfig, progress: bool = False, with_val: bool = True):
    """(train dataset, its sampler factory, val dataset or None) from the config's sources
    (training.datasets.build_dataset; the val split is read in order, unaugmented)."""
    d = cfg.data
    kw = dict(n_points=d.n_points, seed=cfg.seed, cache_dir=d.cache_dir, n_model_points=d.n_model_points,
              workers=d.extract_workers, progress=progress)
    train_set, factory = build_dataset(d.train, **kw)
    val_set = build_dataset(d.val, **kw)[0] if d.val and with_val else None
    return train_set, factory, val_set


def label_arrays(dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cls_ids (K,), sizes (K, 3) m, rotations (K, 3, 3)) of every instance of a
    training.datasets MixedDataset / InstanceDataset, read from the extracted labels (no
    point sampling)."""
    parts = getattr(dataset, "datasets", [dataset])
    labels = [d.frame_instances(f).instances[j].label for d in parts for f, j in d.items]
    if not labels:
        raise ValueError("label_arrays: the dataset has no instances")
    return (np.array([lab.cls_id for lab in labels], np.int64),
            np.stack([lab.s * np.asarray(lab.nocs_extents, np.float64) for lab in labels]),
            np.stack([np.asarray(lab.R, np.float64) for lab in labels]))


# -- validation --------------------------------------------------------------------------
def nocs_poses(R, t, size) -> tuple[np.ndarray, np.ndarray]:
    """NOCS-format poses of metric predictions or labels: R (B, 3, 3), t (B, 3) m, size (B, 3)
    m (numpy or torch) -> (RTs (B, 4, 4) with s = ||size|| folded in, scales (B, 3) NOCS
    extents size / ||size||)."""
    R, t, size = (np.asarray(x.detach().cpu() if torch.is_tensor(x) else x, np.float64) for x in (R, t, size))
    s = np.linalg.norm(size, axis=1)
    RTs = np.stack([make_RT(R[k], t[k], s[k]) for k in range(len(s))]) if len(s) else np.zeros((0, 4, 4))
    return RTs, size / s[:, None]


@torch.no_grad()
def validate(model: PoseModel, loader: DataLoader, device: torch.device, max_batches: int | None = None) -> dict:
    """Mean loss parts, per-instance errors and NOCS AP over a validation loader.

    Per instance (training.metrics): rotation error in degrees (y axis only for symmetric
    instances), translation error in cm, the corrected ("aligned") 3D IoU; ``acc_*`` are the
    fractions of instances within the thresholds. ``map_*`` is the NOCS AP of the kept
    instances, grouped by frame, with ground-truth masks as detections (score 1): the
    oracle-detection setting. The full evaluation of a split is ``nocsforge predict`` +
    ``nocsforge evaluate``.
    """
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    rows: list[dict] = []
    frame_ids: list[str] = []
    n = 0
    for i, batch in enumerate(loader):
        if max_batches is not None and i >= max_batches:
            break
        batch = to_device(batch, device)
        pred = model(batch)
        _, parts = model.loss(pred, batch)
        b = len(batch["cls_id"])
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v) * b
        n += b
        pred_RTs, pred_scales = nocs_poses(pred["R"], pred["t"], pred["size"])
        gt_RTs, gt_scales = nocs_poses(batch["R"], batch["t"], batch["size"])
        rows.append({"class_ids": batch["cls_id"].cpu().numpy(), "handle_visible": batch["handle_visible"].cpu().numpy(),
                     "symmetric": symmetric_mask(batch["cls_id"], batch["handle_visible"]).cpu().numpy(),
                     "pred_RTs": pred_RTs, "pred_scales": pred_scales, "gt_RTs": gt_RTs, "gt_scales": gt_scales})
        frame_ids += list(batch.get("frame_id", [f"batch{i}"] * b))
    model.train(was_training)
    out = {f"val_loss_{k}": v / max(n, 1) for k, v in sums.items()}
    if not rows:
        return out
    r = {k: np.concatenate([x[k] for x in rows]) for k in rows[0]}
    deg, cm = rot_trans_error_batch(r["pred_RTs"], r["gt_RTs"], r["symmetric"])
    iou = iou_3d_batch(r["pred_RTs"], r["gt_RTs"], r["pred_scales"], r["gt_scales"], r["symmetric"], "aligned")
    out.update({"val_rot_deg_median": float(np.median(deg)), "val_t_cm_median": float(np.median(cm)),
                "val_iou_mean": float(np.nanmean(iou))})
    for d_, c_ in ((5, 2), (5, 5), (10, 5), (10, 10)):
        out[f"val_acc_{d_}deg{c_}cm"] = float(np.mean((deg <= d_) & (cm <= c_)))
    out["val_acc_iou50"] = float(np.mean(iou > 0.5))
    frames = []
    ids = np.array(frame_ids)
    for fid in dict.fromkeys(frame_ids):
        sel = ids == fid
        frames.append(FrameResult(
            gt_class_ids=r["class_ids"][sel], gt_RTs=r["gt_RTs"][sel], gt_scales=r["gt_scales"][sel],
            gt_handle_visibility=r["handle_visible"][sel], pred_class_ids=r["class_ids"][sel],
            pred_RTs=r["pred_RTs"][sel], pred_scales=r["pred_scales"][sel], pred_scores=np.ones(int(sel.sum())),
            source=str(fid)))
    table = compute_ap_tables(frames, "aligned").table()
    for name in ("IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg5cm"):
        out[f"val_map_{name}"] = table[name]["mean"]
    out["val_instances"] = int(n)
    return out


# -- logging -----------------------------------------------------------------------------
class Logs:
    """CSV files (appended across resumes) and optional TensorBoard, on rank 0 only."""

    def __init__(self, out_dir: Path, enabled: bool, tensorboard: bool) -> None:
        self.out_dir, self.enabled = out_dir, enabled
        self.tb = None
        if enabled and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # the tensorboard package is optional
                print("[train] tensorboard is not installed: logging to CSV only", file=sys.stderr)
            else:
                self.tb = SummaryWriter(str(out_dir / "tb"))

    def write(self, name: str, row: dict, step: int) -> None:
        if not self.enabled:
            return
        path = self.out_dir / name
        fields = list(row)
        new = not path.exists()
        if not new:
            with open(path, newline="") as f:
                header = next(csv.reader(f), None)
            if header != fields:  # a new column appeared (e.g. a loss part): keep a fixed header
                fields = header or fields
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        if self.tb is not None:
            prefix = name.split("_")[0]
            for k, v in row.items():
                if isinstance(v, (int, float)) and k not in ("step", "epoch"):
                    self.tb.add_scalar(f"{prefix}/{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


# -- the loop ----------------------------------------------------------------------------
def train(cfg: TrainConfig, *, resume: bool | None = None, fresh: bool = False, max_steps: int | None = None) -> dict:
    """Train as configured; returns the summary (also written to ``OUT/summary.json``).

    resume: None = automatic (resume when a checkpoint exists), True = require one.
    fresh: discard the out dir's checkpoint and logs first.
    max_steps: stop (and checkpoint) after this many optimiser steps in all.
    """
    threads = torch.get_num_threads()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    ctx = Dist(cfg.device)
    try:
        return _train(cfg, ctx, resume, fresh, max_steps)
    finally:
        ctx.close()
        torch.set_num_threads(threads)


def _train(cfg: TrainConfig, ctx: Dist, resume: bool | None, fresh: bool, max_steps: int | None) -> dict:

    out = Path(cfg.out_dir)
    ckpt_path = out / CHECKPOINT
    if ctx.main:
        if fresh and out.exists():
            for name in (CHECKPOINT, "train_log.csv", "val_log.csv", "summary.json", "tb"):
                p = out / name
                shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        out.mkdir(parents=True, exist_ok=True)
    ctx.barrier()
    state = None
    if ckpt_path.exists():
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        diff = first_difference(state["identity"], cfg.identity())
        if diff:
            raise ConfigError(f"{ckpt_path} was written with another config (first difference at {diff!r}); "
                              "pass --fresh to start over or choose another out_dir")
    elif resume:
        raise ConfigError(f"--resume: no checkpoint at {ckpt_path}")

    device = ctx.device
    if ctx.world > 1 and cfg.data.cache_dir is not None and not ctx.main:
        ctx.barrier()  # let rank 0 fill the extraction cache first, then read it
    train_set, sampler_factory, val_set = build_datasets(cfg, progress=ctx.main and cfg.log.progress,
                                                         with_val=ctx.main)
    if ctx.world > 1 and cfg.data.cache_dir is not None and ctx.main:
        ctx.barrier()
    model = make_model(cfg).to(device)
    if state is None:  # the size prior: category means of the training labels (then checkpointed)
        cls_ids, sizes, _ = label_arrays(train_set)
        model.set_size_prior(category_means(cls_ids, sizes, fallback=model.mean_size.cpu().numpy())[0])
    else:
        model.load_state_dict(state["model"])
    core = model
    if ctx.world > 1:
        model = torch.nn.parallel.DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None)

    bs = cfg.data.batch_size
    per_rank = len(train_set) // ctx.world  # an epoch: as many draws as instances, split over ranks
    steps_per_epoch = per_rank // bs
    if steps_per_epoch == 0:
        raise ConfigError(f"data.batch_size: {bs} is larger than the {per_rank} training instances per process")
    total_steps = steps_per_epoch * cfg.schedule.epochs
    opt = torch.optim.AdamW(core.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay,
                            betas=cfg.optim.betas)
    sched = make_scheduler(opt, cfg, total_steps)
    pipeline = build_pipeline(cfg.augment)
    aug_gen = torch.Generator(device=device)
    epoch, step_in_epoch, step = 0, 0, 0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        epoch, step_in_epoch, step = state["epoch"], state["step_in_epoch"], state["step"]
    logs = Logs(out, ctx.main, cfg.log.tensorboard)
    val_loader = None
    if val_set is not None and ctx.main:
        val_loader = DataLoader(val_set, batch_size=bs, shuffle=False, collate_fn=collate,
                                num_workers=cfg.data.num_workers, pin_memory=device.type == "cuda")

    timing = {"data": 0.0, "augment": 0.0, "step": 0.0}
    samples_seen = 0
    run_start = time.perf_counter()
    stopped = False
    last_val: dict = state.get("last_val", {}) if state is not None else {}

    def new_window(t: float) -> dict:  # sums over the steps of one log row
        return {"loss": 0.0, "parts": {}, "n": 0, "samples": 0, "t": t, **{f"t_{k}": 0.0 for k in timing}}

    def sync() -> None:  # time GPU work where it happens, not where it is next waited for
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    def checkpoint() -> None:
        if ctx.main:
            atomic_save({
                "model": core.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                "augment_generator": aug_gen.get_state(), "epoch": epoch, "step_in_epoch": step_in_epoch,
                "step": step, "config": cfg.model_dump(mode="json"), "identity": cfg.identity(),
                "model_name": cfg.model.name, "model_params": cfg.model.params, "world_size": ctx.world,
                "last_val": last_val,
            }, ckpt_path)
        ctx.barrier()

    while epoch < cfg.schedule.epochs and not stopped:
        # Draws weighted by source (training.datasets.MixSampler), a function of (seed, epoch,
        # rank): resuming inside an epoch skips the draws already used.
        sampler = sampler_factory(num_samples=per_rank, epoch=epoch, rank=ctx.rank, world_size=ctx.world)
        train_set.set_epoch(epoch)
        order = list(sampler)[step_in_epoch * bs: steps_per_epoch * bs]
        if step_in_epoch == 0 or state is None or "augment_generator" not in state:
            aug_gen.manual_seed(stream_seed(cfg.seed, epoch, ctx.rank))
        else:  # resuming inside an epoch: continue the generator where it stopped
            aug_gen.set_state(state["augment_generator"])
        state = None
        loader = DataLoader(train_set, batch_size=bs, sampler=order, collate_fn=collate, drop_last=True,
                            num_workers=cfg.data.num_workers, pin_memory=device.type == "cuda")
        bar = tqdm(total=steps_per_epoch, initial=step_in_epoch, desc=f"epoch {epoch + 1}/{cfg.schedule.epochs}",
                   disable=not (ctx.main and cfg.log.progress), leave=False, dynamic_ncols=True)
        t0 = time.perf_counter()
        window = new_window(t0)
        for batch in loader:
            t1 = time.perf_counter()
            batch = to_device(batch, device, non_blocking=True)
            batch = pipeline.apply_torch(batch, aug_gen)
            sync()
            t2 = time.perf_counter()
            pred = model(batch)
            loss, parts = core.loss(pred, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.optim.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(core.parameters(), cfg.optim.grad_clip)
            opt.step()
            sched.step()
            loss_value = float(loss.detach())  # also synchronises
            t3 = time.perf_counter()
            if not math.isfinite(loss_value):
                raise FloatingPointError(f"loss became {loss_value} at step {step} (epoch {epoch + 1})")
            step += 1
            step_in_epoch += 1
            n = len(batch["cls_id"])
            samples_seen += n * ctx.world
            for k, dt in (("data", t1 - t0), ("augment", t2 - t1), ("step", t3 - t2)):
                timing[k] += dt
                window[f"t_{k}"] += dt
            window["loss"] += loss_value
            for k, v in parts.items():
                window["parts"][k] = window["parts"].get(k, 0.0) + float(v.detach())
            window["n"] += 1
            window["samples"] += n * ctx.world
            bar.update(1)
            bar.set_postfix(loss=f"{loss_value:.4f}")
            if step % cfg.log.every_steps == 0 or step_in_epoch == steps_per_epoch:
                dt = time.perf_counter() - window["t"]
                busy = sum(window[f"t_{k}"] for k in timing) or 1.0
                logs.write("train_log.csv", {
                    "step": step, "epoch": epoch + step_in_epoch / steps_per_epoch, "lr": sched.get_last_lr()[0],
                    "loss": window["loss"] / window["n"],
                    **{f"loss_{k}": v / window["n"] for k, v in window["parts"].items()},
                    "samples_per_s": window["samples"] / max(dt, 1e-9),
                    **{f"share_{k}": window[f"t_{k}"] / busy for k in timing},
                }, step)
                window = new_window(time.perf_counter())
            t0 = time.perf_counter()
            if max_steps is not None and step >= max_steps:
                stopped = True
                break
        bar.close()
        if step_in_epoch >= steps_per_epoch:
            epoch += 1
            step_in_epoch = 0
            if val_loader is not None and (epoch % cfg.val.every_epochs == 0 or epoch == cfg.schedule.epochs):
                last_val = validate(core, val_loader, device, cfg.val.max_batches)
                logs.write("val_log.csv", {"step": step, "epoch": epoch, **last_val}, step)
                if ctx.main:
                    print(f"[train] epoch {epoch}: " + ", ".join(f"{k}={v:.4g}" for k, v in last_val.items()),
                          file=sys.stderr)
        checkpoint()

    wall = time.perf_counter() - run_start
    busy = sum(timing.values()) or 1.0
    digests = [weights_digest(core)]
    if ctx.world > 1:
        gathered = [None] * ctx.world
        dist.all_gather_object(gathered, digests[0])
        digests = gathered
    summary = {
        "epochs_done": epoch, "steps": step, "world_size": ctx.world, "device": str(device),
        # Throughput of the training steps themselves (data + augmentation + optimisation).
        "samples_per_s": samples_seen / busy if samples_seen else 0.0, "wall_s": wall,
        "share_data": timing["data"] / busy, "share_augment": timing["augment"] / busy,
        "share_step": timing["step"] / busy, "weights_sha256": digests,
        "weights_identical": len(set(digests)) == 1, **last_val,
    }
    if ctx.main:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    logs.close()
    return summary


# -- loading a trained model (predict, reports) -----------------------------------------------
def load_checkpoint_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[PoseModel, dict]:
    """(the model of a training checkpoint in eval mode on ``device``, its training config)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    state = torch.load(path, map_location="cpu", weights_only=False)
    for key in ("model", "model_name", "model_params", "config"):
        if key not in state:
            raise ValueError(f"{path}: not a nocsforge training checkpoint (no {key!r})")
    model = build_model(state["model_name"], state["model_params"])
    model.load_state_dict(state["model"])
    return model.to(device).eval(), state["config"]


# -- CLI -----------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="training config YAML (see training/config.py)")
    parser.add_argument("--out", default=None, help="override out_dir")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="override device")
    parser.add_argument("--epochs", type=int, default=None, help="override schedule.epochs")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true",
                       help="require a checkpoint in out_dir and continue it (a matching one is resumed anyway)")
    group.add_argument("--fresh", action="store_true", help="delete out_dir's checkpoint and logs first")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many optimiser steps")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
        overrides = {}
        if args.out:
            overrides["out_dir"] = Path(args.out)
        if args.device:
            overrides["device"] = args.device
        if overrides:
            cfg = cfg.model_copy(update=overrides)
        if args.epochs is not None:
            cfg = cfg.model_copy(update={"schedule": cfg.schedule.model_copy(update={"epochs": args.epochs})})
        if args.no_progress:
            cfg = cfg.model_copy(update={"log": cfg.log.model_copy(update={"progress": False})})
        summary = train(cfg, resume=True if args.resume else None, fresh=args.fresh, max_steps=args.max_steps)
    except ConfigError as err:
        print(f"nocsforge train: {err}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({k: v for k, v in summary.items() if k != "weights_sha256"}, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge train", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
