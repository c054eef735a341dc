"""Benchmark of ``nocsforge generate``: frames/s and per-stage milliseconds.

Usage: ``.venv/bin/python benchmarks/generate.py [--frames 40] [--workers 1 2] [--scene FILE]``

Prints the machine, then per worker count: frames/s, mean ms per frame of each stage
(sampling, each render pass, composition, encoding, writing) and the share of the frame
time spent in the render passes. Stage times are measured inside the workers, so with
several workers they add up to more than the wall time.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from datagen.config import DEFAULT_SCENE, load_scene  # noqa: E402
from datagen.generate import generate  # noqa: E402


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.node()} | {cpu} | {os.cpu_count()} CPUs | Python {platform.python_version()}"


def bench(scene: Path, frames: int, workers: int) -> None:
    """One run from a cold start (asset generation and shader compilation included)."""
    cfg = load_scene(scene)
    tmp = Path(tempfile.mkdtemp(prefix="nf-bench-"))
    try:
        t0 = time.perf_counter()
        summary = generate(cfg, tmp / "run", frames=frames, seed=0, workers=workers, progress=False,
                           preview=False, log=lambda s: None)
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    n = max(summary.frames_timed, 1)
    per = {k: v / n for k, v in summary.timings_ms.items()}
    total = sum(per.values())
    render = sum(v for k, v in per.items() if k.startswith("render_"))
    print(f"\nworkers={workers}: {summary.written} frames in {wall:.1f} s = {summary.written / wall:.2f} frames/s "
          f"(skipped {sum(summary.skipped.values())})")
    for k, v in per.items():
        print(f"  {k:<14} {v:8.1f} ms")
    print(f"  {'total':<14} {total:8.1f} ms per frame (in-worker); render passes {100 * render / max(total, 1e-9):.0f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--workers", type=int, nargs="+", default=[1])
    args = ap.parse_args()
    print("machine:", machine())
    print(f"scene: {args.scene}, {args.frames} frames at 640x480")
    for w in args.workers:
        bench(Path(args.scene), args.frames, w)


if __name__ == "__main__":
    main()
