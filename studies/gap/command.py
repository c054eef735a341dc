"""``nocsforge gap A B``: a domain-gap report between two datasets (e.g. generated vs real).

What is measured and how: :mod:`studies.gap`. Outputs in ``--out``: ``report.md``,
``report.html`` (self-contained, plots embedded as base64 PNG), ``gap.json`` (every number),
the PNG plots. Same inputs and seed give the same bytes.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from nocsforge_core.seeds import make_rng
from studies.gap.compare import compare_sets
from studies.gap.features import compare_features, encode_samples
from studies.gap.measure import SPEC_SYNTAX, GapConfig, dataset_names, measure_set, open_spec, parse_dataset_spec
from studies.gap.report import write_report


def gap_report(spec_a: str, spec_b: str, out: Path, cfg: GapConfig, *, names: tuple[str, str] | None = None,
               checkpoint: str | None = None, device: str = "cpu", depth: str = "auto", cache_dir=None,
               progress: bool = False, timings: dict | None = None) -> dict:
    """Measure both datasets, compare them and write the report; returns the ``gap.json`` dict.
    ``names``: the sets' names in the report (default: each dataset's own, its folder name,
    :func:`studies.gap.measure.dataset_names`).
    ``timings``, when given, receives seconds per stage (kept out of ``gap.json``, whose bytes
    depend only on the inputs and the seed)."""
    clock = time.perf_counter
    t0 = clock()
    specs = [parse_dataset_spec(s) for s in (spec_a, spec_b)]
    if names is None:
        names = dataset_names([sp.path for sp in specs])
    if names[0] == names[1]:
        raise ValueError(f"the two sets need different names, got {names}")
    indexes = [open_spec(sp, depth=depth, cache_dir=cache_dir) for sp in specs]
    model, n_points = None, None
    if checkpoint:
        from training.inference import load_checkpoint, resolve_device  # torch: only with a checkpoint

        dev = resolve_device(device)
        loaded = load_checkpoint(checkpoint, dev)
        model = loaded.model
        n_points = cfg.n_points or loaded.n_points
    sets = [measure_set(ix, cfg, np.random.default_rng(cfg.seed), n, s, n_points, progress)
            for ix, n, s in zip(indexes, names, (spec_a, spec_b))]
    t1 = clock()
    res = compare_sets(*sets, cfg)
    if model is None:
        res["features"] = {"skipped": "Skipped: no --checkpoint given; the learned-feature (Frechet) distance needs a "
                                      "trained encoder (OUT/checkpoint.pt of nocsforge train)."}
    else:
        for S in sets:
            S.features, S.feature_cls = encode_samples(model, S.samples, dev)
        res["features"] = compare_features(*sets, cfg, make_rng(cfg.seed, 1))
        res["features"].update(checkpoint=str(checkpoint), n_points=n_points)
    t2 = clock()
    write_report(*sets, res, out)
    if timings is not None:
        timings.update(measure_s=t1 - t0, compare_s=t2 - t1, report_s=clock() - t2)
    return res


# -- CLI --------------------------------------------------------------------------------------
def _bins(text: str) -> tuple[float, float, float]:
    try:
        lo, hi, step = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--distance-bins: expected LO,HI,STEP in metres, got {text!r}") from None
    return lo, hi, step


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``nocsforge gap``."""
    parser.add_argument("a", metavar="A", help=f"first dataset: {SPEC_SYNTAX}; default split val (test for real275 and bop)")
    parser.add_argument("b", metavar="B", help="second dataset, same syntax (e.g. the real one)")
    parser.add_argument("--out", type=Path, default=Path("gap_report"), help="output folder (default gap_report/)")
    parser.add_argument("--names", default=None,
                        help="NAME_A,NAME_B: the two sets' names in the report (default: their folder names)")
    parser.add_argument("--max-frames", type=int, default=200,
                        help="frames measured per set, seeded draw (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=None,
                        help="a training checkpoint: adds the Frechet distance of its encoder's features")
    parser.add_argument("--n-points", type=int, default=None,
                        help="encoder points per instance (default: the checkpoint's)")
    parser.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"], help="encoder device")
    parser.add_argument("--depth", default="auto", choices=["auto", "composed", "object_only"])
    parser.add_argument("--cache-dir", default=None, help="readers' cache of recovered poses (CAMERA25 without labels)")
    parser.add_argument("--window", type=int, default=7, help="plane-fit window side, px (default 7)")
    parser.add_argument("--plane-min-valid", type=float, default=1.0,
                        help="fraction of a window's pixels that must have depth (default 1: all)")
    parser.add_argument("--distance-bins", type=_bins, default=(0.3, 2.0, 0.1),
                        help="LO,HI,STEP metres (default 0.3,2.0,0.1)")
    parser.add_argument("--edge-band", type=int, default=3, help="px around depth edges / mask borders (default 3)")
    parser.add_argument("--hole-window", type=int, default=16, help="window side of hole rate vs distance, px")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Run ``nocsforge gap``; 0 on success, 2 on bad input (the message names the file / key)."""
    timings: dict = {}
    try:
        names = None
        if args.names is not None:
            names = tuple(n.strip() for n in args.names.split(","))
            if len(names) != 2 or not all(names):
                raise ValueError(f"--names: expected two comma-separated names, got {args.names!r}")
        cfg = GapConfig(max_frames=args.max_frames, seed=args.seed, window=args.window,
                        plane_min_valid=args.plane_min_valid, distance_bins=args.distance_bins,
                        hole_window=args.hole_window, edge_band_px=args.edge_band, n_points=args.n_points)
        res = gap_report(args.a, args.b, args.out, cfg, names=names, checkpoint=args.checkpoint, device=args.device,
                         depth=args.depth, cache_dir=args.cache_dir, progress=not args.no_progress, timings=timings)
    except (FileNotFoundError, ValueError) as err:
        print(f"nocsforge gap: error: {err}", file=sys.stderr)
        return 2
    frames = sum(d["frames_measured"] for d in res["datasets"].values())
    for s in res["sentences"]:
        print(f"- {s}")
    m = timings["measure_s"]
    print(f"nocsforge gap: measured {frames} frames in {m:.1f} s ({frames / max(m, 1e-9):.1f} frames/s, reading "
          f"included), compared in {timings['compare_s']:.1f} s, wrote the report in {timings['report_s']:.1f} s: "
          f"{args.out / 'report.md'}, {args.out / 'report.html'}, {args.out / 'gap.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge gap", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
