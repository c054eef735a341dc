"""``nocsforge view DATASET [--compare B] --out DIR``: the dataset browser (:mod:`studies.view`)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nocsforge_core.files import refuse_foreign_outputs
from studies.gap.measure import SPEC_SYNTAX, GapConfig, dataset_names, parse_dataset_spec
from studies.view.collect import collect
from studies.view.page import OUTPUTS, write_page


def view(specs: list[str], out: Path, *, names: tuple[str, ...] | None = None, max_frames: int = 500,
         thumbnails: int = 48, seed: int = 0, assets: list[Path] = (), cache_dir=None, gap: bool = True,
         progress: bool = False, log=print) -> dict:
    """Write the browser of one dataset (or of several compared) into ``out``; returns view.json's dict."""
    if max_frames < 1 or thumbnails < 0:
        raise ValueError(f"--max-frames must be >= 1 and --thumbnails >= 0, got {max_frames} and {thumbnails}")
    parsed = [parse_dataset_spec(s) for s in specs]
    names = tuple(names) if names else dataset_names([p.path for p in parsed])
    if len(names) != len(parsed) or len(set(names)) != len(names):
        raise ValueError(f"--names: need {len(parsed)} different names, got {list(names)}")
    out = Path(out)
    refuse_foreign_outputs(out, list(OUTPUTS), "view.json", {"format": "nocsforge-view"}, "nocsforge view")
    views = [collect(p, n, max_frames=max_frames, seed=seed, cache_dir=cache_dir, progress=progress)
             for p, n in zip(parsed, names)]
    # A dataset holding the audit of its meshes (DATASET/assets/, nocsforge assets --out) links its cards itself.
    assets = [*assets, *(p.path / "assets" for p in parsed if (p.path / "assets" / "assets.json").is_file())]
    gap_res = None
    if gap and len(parsed) >= 2:
        from studies.gap.command import gap_report

        gap_res = gap_report(specs[0], specs[1], out / "gap", GapConfig(max_frames=min(max_frames, 200), seed=seed),
                             names=names[:2], cache_dir=cache_dir, progress=progress)
    paths, doc = write_page(views, out, thumbnails=thumbnails, assets=assets, gap=gap_res, progress=progress)
    sets = ", ".join(f"{n}: {d['frames_read']} frames, {d['instances']} instances" for n, d in doc["datasets"].items())
    log(f"nocsforge view: {sets}; {doc['thumbnails']} frames drawn; wrote {paths['html']} (open it in a browser), {paths['markdown']}, "
        f"{paths['json']}" + (f", {out / 'gap' / 'report.html'}" if gap_res is not None else ""))
    return doc


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help=f"the dataset: {SPEC_SYNTAX}; every split it has unless SPLIT is given")
    p.add_argument("--compare", action="append", default=[], metavar="B",
                   help="another dataset (same syntax) shown beside it, histograms overlaid; the first one is also "
                        "compared as nocsforge gap does (repeatable)")
    p.add_argument("--out", required=True, type=Path, help="folder for index.html, index.md, figures/, view.json")
    p.add_argument("--names", default=None, help="comma-separated names of the datasets (default: their folder names)")
    p.add_argument("--max-frames", type=int, default=500, help="frames read per dataset, seeded draw (default 500)")
    p.add_argument("--thumbnails", type=int, default=48, help="frames drawn per dataset (default 48)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--assets", action="append", default=[], type=Path, metavar="DIR",
                   help="an --out folder of nocsforge assets: each frame links its models' cards (repeatable; "
                        "DATASET/assets/ is used when it holds one)")
    p.add_argument("--cache-dir", default=None, help="readers' cache of recovered poses (CAMERA25 without labels)")
    p.add_argument("--no-gap", action="store_true", help="with --compare: leave out the nocsforge gap plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """0 on success, 2 on bad input (one line naming the file or option)."""
    names = None if args.names is None else tuple(n.strip() for n in args.names.split(","))
    try:
        view([args.dataset, *args.compare], args.out, names=names, max_frames=args.max_frames,
             thumbnails=args.thumbnails, seed=args.seed, assets=args.assets, cache_dir=args.cache_dir,
             gap=not args.no_gap, progress=not args.no_progress)
    except (FileNotFoundError, ValueError) as err:
        print(f"nocsforge view: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"nocsforge view: error: {err.filename or args.out}: {err.strerror or err}", file=sys.stderr)
        return 2
    return 0
