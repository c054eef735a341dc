"""Peak memory of a one-frame `nocsforge generate` run per image size: the calibration of
`datagen.preflight.frame_memory_estimate` (a frame's peak from width x height).

Each size runs in a fresh process (built-in scene at that size, 1 frame, 1 worker, its own
cold asset cache, so the background and its support plane are made at that size as in a
first run); the peak is the child's ``ru_maxrss``. Prints the machine, each size's peak next
to the estimate, and the least-squares line through the points.

    PYTHONPATH=. python benchmarks/frame_memory.py --sizes 640x480 1280x960 2048x2048 --work /tmp/fm
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def peak_of_one_frame(width: int, height: int, work: Path) -> tuple[int, float]:
    """(peak RSS bytes, seconds) of one one-frame generate run at ``width`` x ``height``."""
    d = work / f"{width}x{height}"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    (d / "scene.yaml").write_text(f"camera: {{width: {width}, height: {height}}}\n")
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1",
           "NOCSFORGE_MAX_FRAME_MEMORY_MB": str(1 << 30)}  # measuring: no refusal
    code = ("import resource, subprocess, sys; "
            "r = subprocess.run(sys.argv[1:]).returncode; "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(r)")
    t = time.time()
    out = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "nocsforge.cli", "generate",
                          "--scene", str(d / "scene.yaml"), "--out", str(d / "out"), "--frames", "1",
                          "--val-frames", "0", "--no-progress", "--no-preview", "--cache", str(d / "cache")],
                         env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{width}x{height}: generate failed: {out.stderr.strip()[-500:]}")
    return int(out.stdout.strip().splitlines()[-1]) * 1024, time.time() - t


def main(argv=None) -> int:
    from datagen.preflight import frame_memory_estimate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["640x480", "1280x960", "2048x2048"])
    ap.add_argument("--work", type=Path, default=Path("/tmp/nocsforge-frame-memory"))
    args = ap.parse_args(argv)
    mb = 1 << 20
    print(f"machine: {platform.node()} {platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}, "
          f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / (1 << 30):.0f} GB")
    px, peaks = [], []
    for size in args.sizes:
        w, h = (int(x) for x in size.split("x"))
        peak, secs = peak_of_one_frame(w, h, args.work)
        px.append(w * h)
        peaks.append(peak)
        print(f"{size:>10}: peak {peak / mb:8.0f} MB   estimate {frame_memory_estimate(w, h) / mb:8.0f} MB   "
              f"({secs:.0f} s)")
    if len(px) >= 2:
        slope, base = np.polyfit(np.array(px, float), np.array(peaks, float), 1)
        print(f"fit: {base / mb:.0f} MB + {slope:.0f} bytes per pixel "
              f"(4096x4096: {(base + slope * 4096 * 4096) / (1 << 30):.1f} GB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
