"""Training throughput: samples/s and the time shares of data loading, augmentation and the
optimiser step, per device (CPU, and CUDA when there is a GPU).

    .venv/bin/python benchmarks/train.py [--config configs/quick.yaml] [--data out/quick]
                                         [--steps 60] [--devices cpu,cuda] [--batch-size 32]
                                         [--num-workers 1] [--threads 1]

It runs the real loop (training.loop.train) for ``--steps`` optimiser steps on the config's
training data (``--data`` replaces its sources' root; without a generated dataset it writes a
small fixture dataset with the tests' writer, tests/synthetic_data.py), without validation, in
a temporary out dir.
Shares are of the time inside the loop: waiting for the DataLoader ("data"), moving the batch
to the device plus the augment pipeline ("augment"), forward/backward/optimiser ("step").
The first steps (DataLoader start, allocator warm-up) are part of the measurement; use enough
steps (default 60) for them to matter little.

Per model (every registered estimator, or one):

    .venv/bin/python benchmarks/train.py --model NAME|all [--steps 5] [--batch-size 16]
                                         [--recipe default|cpu] [--threads 1]

prints, for each model at its default ``Config`` (``--recipe cpu``: the ``model.params`` of the
cpu recipe in configs/models/NAME.yaml), on the CPU: parameters; forward + backward ms per
batch; samples/s of whole steps; peak resident memory of a process that ran only that model
(resource.getrusage, so it includes torch itself; each model runs in a child process); and
where a step's time goes: data loading (the DataLoader, main process), augmentation (the
default augment pipeline), forward (+ loss), backward, optimiser (AdamW). The data is a
40-frame fixture dataset written by tests/synthetic_data.py, with the inputs the model
declares (RGB crops, intrinsics, a medoid prior: the prior kind does not change the cost of a
step). One warm-up step is not timed. The first line names the machine.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from training.config import load_config, parse_config
from training.loop import train

SYNTHETIC_DATA = Path(__file__).resolve().parents[1] / "tests" / "synthetic_data.py"


def fixture_dataset(root: Path, frames: int = 40) -> Path:
    # The tests' fixture writer is a file of the repository, not of the installed package.
    spec = importlib.util.spec_from_file_location("synthetic_data", SYNTHETIC_DATA)
    data = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(data)
    return data.write_nocsforge_dataset(root, {"train": [data.render_frame(data.demo_objects(v))
                                                         for v in range(frames)]})


def machine_line() -> str:
    return (f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
            f"{torch.get_num_threads()} torch threads, python {platform.python_version()}")


def model_config(name: str, root: Path, out: Path, batch_size: int, recipe: str) -> dict:
    """A training config (as a dict) for benchmarking ``name`` on the fixture data ``root``."""
    from training.models import MODELS

    cls = MODELS[name]
    params = {}
    if recipe == "cpu":
        path = Path(__file__).resolve().parents[1] / "configs" / "models" / f"{name}.yaml"
        if path.is_file():
            params = load_config(path, "cpu").model.params
    data = {"train": [{"layout": "nocsforge", "root": str(root), "split": "train"}], "n_points": 1024,
            "n_model_points": 1024, "batch_size": batch_size, "with_rgb": cls.needs_rgb,
            "with_intrinsics": cls.needs_intrinsics, "cache_dir": str(out / "cache")}
    if cls.needs_prior:
        data["prior"] = {"kind": "medoid", "points": params.get("n_prior", 1024)}
    from augment.pipeline import DEFAULT_PIPELINE

    return {"seed": 0, "device": "cpu", "out_dir": str(out / "run"), "data": data, "augment": list(DEFAULT_PIPELINE),
            "model": {"name": name, "params": params}}


def bench_model(name: str, steps: int, batch_size: int, recipe: str, root: Path, out: Path) -> dict:
    """Time ``steps`` training steps of one model phase by phase (see the module docstring)."""
    from torch.utils.data import DataLoader

    from training.datasets import collate
    from training.loop import build_datasets, make_model

    cfg = parse_config(model_config(name, root, out, batch_size, recipe))
    train_set, factory, _ = build_datasets(cfg, with_val=False)
    model = make_model(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    pipeline = cfg.augment.pipeline
    gen = torch.Generator().manual_seed(0)
    order = list(factory(num_samples=(steps + 1) * batch_size))
    loader = iter(DataLoader(train_set, batch_size=batch_size, sampler=order, collate_fn=collate, drop_last=True))
    t = {k: 0.0 for k in ("data", "augment", "forward", "backward", "optimiser")}
    model.train()
    for i in range(steps + 1):
        t0 = time.perf_counter()
        batch = next(loader)
        t1 = time.perf_counter()
        if model.symmetric_ids is not None:
            batch["symmetric"] = model.symmetric(batch)
        batch = pipeline.apply_torch(batch, gen)
        t2 = time.perf_counter()
        loss, _ = model.loss(model(batch), batch)
        t3 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t4 = time.perf_counter()
        opt.step()
        t5 = time.perf_counter()
        if i:  # the first step warms up
            for k, a, b in (("data", t0, t1), ("augment", t1, t2), ("forward", t2, t3), ("backward", t3, t4),
                            ("optimiser", t4, t5)):
                t[k] += b - a
    total = sum(t.values())
    return {"model": name, "parameters": sum(p.numel() for p in model.parameters()), "batch": batch_size,
            "steps": steps, "fwd_bwd_ms": 1000 * (t["forward"] + t["backward"]) / steps,
            "samples_per_s": steps * batch_size / total, "peak_rss_mib": peak_rss_mib(),
            **{f"share_{k}": v / total for k, v in t.items()}}


def peak_rss_mib() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return r / (2**20 if sys.platform == "darwin" else 2**10)


def run_models(args) -> int:
    from training.models import MODELS

    names = list(MODELS) if args.model == "all" else [args.model]
    unknown = [n for n in names if n not in MODELS]
    if unknown:
        print(f"benchmarks/train.py: --model {unknown[0]}: expected 'all' or one of {sorted(MODELS)}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.data) if args.data else fixture_dataset(Path(tmp) / "fixture")
        if args.child:
            print(json.dumps(bench_model(names[0], args.steps, args.batch_size or 16, args.recipe, root, Path(tmp))))
            return 0
        print(machine_line())
        print(f"data {root if args.data else 'a 40-frame fixture dataset'}, batch {args.batch_size or 16}, "
              f"{args.steps} timed steps, recipe {args.recipe}; shares of a step's time in %")
        print(f"{'model':>12} {'params':>11} {'fwd+bwd ms':>11} {'samples/s':>10} {'peak MiB':>9} {'data':>6} "
              f"{'augment':>8} {'forward':>8} {'backward':>9} {'optim':>6}")
        for name in names:
            cmd = [sys.executable, __file__, "--model", name, "--child", "--steps", str(args.steps), "--data", str(root),
                   "--batch-size", str(args.batch_size or 16), "--recipe", args.recipe]
            if args.threads:
                cmd += ["--threads", str(args.threads)]
            proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ})
            if proc.returncode != 0:
                print(f"{name:>12} failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode}")
                continue
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"{name:>12} {r['parameters']:>11,} {r['fwd_bwd_ms']:>11.1f} {r['samples_per_s']:>10.1f} "
                  f"{r['peak_rss_mib']:>9.0f} {100 * r['share_data']:>6.1f} {100 * r['share_augment']:>8.1f} "
                  f"{100 * r['share_forward']:>8.1f} {100 * r['share_backward']:>9.1f} {100 * r['share_optimiser']:>6.1f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--data", default=None, help="dataset root replacing the config's (default: the config's)")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--devices", default=None, help="comma list (default: cpu, plus cuda when available)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--num-workers", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the config's)")
    p.add_argument("--model", default=None, help="per-model benchmark: a registered name or 'all'")
    p.add_argument("--recipe", default="default", choices=["default", "cpu"], help="--model: which model params")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.model:
        if args.steps == 60 and not any(a.startswith("--steps") for a in (argv or sys.argv[1:])):
            args.steps = 5
        return run_models(args)

    cfg = load_config(args.config)
    devices = args.devices.split(",") if args.devices else ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    with tempfile.TemporaryDirectory() as tmp:
        data = cfg.data
        root = Path(args.data) if args.data else Path(data.train[0].root)
        if not (root / "manifest.json").is_file() and not args.data:
            print(f"[bench] {root} has no dataset: writing a 40-frame fixture dataset instead", file=sys.stderr)
            root = fixture_dataset(Path(tmp) / "fixture")
        sources = [s.model_copy(update={"root": root}) for s in data.train]
        upd = {"train": sources, "val": []}
        if args.batch_size:
            upd["batch_size"] = args.batch_size
        if args.num_workers is not None:
            upd["num_workers"] = args.num_workers
        data = data.model_copy(update=upd)
        print(f"config {args.config}, data {root}, model {cfg.model.name} {cfg.model.params}, "
              f"batch {data.batch_size}, workers {data.num_workers}, threads {args.threads or cfg.threads or torch.get_num_threads()}, augment {[a['name'] for a in cfg.augment]}")
        print(f"{'device':>8} {'steps':>6} {'samples/s':>10} {'data %':>7} {'augment %':>10} {'step %':>7} {'wall s':>7}")
        for dev in devices:
            run_cfg = cfg.model_copy(update={
                "device": dev, "out_dir": Path(tmp) / f"run_{dev}", "data": data,
                "threads": args.threads if args.threads is not None else cfg.threads,
                "log": cfg.log.model_copy(update={"progress": False, "tensorboard": False})})
            t0 = time.perf_counter()
            s = train(run_cfg, fresh=True, max_steps=args.steps)
            wall = time.perf_counter() - t0
            print(f"{dev:>8} {s['steps']:>6} {s['samples_per_s']:>10.1f} {100 * s['share_data']:>7.1f} "
                  f"{100 * s['share_augment']:>10.1f} {100 * s['share_step']:>7.1f} {wall:>7.1f}")
            if dev == "cuda":
                print(f"{'':>8} peak GPU memory {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB "
                      f"({torch.cuda.get_device_name()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
