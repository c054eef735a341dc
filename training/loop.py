"""The training loop of ``nocsforge train`` (the command is :mod:`training.train`).

- Seeded: the model is initialised under ``seed`` (in a forked RNG, the global state is left
  alone), the draws of training instances are a function of (seed, epoch, rank)
  (training.datasets.MixSampler, sources mixed by weight), the points of an instance of
  (seed, source, epoch, index), the augmentation generator of (seed, epoch, rank) and its
  state is checkpointed, so a resumed run continues bit-exactly. An epoch is as many draws
  as there are training instances, or ``schedule.epoch_steps`` batches when the schedule is
  given in steps (``schedule.steps``, the public code's iteration counts; the last epoch is
  cut at ``steps``).
- Checkpoints: ``OUT/checkpoint.pt`` after every epoch and when ``max_steps`` stops a run
  (written to a temporary file, then renamed: nocsforge_core.files.atomic_write), with model,
  optimiser, scheduler and augmentation-generator states, the position in the epoch and the
  config.
- Resume: automatic when ``OUT/checkpoint.pt`` exists and its config matches (everything but
  device, threads, workers, cache and logging); ``resume=True`` insists on a checkpoint,
  ``fresh`` starts over. A mismatching config is an error naming the first differing key.
- Logs (rank 0 only, :mod:`training.logs`): ``train_log.csv`` (step, lr, losses, samples/s,
  time shares of data loading / augmentation / optimisation), ``val_log.csv`` (per
  validation, :mod:`training.val_epoch`: losses, per-instance errors, NOCS mAP), TensorBoard
  under ``OUT/tb`` when the ``tensorboard`` package is installed, a tqdm progress bar,
  ``summary.json`` at the end.
- Devices and data parallelism: :mod:`training.distributed` (torchrun; DDP averages the
  gradients, ``batch_size`` is per process; only rank 0 writes files and validates; at the
  end the ranks compare SHA-256 digests of their weights in ``summary.json``).
- Augmentation: the config's ``augment`` block (``cfg.augment.pipeline``, built when the
  config loaded) is applied per batch on the training device after the batch is moved there.
  A model that declares its own ``symmetric_ids`` gets ``batch["symmetric"]`` (B,) bool from
  it first, which the augmentation's symmetric steps follow; otherwise they use the
  nocsforge_core.categories rule.
- Optimiser and LR schedule: :mod:`training.optim` (``optim.kind``, ``schedule.kind``);
  ``model.set_epoch(epoch)`` is called at the start of every epoch (0-based, also on resume).
- Inputs the model declares (``data.with_rgb``, ``with_intrinsics``, ``prior``) are added to
  the samples by :func:`build_datasets`; the prior is built once from the training models and
  cached (:mod:`training.priors`).

:func:`train` runs the steps in order: prepare the out dir, read the checkpoint to resume,
build the data, build the model and optimiser (restoring their state), then per epoch train,
validate and checkpoint, and finally write the summary.
"""
from __future__ import annotations

import json
import math
import multiprocessing
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from nocsforge_core.categories import NOCS
from nocsforge_core.files import atomic_write
from nocsforge_core.seeds import torch_seed
from training.config import ConfigError, TrainConfig, first_difference
from training.datasets import build_dataset, collate, to_device
from training.distributed import Dist, weights_digest
from training.inference import label_arrays, read_checkpoint
from training.logs import Logs
from training.models import PoseModel, build_model, category_means
from training.optim import make_optimizer
from training.optim import make_scheduler as make_lr_scheduler
from training.priors.build import cached_priors
from training.val_epoch import validate

CHECKPOINT = "checkpoint.pt"
RUN_FILES = (CHECKPOINT, "train_log.csv", "val_log.csv", "summary.json", "tb")  # what ``fresh`` deletes
TIMED = ("data", "augment", "step")  # the parts of a step whose time shares are logged


# -- pieces ------------------------------------------------------------------------------
def make_model(cfg: TrainConfig, categories=None) -> PoseModel:
    """The configured model for the training data's category set (None: NOCS), initialised
    under ``cfg.seed`` without touching global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        return build_model(cfg.model.name, cfg.model.params, categories)


def make_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig, total_steps: int,
                   steps_per_epoch: int | None = None):
    """Per-step LR schedule of ``cfg.schedule`` (training.optim: warm-up, then cosine,
    constant, step, flat_anneal; or onecycle)."""
    per_epoch = steps_per_epoch or max(1, total_steps // cfg.schedule.epochs)
    return make_lr_scheduler(opt, cfg.schedule, cfg.optim.lr, total_steps, per_epoch)


def save_checkpoint(state: dict, path: Path) -> None:
    """``torch.save`` to ``path`` atomically (a crash leaves the previous checkpoint)."""
    atomic_write(path, lambda fh: torch.save(state, fh))


def build_datasets(cfg: TrainConfig, progress: bool = False, with_val: bool = True):
    """(train dataset, its sampler factory, val dataset or None) from the config's sources
    (training.datasets.build_dataset; the val split is read in order, unaugmented). With
    ``data.prior`` both carry the prior built from the training models (training.priors,
    cached in ``data.cache_dir``, else in ``out_dir``)."""
    d = cfg.data
    kw = dict(n_points=d.n_points, seed=cfg.seed, cache_dir=d.cache_dir, n_model_points=d.n_model_points,
              workers=d.extract_workers, progress=progress, with_rgb=d.with_rgb, crop_size=d.crop_size,
              with_intrinsics=d.with_intrinsics)
    train_set, factory = build_dataset(d.train, **kw)
    val_set = build_dataset(d.val, **kw)[0] if d.val and with_val else None
    if d.prior is not None:
        table = cached_priors(train_set, d.prior, d.cache_dir if d.cache_dir is not None else cfg.out_dir)
        for ds in (train_set, val_set):
            if ds is not None:
                ds.set_prior(table["priors"])
    return train_set, factory, val_set


@dataclass
class _Data:
    train_set: object  # training.datasets.MixedDataset
    sampler_factory: object  # training.datasets.MixSamplerFactory
    val_loader: DataLoader | None
    per_rank: int  # draws per process and epoch
    steps_per_epoch: int
    epochs: int  # epochs of the run (training.config.ScheduleConfig.length)
    total_steps: int

    def epoch_len(self, epoch: int) -> int:
        """Steps of epoch ``epoch`` (0-based): the last one stops at ``total_steps``."""
        return max(0, min(self.steps_per_epoch, self.total_steps - epoch * self.steps_per_epoch))


@dataclass
class _Run:
    """What the epochs change and a checkpoint saves, and the run's timings."""

    model: torch.nn.Module  # the DDP wrapper under torchrun, else the model itself
    core: PoseModel
    opt: torch.optim.Optimizer
    sched: object
    pipeline: object  # augment.pipeline.Pipeline
    aug_gen: torch.Generator
    epoch: int = 0
    step_in_epoch: int = 0
    step: int = 0
    last_val: dict = field(default_factory=dict)
    timing: dict = field(default_factory=lambda: {k: 0.0 for k in TIMED})
    samples_seen: int = 0
    prior: torch.Tensor | None = None  # (6, P, 3) the category priors the samples carry (checkpointed)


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
    _check_data_roots(cfg)  # before out_dir is created: a bad config leaves nothing behind
    out = _prepare_out_dir(cfg, ctx, fresh)
    state = _resume_state(out / CHECKPOINT, cfg, resume)
    data = _build_data(cfg, ctx)
    run = _build_run(cfg, ctx, data, state)
    logs = Logs(out, ctx.main, cfg.log.tensorboard)
    run_start = time.perf_counter()
    stopped = False
    while run.epoch < data.epochs and not stopped:
        stopped = _train_epoch(cfg, ctx, run, data, logs, max_steps, state)
        state = None
        if run.step_in_epoch >= data.epoch_len(run.epoch):
            run.epoch += 1
            run.step_in_epoch = 0
            _validate_epoch(cfg, ctx, run, data, logs)
        _checkpoint(cfg, ctx, run, out / CHECKPOINT)
    return _finish(cfg, ctx, run, logs, out, time.perf_counter() - run_start)


def _check_data_roots(cfg: TrainConfig) -> None:
    """ConfigError naming the key of a data source whose root folder does not exist."""
    for block in ("train", "val"):
        for k, src in enumerate(getattr(cfg.data, block)):
            if not Path(src.root).is_dir():
                raise ConfigError(f"data.{block}[{k}].root: {src.root} is not a folder (expected a dataset root)")


def _prepare_out_dir(cfg: TrainConfig, ctx: Dist, fresh: bool) -> Path:
    """The out dir, created (rank 0), emptied of a previous run's files when ``fresh``."""
    out = Path(cfg.out_dir)
    if ctx.main:
        if fresh and out.exists():
            for name in RUN_FILES:
                p = out / name
                shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        out.mkdir(parents=True, exist_ok=True)
    ctx.barrier()
    return out


def _resume_state(ckpt_path: Path, cfg: TrainConfig, resume: bool | None) -> dict | None:
    """The checkpoint to continue (None: start afresh); its config must match ``cfg``."""
    if ckpt_path.exists():
        state = read_checkpoint(ckpt_path)  # weights_only: tensors and plain data only
        if "identity" not in state:
            raise ConfigError(f"{ckpt_path}: not a nocsforge training checkpoint (no 'identity'); "
                              "pass --fresh to start over or choose another out_dir")
        diff = first_difference(state["identity"], cfg.identity())
        if diff:
            raise ConfigError(f"{ckpt_path} was written with another config (first difference at {diff!r}); "
                              "pass --fresh to start over or choose another out_dir")
        return state
    if resume:
        raise ConfigError(f"--resume: no checkpoint at {ckpt_path}")
    return None


def _build_data(cfg: TrainConfig, ctx: Dist) -> _Data:
    """Training and validation data (rank 0 fills a shared extraction cache first)."""
    if ctx.world > 1 and cfg.data.cache_dir is not None and not ctx.main:
        ctx.barrier()  # let rank 0 fill the extraction cache first, then read it
    train_set, sampler_factory, val_set = build_datasets(cfg, progress=ctx.main and cfg.log.progress,
                                                         with_val=ctx.main)
    if ctx.world > 1 and cfg.data.cache_dir is not None and ctx.main:
        ctx.barrier()
    bs = cfg.data.batch_size
    per_rank = len(train_set) // ctx.world  # an epoch: as many draws as instances, split over ranks
    if per_rank // bs == 0:
        raise ConfigError(f"data.batch_size: {bs} is larger than the {per_rank} training instances per process")
    val_loader = None
    if val_set is not None and ctx.main:
        val_loader = DataLoader(val_set, batch_size=bs, shuffle=False, collate_fn=collate,
                                num_workers=cfg.data.num_workers, pin_memory=ctx.device.type == "cuda",
                                multiprocessing_context=loader_context(cfg.data.num_workers))
    per_epoch, epochs, total = cfg.schedule.length(per_rank // bs)
    # A schedule in steps may make an epoch longer than one draw per instance: draw that many. A
    # shorter one still draws one per instance and uses the first ones, so a recipe restated in
    # steps draws exactly what it drew in epochs (the README's cpu rows stay reproducible).
    return _Data(train_set, sampler_factory, val_loader, max(per_rank, per_epoch * bs), per_epoch, epochs, total)


def _build_run(cfg: TrainConfig, ctx: Dist, data: _Data, state: dict | None) -> _Run:
    """Model (with the size prior of the training labels, or the checkpoint's weights),
    optimiser, LR schedule and augmentation, restored from ``state`` when resuming."""
    device = ctx.device
    try:
        core = make_model(cfg, getattr(data.train_set, "categories", None)).to(device)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if state is None:  # the size prior: category means of the training labels (then checkpointed)
        cls_ids, sizes, _ = label_arrays(data.train_set)
        core.set_size_prior(category_means(cls_ids, sizes, fallback=core.mean_size.cpu().numpy(),
                                           n_classes=core.n_classes)[0])
    else:
        core.load_state_dict(state["model"])
    model = core
    if ctx.world > 1:
        model = torch.nn.parallel.DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None)
    opt = make_optimizer(core.parameters(), cfg.optim)
    sched = make_scheduler(opt, cfg, data.total_steps, data.steps_per_epoch)
    run = _Run(model, core, opt, sched, cfg.augment.pipeline, torch.Generator(device=device))
    table = data.train_set.datasets[0].prior_table
    run.prior = None if table is None else torch.from_numpy(np.array(table))
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        run.epoch, run.step_in_epoch, run.step = state["epoch"], state["step_in_epoch"], state["step"]
        run.last_val = state.get("last_val", {})
    return run


def loader_context(num_workers: int):
    """The start method of the DataLoader's workers: fork where the platform has it. A study
    trains in spawned processes (studies.runs), whose default start method is spawn; there
    every epoch's loader started workers that import torch and the package again and unpickle
    the dataset: ~10 s per epoch under load, two thirds of a short run. Forked workers start in
    milliseconds; the samples are the same (their seeds come from the sampler and the epoch)."""
    if num_workers <= 0 or "fork" not in multiprocessing.get_all_start_methods():
        return None
    return multiprocessing.get_context("fork")


def _train_epoch(cfg: TrainConfig, ctx: Dist, run: _Run, data: _Data, logs: Logs, max_steps: int | None,
                 state: dict | None) -> bool:
    """The rest of epoch ``run.epoch`` (all of it unless resuming inside it); True when
    ``max_steps`` stopped it."""
    device, bs = ctx.device, cfg.data.batch_size
    # Draws weighted by source (training.datasets.MixSampler), a function of (seed, epoch,
    # rank): resuming inside an epoch skips the draws already used.
    sampler = data.sampler_factory(num_samples=data.per_rank, epoch=run.epoch, rank=ctx.rank, world_size=ctx.world)
    data.train_set.set_epoch(run.epoch)
    run.core.set_epoch(run.epoch)
    epoch_len = data.epoch_len(run.epoch)
    order = list(sampler)[run.step_in_epoch * bs: epoch_len * bs]
    if run.step_in_epoch == 0 or state is None or "augment_generator" not in state:
        run.aug_gen.manual_seed(torch_seed(cfg.seed, run.epoch, ctx.rank))
    else:  # resuming inside an epoch: continue the generator where it stopped
        run.aug_gen.set_state(state["augment_generator"])
    loader = DataLoader(data.train_set, batch_size=bs, sampler=order, collate_fn=collate, drop_last=True,
                        num_workers=cfg.data.num_workers, pin_memory=device.type == "cuda",
                        multiprocessing_context=loader_context(cfg.data.num_workers))
    bar = tqdm(total=epoch_len, initial=run.step_in_epoch,
               desc=f"epoch {run.epoch + 1}/{data.epochs}",
               disable=not (ctx.main and cfg.log.progress), leave=False, dynamic_ncols=True)

    def new_window(t: float) -> dict:  # sums over the steps of one log row
        return {"loss": 0.0, "parts": {}, "n": 0, "samples": 0, "t": t, **{f"t_{k}": 0.0 for k in TIMED}}

    def sync() -> None:  # time GPU work where it happens, not where it is next waited for
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    stopped = False
    t0 = time.perf_counter()
    t_start, step_start = t0, run.step
    total_steps = min(data.total_steps, max_steps or 1 << 62)
    window = new_window(t0)
    # the model's own symmetric set (or its category set's rule) for the augmentation steps
    own_symmetry = run.core.symmetric_ids is not None or run.core.categories != NOCS
    for batch in loader:
        t1 = time.perf_counter()
        batch = to_device(batch, device, non_blocking=True)
        if own_symmetry:
            batch["symmetric"] = run.core.symmetric(batch)
        batch = run.pipeline.apply_torch(batch, run.aug_gen)
        sync()
        t2 = time.perf_counter()
        # Randomness inside a model (dropout, random point subsets, RANSAC draws) comes from
        # the global generator: seed it per step so that a resumed run repeats it exactly.
        torch.manual_seed(torch_seed(cfg.seed, run.step, ctx.rank, 1))
        pred = run.model(batch)
        loss, parts = run.core.loss(pred, batch)
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.optim.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(run.core.parameters(), cfg.optim.grad_clip)
        run.opt.step()
        run.sched.step()
        loss_value = float(loss.detach())  # also synchronises
        t3 = time.perf_counter()
        if not math.isfinite(loss_value):
            raise FloatingPointError(f"loss became {loss_value} at step {run.step} (epoch {run.epoch + 1})")
        run.step += 1
        run.step_in_epoch += 1
        n = len(batch["cls_id"])
        run.samples_seen += n * ctx.world
        for k, dt in (("data", t1 - t0), ("augment", t2 - t1), ("step", t3 - t2)):
            run.timing[k] += dt
            window[f"t_{k}"] += dt
        window["loss"] += loss_value
        for k, v in parts.items():
            window["parts"][k] = window["parts"].get(k, 0.0) + float(v.detach())
        window["n"] += 1
        window["samples"] += n * ctx.world
        bar.update(1)
        # the whole run's time left, at this epoch's mean step time (the bar's own ETA is the epoch's)
        left_s = (time.perf_counter() - t_start) / (run.step - step_start) * (total_steps - run.step)
        bar.set_postfix(loss=f"{loss_value:.4f}", run_left=f"{left_s / 60:.1f} min")
        if run.step % cfg.log.every_steps == 0 or run.step_in_epoch == epoch_len:
            dt = time.perf_counter() - window["t"]
            busy = sum(window[f"t_{k}"] for k in TIMED) or 1.0
            logs.write("train_log.csv", {
                "step": run.step, "epoch": run.epoch + run.step_in_epoch / data.steps_per_epoch,
                "lr": run.sched.get_last_lr()[0], "loss": window["loss"] / window["n"],
                **{f"loss_{k}": v / window["n"] for k, v in window["parts"].items()},
                "samples_per_s": window["samples"] / max(dt, 1e-9),
                **{f"share_{k}": window[f"t_{k}"] / busy for k in TIMED},
            }, run.step)
            window = new_window(time.perf_counter())
        t0 = time.perf_counter()
        if max_steps is not None and run.step >= max_steps:
            stopped = True
            break
    bar.close()
    return stopped


def _validate_epoch(cfg: TrainConfig, ctx: Dist, run: _Run, data: _Data, logs: Logs) -> None:
    """Validate after epoch ``run.epoch`` when it is due (every ``val.every_epochs`` and the last)."""
    if data.val_loader is None or not (run.epoch % cfg.val.every_epochs == 0 or run.epoch == data.epochs):
        return
    run.last_val = validate(run.core, data.val_loader, ctx.device, cfg.val.max_batches)
    logs.write("val_log.csv", {"step": run.step, "epoch": run.epoch, **run.last_val}, run.step)
    if ctx.main:
        print(f"[train] epoch {run.epoch}: " + ", ".join(f"{k}={v:.4g}" for k, v in run.last_val.items()),
              file=sys.stderr)


def _checkpoint(cfg: TrainConfig, ctx: Dist, run: _Run, path: Path) -> None:
    """Rank 0 saves everything a bit-exact resume needs; all ranks wait for it."""
    if ctx.main:
        save_checkpoint({
            "model": run.core.state_dict(), "optimizer": run.opt.state_dict(), "scheduler": run.sched.state_dict(),
            "augment_generator": run.aug_gen.get_state(), "epoch": run.epoch, "step_in_epoch": run.step_in_epoch,
            "step": run.step, "config": cfg.model_dump(mode="json"), "identity": cfg.identity(),
            "model_name": cfg.model.name, "model_params": cfg.model.params, "world_size": ctx.world,
            "last_val": run.last_val, "prior": run.prior,
            "categories": run.core.categories.to_dict(),  # what the heads' rows mean
        }, path)
    ctx.barrier()


def _finish(cfg: TrainConfig, ctx: Dist, run: _Run, logs: Logs, out: Path, wall: float) -> dict:
    """The run's summary (throughput, time shares, the ranks' weight digests, the last
    validation), written to ``OUT/summary.json`` by rank 0."""
    busy = sum(run.timing.values()) or 1.0
    digests = ctx.gather(weights_digest(run.core))
    summary = {
        "epochs_done": run.epoch, "steps": run.step, "world_size": ctx.world, "device": str(ctx.device),
        # Throughput of the training steps themselves (data + augmentation + optimisation).
        "samples_per_s": run.samples_seen / busy if run.samples_seen else 0.0, "wall_s": wall,
        "share_data": run.timing["data"] / busy, "share_augment": run.timing["augment"] / busy,
        "share_step": run.timing["step"] / busy, "weights_sha256": digests,
        "weights_identical": len(set(digests)) == 1, **run.last_val,
    }
    if ctx.main:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    logs.close()
    return summary
