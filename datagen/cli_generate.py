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
    p.add_argument("--layout", choices=["nocsforge", "camera25"], default="nocsforge",
                   help="nocsforge: composed depth in _depth.png; camera25: as the original release, for "
                        "SPD / HS-Pose / GPV-Pose (CAMERA/{train,val}, object-only _depth.png, composed depth "
                        "in camera_full_depths/, z-mirrored models, SPD's mug labels)")
    p.add_argument("--float-maps", action="store_true", help="also write float32 EXR depth (m) and NOCS maps")
    p.add_argument("--shard", default=None, metavar="I/N", help="make only shard I of N (array jobs)")
    p.add_argument("--executor", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    p.add_argument("--cache", default=None, help="asset cache folder (default: $XDG_CACHE_HOME/nocsforge, "
                   "else ~/.cache/nocsforge; shared by runs, keyed by content and code)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-preview", action="store_true", help="do not write preview.png")
    p.add_argument("--force", action="store_true",
                   help="add to an --out holding frames or other files but no manifest.json (written beside, "
                        "never deleted), or made from other asset files")


def run_generate(args: argparse.Namespace) -> int:
    from datagen.generate import generate

    try:
        cfg = load_scene(args.scene)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    try:
        summary = generate(cfg, Path(args.out), frames=args.frames, seed=args.seed, workers=args.workers,
                 val_frames=args.val_frames, progress=not args.no_progress, preview=not args.no_preview,
                 cache_dir=args.cache, layout=args.layout,
                 float_maps=args.float_maps, shard=args.shard, executor=args.executor, address=args.address,
                 force=args.force)
    except ValueError as err:  # ConfigError included
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # e.g. --out on a full or read-only file system
        print(f"error: {err.filename or args.out}: {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # generate logged the summary so far and wrote the manifest
        print(f"interrupted: {args.out} is partial; rerun the same command to finish it", file=sys.stderr)
        return getattr(err, "exit_code", 130)  # SIGTERM: 143, SIGHUP: 129
    if summary.written == 0 and summary.skipped:
        reasons = ", ".join(f"{n} x {r}: e.g. {summary.skip_examples.get(r, '')}" for r, n in sorted(summary.skipped.items()))
        state = "is marked failed" if summary.already_done == 0 else "lists only the frames made before"
        print(f"error: no frame could be made ({reasons}); {args.out}/manifest.json {state}", file=sys.stderr)
        return 1
    print(f"dataset: {args.out} (check it with: nocsforge inspect {args.out})")
    return 0


def add_inspect_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="a folder written by nocsforge generate")


def run_inspect(args: argparse.Namespace) -> int:
    from datagen.inspect import inspect_dataset

    root = Path(args.dataset)
    if not root.is_dir():
        print(f"error: {root}: not a folder (expected a dataset written by nocsforge generate)", file=sys.stderr)
        return 2
    report = inspect_dataset(root)
    print(report.text())
    print(f"browse it: nocsforge view {root} --out {root.name}_view (an HTML page of its frames and distributions)")
    return 0 if report.ok else 1
