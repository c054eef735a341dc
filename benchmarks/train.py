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
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import torch

from training.config import load_config
from training.loop import train

SYNTHETIC_DATA = Path(__file__).resolve().parents[1] / "tests" / "synthetic_data.py"


def fixture_dataset(root: Path, frames: int = 40) -> Path:
    # The tests' fixture writer is a file of the repository, not of the installed package.
    spec = importlib.util.spec_from_file_location("synthetic_data", SYNTHETIC_DATA)
    data = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(data)
    return data.write_nocsforge_dataset(root, {"train": [data.render_frame(data.demo_objects(v))
                                                         for v in range(frames)]})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--data", default=None, help="dataset root replacing the config's (default: the config's)")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--devices", default=None, help="comma list (default: cpu, plus cuda when available)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--num-workers", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the config's)")
    args = p.parse_args(argv)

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
