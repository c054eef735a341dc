"""Benchmark of ``nocsforge fit``: wall and CPU time of each stage, and the distances before/after.

Usage: ``.venv/bin/python benchmarks/fit.py [--target-frames 200] [--frames 24] [--budget 60]
[--width 640 --height 480]``

Makes a target with scenes/study_target.yaml (structured-light depth, other lighting and
harmonisation) at the given size, then fits scenes/default.yaml (at the same size) to it and
prints the machine, the seconds per stage (target generation is not part of the fit) and the
per-statistic distances before and after. CPU time is the fairer figure on shared cores.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import yaml

from datagen.config import load_scene, scene_from_dict, scene_to_dict
from datagen.generate import generate
from generate import machine  # benchmarks/generate.py, beside this script
from studies.fit.command import fit_command


def sized(path: str, w: int, h: int) -> dict:
    d = scene_to_dict(load_scene(path))
    if (w, h) != (640, 480):
        d["camera"] = {"width": w, "height": h, "intrinsics": {"fx": 0.9 * w, "fy": 0.9 * w, "cx": w / 2, "cy": h / 2}}
    return d


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target-frames", type=int, default=200)
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--budget", type=int, default=60)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--out", type=Path, default=None, help="keep the target and the fit here")
    a = p.parse_args()
    print(machine())
    root = a.out or Path(tempfile.mkdtemp(prefix="nocsforge-fit-bench-"))
    root.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    generate(scene_from_dict(sized("scenes/study_target.yaml", a.width, a.height)), root / "target",
             frames=a.target_frames, val_frames=a.target_frames, seed=1, progress=False, log=lambda s: None)
    print(f"target generation: {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU "
          f"({a.target_frames} frames, {a.width}x{a.height})")
    (root / "source.yaml").write_text(yaml.safe_dump(sized("scenes/default.yaml", a.width, a.height)))
    t0, c0 = time.perf_counter(), time.process_time()
    doc = fit_command(f"{root / 'target'}:nocsforge:val", str(root / "source.yaml"), root / "fit", frames=a.frames,
                      max_frames=a.target_frames, budget=a.budget)
    print(f"fit: {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU; stages (s): "
          + json.dumps(json.loads((root / 'fit' / 'timings.json').read_text())))
    for k, d in doc["distances"].items():
        print(f"  {k:24s} before {d['before']!s:>12.8} after {d['after']!s:>12.8} {d['unit']}")
    print("fitted:", json.dumps(doc["params_fitted"]))


if __name__ == "__main__":
    main()
