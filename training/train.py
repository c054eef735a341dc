"""``nocsforge train --config FILE``: the training loop.

The command; the loop, its seeding, checkpoints, resume rules and logs are described in
:mod:`training.loop`. Data parallel: ``torchrun --nproc_per_node 2 -m training.train --config
FILE`` (each process joins a process group, gloo on CPU and nccl on CUDA; see
:mod:`training.distributed`).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from training.config import ConfigError, load_config
from training.loop import train


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="training config YAML (see training/config.py)")
    parser.add_argument("--recipe", default=None,
                        help="which recipe of a multi-recipe config (configs/models/*.yaml: gpu, cpu)")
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
        cfg = load_config(args.config, args.recipe)
        overrides = {}
        if args.out:
            overrides["out_dir"] = Path(args.out)
        if args.device:
            overrides["device"] = args.device
        if overrides:
            cfg = cfg.model_copy(update=overrides)
        if args.epochs is not None and cfg.schedule.steps is not None:
            raise ConfigError(f"--epochs: {args.config} gives its length in steps (schedule.steps "
                              f"{cfg.schedule.steps}); use --max-steps to stop it earlier")
        if args.epochs is not None:
            cfg = cfg.model_copy(update={"schedule": cfg.schedule.model_copy(update={"epochs": args.epochs})})
        if args.no_progress:
            cfg = cfg.model_copy(update={"log": cfg.log.model_copy(update={"progress": False})})
        summary = train(cfg, resume=True if args.resume else None, fresh=args.fresh, max_steps=args.max_steps)
    except (ConfigError, ValueError, FileNotFoundError) as err:  # bad config, data or checkpoint: one line
        print(f"nocsforge train: {err}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({k: v for k, v in summary.items() if k != "weights_sha256"}, indent=2))
        print(f"nocsforge train: wrote {cfg.out_dir / 'checkpoint.pt'} and its logs in {cfg.out_dir}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge train", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
