"""``nocsforge prior``: build the category shape priors of a dataset's training models.

    nocsforge prior --data DIR --out PRIOR.npz [--kind mean_embedding|medoid|random]
                    [--points 1024] [--seed 0] [--split train] [--layout auto]
                    [--cache-dir DIR] [--ae-epochs 200] [--no-progress]

Writes the ``.npz`` of :mod:`training.priors.build` (``priors`` (6, P, 3) NOCS points, bottle ..
mug, and metadata; read it with ``np.load(PATH, allow_pickle=False)``) and prints one line per
category. Training builds the same table itself when its config has ``data.prior``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from nocsforge_core.errors import format_validation_error
from training.datasets import build_dataset
from training.priors.build import PRIOR_KINDS, PriorConfig, cached_priors, save_priors


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset root (nocsforge, CAMERA25 or REAL275 layout)")
    parser.add_argument("--out", required=True, help="the .npz to write")
    parser.add_argument("--kind", default="mean_embedding", choices=PRIOR_KINDS)
    parser.add_argument("--points", type=int, default=1024, help="points per prior (default 1024)")
    parser.add_argument("--seed", type=int, default=0, help="random: the draw; mean_embedding: the autoencoder")
    parser.add_argument("--split", default="train", help="split whose object models are used (default train)")
    parser.add_argument("--layout", default="auto", choices=["auto", "nocsforge", "camera25", "real275", "bop"])
    parser.add_argument("--cache-dir", default=None, help="extraction and prior cache (as data.cache_dir)")
    parser.add_argument("--ae-epochs", type=int, default=None, help="mean_embedding: autoencoder epochs")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars (extraction, autoencoder)")


def run(args: argparse.Namespace) -> int:
    try:
        ae = {"seed": args.seed} | ({"epochs": args.ae_epochs} if args.ae_epochs is not None else {})
        cfg = PriorConfig(kind=args.kind, points=args.points, seed=args.seed, autoencoder=ae)
    except ValidationError as err:
        bad = format_validation_error(err, PriorConfig, "--", style="inline",
                                      key=lambda loc: "-".join(map(str, loc)).replace("autoencoder-", "ae-"))
        print(f"nocsforge prior: {bad}", file=sys.stderr)
        return 2
    try:
        progress = not getattr(args, "no_progress", False)
        train_set, _ = build_dataset([{"layout": args.layout, "root": args.data, "split": args.split}], n_points=1,
                                     n_model_points=0, cache_dir=args.cache_dir, progress=progress)
        table = cached_priors(train_set, cfg, args.cache_dir, progress)
    except (FileNotFoundError, ValueError) as err:
        print(f"nocsforge prior: {err}", file=sys.stderr)
        return 2
    save_priors(Path(args.out), table)
    for name, n, ok, chosen in zip(table["categories"], table["n_models"], table["present"], table["chosen"]):
        what = f"{int(n)} models" + (f", chose {chosen}" if str(chosen) else "") if ok else "no models: a sphere"
        print(f"{name:>8}: {what}")
    if len(table["ae_loss"]):
        print(f"autoencoder Chamfer: {table['ae_loss'][0]:.5f} (first epoch) -> {table['ae_loss'][-1]:.5f} (last)")
    print(f"nocsforge prior: wrote {args.kind} priors {tuple(np.shape(table['priors']))} to {args.out}")
    return 0
