"""Benchmark of the built-in assets: procedural mesh and background generation, support-plane
detection.

Usage: ``.venv/bin/python benchmarks/assets.py [--meshes 4] [--backgrounds 3] [--planes 5]``

Prints the machine, then milliseconds per call (wall clock and process CPU time; the CPU time
is the fairer figure on cores shared with other jobs):
- ``builtin_model`` per pool (category or distractor), val instances 10, 11, ...;
- ``builtin_background`` at 640x480, after one call that warms its caches;
- ``detect_support_plane`` on one built-in background (640x480), as the library calls it.
The figures once asserted by the tests, for reference: meshes 2-10 ms median CPU time per
instance (budget 30 ms), backgrounds 150 ms (limit 1 s), plane detection 30 ms (limit 200 ms).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from datagen.assets.procedural_backgrounds import builtin_background
from datagen.assets.procedural_meshes import POOL_SIZES, builtin_model
from datagen.support_plane import detect_support_plane
from generate import machine  # benchmarks/generate.py, beside this script


def timed(fn, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(wall ms, CPU ms) of ``n`` calls ``fn(i)``."""
    wall, cpu = [], []
    for i in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        fn(i)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return 1e3 * np.asarray(wall), 1e3 * np.asarray(cpu)


def line(name: str, wall: np.ndarray, cpu: np.ndarray) -> str:
    return (f"{name:<28} wall median {np.median(wall):7.1f} min {wall.min():7.1f} max {wall.max():7.1f} ms | "
            f"CPU median {np.median(cpu):7.1f} ms   (n={len(wall)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=int, default=4, help="instances per pool")
    ap.add_argument("--backgrounds", type=int, default=3)
    ap.add_argument("--planes", type=int, default=5, help="detections (other RANSAC seeds)")
    args = ap.parse_args()
    print("machine:", machine())

    builtin_model("camera", "train", 0)  # imports and first-call caches
    all_wall, all_cpu = [], []
    for pool in POOL_SIZES:
        wall, cpu = timed(lambda i, pool=pool: builtin_model(pool, "val", 10 + i), args.meshes)
        all_wall.append(wall)
        all_cpu.append(cpu)
        print(line(f"builtin_model {pool}", wall, cpu))
    print(line("builtin_model (all pools)", np.concatenate(all_wall), np.concatenate(all_cpu)))

    builtin_background("train", 20)  # warm the caches (dot pattern, vignette, rays)
    wall, cpu = timed(lambda i: builtin_background("train", 21 + i), args.backgrounds)
    print(line("builtin_background 640x480", wall, cpu))

    bg = builtin_background("train", 3)
    wall, cpu = timed(lambda i: detect_support_plane(bg.depth, bg.K, np.random.default_rng(i), max_angle_deg=85),
                      args.planes)
    print(line("detect_support_plane", wall, cpu))


if __name__ == "__main__":
    main()
