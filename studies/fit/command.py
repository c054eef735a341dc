"""``nocsforge fit TARGET --scene SCENE --out FIT_DIR``: tune a scene's depth sensor and
harmonisation to a target camera's unlabelled RGB-D frames.

TARGET: a dataset of the training readers (``PATH[:LAYOUT[:SPLIT]]``, as ``nocsforge gap``
takes it; only depth, colour and K are read, never labels), else any RGB-D folder the
backgrounds reader takes (:mod:`datagen.assets.background_folders`: REAL275-like, ``*_color`` /
``*_depth`` pairs, ``rgb/`` + ``depth/``; intrinsics file in or above the frames' folder).
At most ``--max-frames`` target frames are measured, drawn by ``np.random.default_rng(seed)``.

``--model auto`` (the default) fits every camera model of :mod:`augment.depth` and ``--scope
auto`` both places a scene applies it (whole frame, objects only), and keeps the best
(:mod:`studies.fit.select`).

Writes ``FIT_DIR/scene.yaml`` (SCENE with the kept ``output.depth_sensor`` and ``harmonize``
blocks; ``nocsforge generate --scene FIT_DIR/scene.yaml`` takes it), ``FIT_DIR/fit.json`` (the
summary lines, the candidate table, weights and spreads, parameters before and after,
per-statistic distances before and after with their intervals and worsened marks, the search
trace; same inputs and seed give the same bytes), ``FIT_DIR/report.html`` (and ``report.md``,
figures) and ``FIT_DIR/timings.json`` (wall seconds, kept apart from fit.json).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from nocsforge_core.errors import ConfigError
from nocsforge_core.files import atomic_write_text, locked_output, refuse_foreign_outputs
from nocsforge_core.skips import Skipped
from studies.fit.measures import FitStats, measure_frame
from studies.fit.space import AUTO, MODELS, SCOPES
from studies.gap.measure import GapConfig, open_spec, parse_dataset_spec, sample_frames
from nocsforge_core.report import write_json
from studies.progress import ProgressLog, phase_bar


# What a fit writes into FIT_DIR (figures/ holds the report's curves); a user's file of one of
# these names is never overwritten.
FIT_OUTPUTS = ("fit.json", "timings.json", "report.md", "report.html", "scene.yaml")


def measure_target(text: str, max_frames: int, seed: int, gap_cfg: GapConfig, progress: bool = False) -> FitStats:
    """Measure up to ``max_frames`` frames of the target (module docstring). A frame the
    background reader refuses (no valid depth, unreadable) is left out; a ValueError naming the
    target when no frame read holds a single depth measurement (nothing to fit the sensor to)."""
    rng = np.random.default_rng(seed)
    frames = _target_frames(text)
    n = len(frames)
    picks = sample_frames(n, max_frames, rng)
    if progress:
        from tqdm import tqdm

        picks = tqdm(picks, desc="fit: measuring target", unit="frame")
    s = FitStats()
    refused: list[Skipped] = []
    for i in picks:
        try:
            depth, rgb, K = frames[int(i)]
        except Skipped as skip:
            refused.append(skip)
            continue
        measure_frame(depth, rgb, K, gap_cfg, s)
    if s.counts["holes"] >= s.counts["pixels"]:  # also when every frame was refused
        why = f", {len(refused)} of them refused by the reader" if refused else ""
        raise ValueError(f"{text}: no depth to fit: every pixel of the {s.frames + len(refused)} target frame(s) "
                         f"read is 0 / invalid{why} (fit measures the target's depth sensor; check the depth "
                         f"files and their unit)")
    s.listed = n
    return s.finish()


class _Frames:
    """Indexable (depth m, rgb, K) frames of a target, read on access."""

    def __init__(self, n, read):
        self.n, self.read = n, read

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return self.read(i)


def _target_frames(text: str) -> _Frames:
    try:
        index = open_spec(parse_dataset_spec(text))
    except (ValueError, FileNotFoundError) as err_reader:
        from datagen.assets.background_folders import BackgroundFolderConfig, BackgroundLibrary

        path = Path(text)
        if not path.is_dir():
            raise ValueError(f"{text}: target folder does not exist") from None
        try:
            lib = BackgroundLibrary([BackgroundFolderConfig(path=str(path))])
        except (ValueError, FileNotFoundError) as err:
            raise ValueError(f"{text}: neither a dataset ({err_reader}) nor an RGB-D folder ({err})") from None
        ids = sorted(set(lib.ids("train")) | set(lib.ids("val")))

        def read_bg(i):
            bg = lib.load(ids[i])
            return bg.depth.astype(np.float32), bg.rgb, np.asarray(bg.K, np.float64)

        return _Frames(len(ids), read_bg)

    def read_rec(i):  # images only: the fit reads no label (nor _meta.txt, gts or poses)
        rgb, depth, K = index.read_images(i)
        return depth.astype(np.float32), rgb, np.asarray(K, np.float64)

    return _Frames(len(index), read_rec)


def fit_command(target: str, scene_path: str, out: Path, *, model: str = "auto", frames: int = 24,
                max_frames: int = 200, seed: int = 0, budget: int = 60, harmonize: bool = True,
                only: list[str] | None = None, background: bool | None = None, cache_dir=None,
                progress: bool = False, base=None, log=print, scope: str | None = None, bootstrap: int = 100,
                weights: dict | None = None) -> dict:
    """Run the fit and write FIT_DIR; returns the ``fit.json`` dict. ``base``: the scene
    config to tune when it is not ``scene_path`` as is (e.g. with a study's overrides).
    ``model``: a model of :data:`studies.fit.space.MODELS` or ``"auto"`` (all, the best kept);
    ``scope``: ``"frame"``, ``"objects"`` or ``"auto"`` (both, when the backgrounds are built-in);
    ``background`` (older spelling): True = ``"frame"``, False = ``"objects"``; ``budget``:
    evaluations per candidate (model x scope); ``bootstrap``: resamples over frames for the
    weights and intervals; ``weights``: of the depth and image groups in the objective."""
    from datagen.config import load_scene, scene_to_dict
    from studies.fit.report import fit_json, write_fit_report
    from studies.fit.search import render_frames
    from studies.fit.select import plan, select
    from studies.fit.uncertainty import check_weights

    cfg = load_scene(scene_path) if base is None else base
    if scope is None:
        scope = "auto" if background is None else "frame" if background else "objects"
    if bootstrap < 2:
        raise ValueError(f"--bootstrap must be >= 2, got {bootstrap}")
    todo = plan(model, scope, cfg, harmonize, only)  # a bad model, scope or parameter fails before any work
    check_weights(weights)
    refuse_foreign_outputs(out, list(FIT_OUTPUTS), "fit.json", {"format": "nocsforge-fit"}, "nocsforge fit")
    gap_cfg = GapConfig(max_frames=max_frames, seed=seed)
    t0 = time.perf_counter()
    tgt = measure_target(target, max_frames, seed, gap_cfg, progress)
    t1 = time.perf_counter()
    log(f"fit: measured {tgt.frames} target frames in {t1 - t0:.1f} s")
    cache = render_frames(cfg, frames, seed, cache_dir=cache_dir, progress=progress)
    t2 = time.perf_counter()
    log(f"fit: rendered {len(cache)} source frames in {t2 - t1:.1f} s; fitting {len(todo)} candidate(s): "
        + ", ".join(f"{m}/{sc}" for m, sc, _ in todo))
    # every candidate's search, then harmonize's for the kept one
    bar = phase_bar(ProgressLog() if progress else None, budget * (len(todo) + bool(harmonize)), "fit: searching",
                    unit="eval")
    sel = select(tgt, cfg, cache, model=model, scope=scope, seed=seed, budget=budget, harmonize=harmonize, only=only,
                 gap_cfg=gap_cfg, bootstrap=bootstrap, weights=weights, log=log,
                 on_evaluation=lambda n, best: (bar.update(1), bar.set_postfix_str(f"best objective {best:.3f}")))
    bar.close()
    t3 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    res = sel.result
    scene = cfg if res is None else res.scene
    doc = fit_json(sel, gap_cfg, target_spec=target, scene=str(scene_path), frames=len(cache), seed=seed,
                   budget=budget)
    write_json(out / "fit.json", doc)
    write_fit_report(out, doc)
    timings = {"measure_target_s": t1 - t0, "render_source_s": t2 - t1, "search_s": t3 - t2,
               **{f"{c.model}_{c.scope}_search_s": c.seconds["search"] for c in sel.candidates},
               "total_s": time.perf_counter() - t0, "target_frames": tgt.frames, "source_frames": len(cache),
               "evaluations": sum(c.evaluations for c in sel.candidates)}
    write_json(out / "timings.json", timings)
    # last: a scene.yaml marks a finished fit (a study step skips the fit when it is there)
    atomic_write_text(out / "scene.yaml", f"# fitted by nocsforge fit to {target} from {scene_path} (seed {seed})\n"
                      + yaml.safe_dump(scene_to_dict(scene), sort_keys=False))
    for line in doc["summary"]:
        log(f"fit: {line}")
    log(f"fit: {timings['evaluations']} evaluations, total {timings['total_s']:.1f} s; wrote {out}/scene.yaml, "
        "fit.json, report.html, curves.html")
    return doc


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", help="the target's RGB-D frames: a dataset PATH[:LAYOUT[:SPLIT]] or an RGB-D folder")
    p.add_argument("--scene", required=True, help="the scene YAML to tune")
    p.add_argument("--out", required=True, type=Path, help="output folder FIT_DIR")
    p.add_argument("--model", choices=(AUTO, *MODELS), default=AUTO,
                   help="depth-sensor model to fit (auto: every one, the best kept)")
    p.add_argument("--scope", choices=(AUTO, *SCOPES), default=None,
                   help="where the sensor applies: frame (whole frame, built-in backgrounds), objects, or auto "
                        "(both tried; the default)")
    p.add_argument("--frames", type=int, default=24, help="scene frames rendered once and re-composed per candidate")
    p.add_argument("--max-frames", type=int, default=200, help="target frames measured at most")
    p.add_argument("--budget", type=int, default=60, help="evaluations at most per candidate (model x scope)")
    p.add_argument("--bootstrap", type=int, default=100, help="resamples over frames for the weights and intervals")
    p.add_argument("--image-weight", type=float, default=1.0,
                   help="weight of the image statistics' mean in the objective (the depth statistics' is 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--params", nargs="+", default=None, help="fit only these parameters (others stay the scene's)")
    p.add_argument("--no-harmonize", action="store_true", help="leave the harmonize block as it is")
    p.add_argument("--objects-only", action="store_true",
                   help="the same as --scope objects")
    p.add_argument("--cache-dir", default=None)
    p.add_argument("--progress", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (measuring the target, rendering, searching)")


def run(args: argparse.Namespace) -> int:
    for name in ("frames", "max_frames", "budget", "bootstrap"):
        if getattr(args, name) < 1:
            print(f"error: --{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}", file=sys.stderr)
            return 2
    try:
        with locked_output(args.out):  # one writer per FIT_DIR
            fit_command(args.target, args.scene, args.out, model=args.model, frames=args.frames,
                        max_frames=args.max_frames, seed=args.seed, budget=args.budget,
                        harmonize=not args.no_harmonize, only=args.params,
                        scope="objects" if args.objects_only else args.scope, cache_dir=args.cache_dir,
                        progress=not args.no_progress, bootstrap=args.bootstrap, weights={"image": args.image_weight})
    except (ConfigError, ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="nocsforge fit", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))
