"""The runs of a study: training every (variant, seed) that has not finished (in parallel
processes when asked), then predicting and evaluating every run on every target, each step
skipped when its stamp says it is done."""
from __future__ import annotations

import json
import os
import pickle
import shutil
import socket
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Sequence

from datagen.executors import exit_with_parent
from nocsforge_core.files import sha256_file
from training.config import TrainConfig, first_difference
from training.evaluate import evaluate, frame_from_dict
from training.inference import load_checkpoint
from training.loop import build_datasets, train
from training.predict import PreparedFrames, model_inputs, predict_prepared
from nocsforge_core.report import write_json
from studies.config import AuditError, DataSpec, Log, StudyConfig, all_data, log_stderr
from studies.data import data_stamp, generated_complete, prepare_target
from studies.progress import phase_bar


@dataclass(frozen=True)
class RunSpec:
    """One trained model of a study: its validated training config (None for a given checkpoint)."""

    variant: str
    seed: int
    run_dir: Path
    train_config: TrainConfig | None = None
    checkpoint: Path | None = None

    @property
    def checkpoint_path(self) -> Path:
        return self.checkpoint if self.checkpoint is not None else self.run_dir / "checkpoint.pt"


@dataclass
class RunRecord:
    variant: str
    seed: int
    run_dir: Path
    status: str  # trained | reused | given
    train_summary: dict = field(default_factory=dict)
    evals: dict[str, dict] = field(default_factory=dict)  # target -> training.evaluate summary


def warm_cache(cfg: TrainConfig) -> None:
    """Extract a run's training instances into the shared cache and sample its model points
    (what the first epoch of every run would otherwise do, in each process at once)."""
    train_set = build_datasets(cfg, with_val=False)[0]
    n = cfg.data.n_model_points
    if n:
        for part in train_set.datasets:
            ids = {part.frame_instances(f).instances[j].label.model_id for f, j in part.items}
            for model_id in sorted(ids):
                part.index.model_points(model_id, n)


RAY_GCS_PORT, RAY_CLIENT_PORT = 6379, 10001  # Ray's default ports of "host" and "ray://host"
_RAY_HINT = ("start one (ray start --head) and pass the address it prints, or leave out --address "
             "to train on a local Ray instance")


def check_executor(executor: str, address: str | None, timeout_s: float = 5.0) -> None:
    """Before any work: with ``executor="ray"``, the ray package is there and a cluster
    answers at ``address`` (``auto``: the one ``RAY_ADDRESS`` or ``ray start`` on this machine
    names; ``host:port``; ``ray://host:port``); None (or ``local``) starts a local Ray, which
    needs no cluster. Else an AuditError, one line naming the address and what to do; without
    this check ``ray.init`` fails only after instance extraction, or waits minutes."""
    if executor != "ray":
        return
    try:
        import ray  # noqa: F401  (importable, or the error below)
    except ImportError:
        raise AuditError("executor 'ray' needs the ray package: pip install 'nocsforge[ray]'") from None
    if address is None or address == "local":
        return
    if address.startswith("ray://"):
        where, default_port = address[len("ray://"):], RAY_CLIENT_PORT
    else:
        where, default_port = address, RAY_GCS_PORT
        if address == "auto":
            from ray._private.services import canonicalize_bootstrap_address

            try:
                where = canonicalize_bootstrap_address(address)
            except Exception:  # ConnectionError: no cluster recorded on this machine
                where = None
            if not where:
                raise AuditError(f"executor 'ray': --address auto finds no running Ray cluster (no RAY_ADDRESS, "
                                 f"none started on this machine); {_RAY_HINT}")
    host, sep, port = where.rstrip("/").rpartition(":")
    if not sep:
        host, port = where.rstrip("/"), str(default_port)
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except (OSError, ValueError) as err:
        why = f"port {port!r} is no number" if isinstance(err, ValueError) else (err.strerror or str(err) or
                                                                                type(err).__name__)
        raise AuditError(f"executor 'ray': no Ray cluster answers at {address} ({host}:{port}: {why}); "
                         f"{_RAY_HINT}") from None


def training_pool(jobs: int) -> ProcessPoolExecutor:
    """``jobs`` spawned training processes that end when this process dies (a killed study
    must not leave trainings running and writing into its runs)."""
    return ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"), initializer=exit_with_parent,
                               initargs=(os.getpid(),))


def _train_job(cfg: TrainConfig) -> dict:
    # The validated config travels pickled (a pydantic model pickles its values, with no
    # second validation in the worker).
    return train(cfg)


def train_runs(runs: Sequence[RunSpec], jobs: int = 1, log: Log = log_stderr, executor: str = "local",
               address: str | None = None) -> dict[tuple[str, int], str]:
    """Train every run that has not finished (``run.json`` with the same config identity);
    returns (variant, seed) -> trained | reused | given. A run dir holding another config is
    an error. ``jobs`` > 1 trains in that many spawned processes; ``executor="ray"`` runs one
    Ray task per training instead (on the cluster at ``address``, or a local Ray), each task
    declaring the CPU threads its config asks for."""
    status: dict[tuple[str, int], str] = {}
    todo = []
    for r in runs:
        if r.train_config is None:
            if not r.checkpoint_path.is_file():
                raise AuditError(f"checkpoint {r.checkpoint_path} does not exist")
            status[(r.variant, r.seed)] = "given"
            continue
        stamp = r.run_dir / "run.json"
        ident = r.train_config.identity()
        if stamp.is_file():
            old = json.loads(stamp.read_text())
            diff = first_difference(old.get("identity"), ident)
            if diff:
                raise AuditError(f"{r.run_dir} holds a finished run with another config (first difference at "
                                 f"{diff!r}); delete that folder to retrain it, or use another 'out'")
            if r.checkpoint_path.is_file():
                status[(r.variant, r.seed)] = "reused"
                continue
        todo.append(r)
    if not todo:
        return status
    check_executor(executor, address)  # before the extraction below
    # Fill the extraction cache once per distinct training data, before any run starts.
    warmed: set[str] = set()
    for r in todo:
        key = json.dumps(r.train_config.data.model_dump(mode="json"), sort_keys=True)
        if key not in warmed:
            warmed.add(key)
            log(f"[study] extracting training instances of {[str(s.root) for s in r.train_config.data.train]}")
            warm_cache(r.train_config)
    t0 = time.perf_counter()
    bar = phase_bar(log, len(todo), "training runs")

    def finished(k: int, r: RunSpec, summary: dict) -> None:
        write_json(r.run_dir / "run.json", {"identity": r.train_config.identity(), "summary": summary,
                                            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        status[(r.variant, r.seed)] = "trained"
        bar.update(1)
        left = (time.perf_counter() - t0) / (k + 1) * (len(todo) - k - 1)
        log(f"[study] trained {r.variant} seed {r.seed} ({k + 1}/{len(todo)}) in {summary.get('wall_s', 0):.0f} s; "
            f"about {left / 60:.0f} min of training left")

    if executor == "ray":
        for k, (r, summary) in enumerate(_train_on_ray(todo, address, log)):
            finished(k, r, summary)
    elif jobs <= 1:
        for k, r in enumerate(todo):
            log(f"[study] training {r.variant} seed {r.seed} -> {r.run_dir}")
            finished(k, r, train(r.train_config))
    else:
        with training_pool(jobs) as pool:
            futures = [(r, pool.submit(_train_job, r.train_config)) for r in todo]
            for k, (r, fut) in enumerate(futures):
                finished(k, r, fut.result())
    bar.close()
    return status


def _train_on_ray(todo: Sequence[RunSpec], address: str | None, log: Log):
    """(run, summary) of each training, run as Ray tasks; yields in submission order, so the
    bookkeeping (and what a rerun reuses) does not depend on which task finishes first."""
    try:
        import ray
    except ImportError:
        raise AuditError("executor 'ray' needs the ray package: pip install 'nocsforge[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        tasks = []
        for r in todo:
            cpus = r.train_config.threads or 1
            task = ray.remote(num_cpus=cpus)(_train_job)
            log(f"[study] ray task: {r.variant} seed {r.seed} ({cpus} CPU) -> {r.run_dir}")
            tasks.append((r, task.remote(r.train_config)))
        for r, ref in tasks:
            yield r, ray.get(ref)
    finally:
        if started:
            ray.shutdown()


def eval_stamp(cfg: StudyConfig, model, checkpoint_sha256: str, data: str, n_points: int) -> dict:
    """What a run's evaluation on a target depends on; a stored evaluation is reused only
    when its stamp is equal. Besides the checkpoint and the data, the model's effective
    config as loaded: a setting that a later version adds with a default (GSNet's pose
    refinement) changes the predictions of an unchanged checkpoint."""
    config = getattr(model, "config", None)
    return {"checkpoint_sha256": checkpoint_sha256, "data": data, "n_points": n_points,
            "predict": cfg.predict.model_dump(mode="json"), "iou_methods": list(cfg.iou_methods),
            "model": config.model_dump(mode="json") if hasattr(config, "model_dump") else None}


def evaluate_runs(cfg: StudyConfig, runs: Sequence[RunSpec], targets: dict[str, DataSpec],
                  status: dict[tuple[str, int], str], log: Log = log_stderr) -> list[RunRecord]:
    """Predict and evaluate every run on every target (skipped when ``eval.json`` matches);
    targets are prepared once and shared by all runs."""
    prepared: dict[tuple, PreparedFrames] = {}
    records = []
    bar = phase_bar(log, len(runs) * len(targets), "evaluating runs x targets", unit="eval")
    for r in runs:
        ckpt = r.checkpoint_path
        rec = RunRecord(r.variant, r.seed, r.run_dir, status[(r.variant, r.seed)])
        if (r.run_dir / "run.json").is_file():
            rec.train_summary = json.loads((r.run_dir / "run.json").read_text()).get("summary", {})
        digest = sha256_file(ckpt)
        loaded = load_checkpoint(ckpt, "cpu")  # once per run: its model's config is part of the stamp
        model = loaded.model
        n_points = cfg.predict.n_points or loaded.n_points
        inputs = None  # what the model declares, when an evaluation is not reused
        for name, spec in targets.items():
            edir = r.run_dir / "eval" / name
            stamp = eval_stamp(cfg, model, digest, data_stamp(spec), n_points)
            if (edir / "eval.json").is_file() and (edir / "metrics.json").is_file():
                if json.loads((edir / "eval.json").read_text()) == stamp:
                    rec.evals[name] = json.loads((edir / "metrics.json").read_text())
                    bar.update(1)
                    continue
            if inputs is None:
                try:
                    inputs = model_inputs(model, loaded.crop_size, loaded.prior)
                except ValueError as err:
                    raise AuditError(f"{ckpt}: {err}") from None
            crop = inputs["crop_size"] if inputs["with_rgb"] else 0
            key = (name, n_points, cfg.predict.seed, cfg.predict.min_pixels, crop, inputs["with_intrinsics"])
            if key not in prepared:
                log(f"[study] reading target {name} ({spec.describe()})")
                prepared[key] = prepare_target(name, spec, n_points=n_points, seed=cfg.predict.seed,
                                               min_pixels=cfg.predict.min_pixels, cache_dir=cfg.cache,
                                               with_rgb=inputs["with_rgb"], crop_size=inputs["crop_size"],
                                               with_intrinsics=inputs["with_intrinsics"])
            target = prepared[key]
            if target.batch is None:
                raise AuditError(f"target {name!r}: no instance has >= {cfg.predict.min_pixels} valid depth pixels")
            try:
                results = predict_prepared(model, target, device=cfg.train.device, batch_size=cfg.predict.batch_size,
                                           pose_source=cfg.predict.pose_source, prior=inputs["prior"],
                                           pose_key="predict.pose_source")
            except ValueError as err:  # a model without the NOCS head that pose_source nocs reads
                raise AuditError(str(err)) from None
            if edir.exists():
                shutil.rmtree(edir)
            edir.mkdir(parents=True)
            (edir / f"results_{name}.pkl").write_bytes(pickle.dumps(results, protocol=4))
            frames = [frame_from_dict(d, f"{name}:{d['image_path']}") for d in results]
            rec.evals[name] = evaluate(frames, edir, cfg.iou_methods)
            write_json(edir / "eval.json", stamp)
            log(f"[study] evaluated {r.variant} seed {r.seed} on {name}")
            bar.update(1)
        records.append(rec)
    bar.close()
    return records


def describe_plan(cfg: StudyConfig, runs: Sequence[RunSpec]) -> str:
    """What ``--dry-run`` prints: the data (generated or not yet) and the runs (done or not)."""
    lines = [f"study {cfg.name}: out {cfg.out}, cache {cfg.cache}"]
    for key, spec in all_data(cfg):
        state = ""
        if spec.generate is not None:
            state = " [generated]" if generated_complete(spec.generate) else " [to generate]"
        lines.append(f"  data {key}: {spec.describe()}{state}")
    for r in runs:
        done = (r.run_dir / "run.json").is_file() or r.train_config is None
        lines.append(f"  run {r.variant} seed {r.seed}: {r.run_dir}{' [done]' if done else ''}")
    return "\n".join(lines)
