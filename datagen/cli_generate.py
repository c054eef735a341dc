"""``nocsforge generate`` and ``nocsforge inspect``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from datagen.config import DEFAULT_SCENE, ConfigError, load_scene


def add_generate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene YAML (default: scenes/default.yaml)")
    p.add_argument("--out", required=True, help="output dataset folder")
    p.add_argument("--frames", type=int, default=100, help="frames in all, train + val (default 100)")
    p.add_argument("--val-frames", type=int, default=None,
                   help="of which validation frames (default: the scene's output.val_fraction)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--cache", default=None, help="asset cache folder (default: none)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-preview", action="store_true", help="do not write preview.png")


def run_generate(args: argparse.Namespace) -> int:
    from datagen.generate import generate

    try:
        cfg = load_scene(args.scene)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    try:
        generate(cfg, Path(args.out), frames=args.frames, seed=args.seed, workers=args.workers,
                 val_frames=args.val_frames, progress=not args.no_progress, preview=not args.no_preview,
                 cache_dir=args.cache)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"dataset: {args.out} (check it with: nocsforge inspect {args.out})")
    return 0


def add_inspect_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="a folder written by nocsforge generate")


def run_inspect(args: argparse.Namespace) -> int:
    from datagen.inspect import inspect_dataset

    report = inspect_dataset(Path(args.dataset))
    print(report.text())
    return 0 if report.ok else 1
