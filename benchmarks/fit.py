"""Benchmark of ``nocsforge fit`` on hidden sensors: does ``--model auto`` find the camera?

Usage: ``.venv/bin/python benchmarks/fit.py [--hidden tof structured_light] [--target-frames 40]
[--frames 8] [--budget 60] [--width 320 --height 240] [--seed 0] [--out DIR]``

For each hidden model, makes a target with scenes/study_target.yaml (REAL275-style lighting,
held-out shapes, stronger harmonisation) whose depth sensor is that model on the whole frame
with parameters drawn at random (seeded, :func:`nocsforge_core.seeds.make_rng`) and not given
to the fit, then fits scenes/default.yaml (same size) to it with the defaults (``--model auto
--scope auto``). Prints the machine, the seconds per stage (target generation is not part of
the fit), the candidate table (model, scope, objective with its 95 % interval, the statistics
it worsens, the fitted parameters), the hidden parameters next to the fitted ones, and every
distance before and after with its interval. CPU time is the fairer figure on shared cores.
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
from nocsforge_core.seeds import make_rng
from studies.fit.command import fit_command, measure_target
from studies.fit.measures import summary, summary_distances
from studies.fit.search import baseline, measure_frames, render_frames
from studies.fit.space import fitted_scene
from studies.gap.measure import GapConfig

# the hidden parameters' ranges (inside each model's searched space)
HIDDEN = {"structured_light": {"baseline_m": (0.05, 0.15), "disparity_step_px": (1 / 16, 1 / 4),
                               "noise_scale": (0.5, 3.0), "shift_sigma_px": (0.2, 1.0)},
          "tof": {"shift_sigma_px": (0.1, 0.8), "noise_base_m": (0.001, 0.004), "noise_per_m": (0.002, 0.008),
                  "flying_p": (0.2, 0.9), "flying_threshold_m": (0.01, 0.05)}}


def sized(path: str, w: int, h: int) -> dict:
    d = scene_to_dict(load_scene(path))
    if (w, h) != (640, 480):
        d["camera"] = {"width": w, "height": h, "intrinsics": {"fx": 0.9 * w, "fy": 0.9 * w, "cx": w / 2, "cy": h / 2}}
    return d


def _iv(iv) -> str:
    return "" if iv is None else f" [{iv[0]:.3g}, {iv[1]:.3g}]"


def _v(v) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def print_candidates(doc: dict) -> None:
    print(f"  {'model':17s} {'scope':8s} {'objective [95 %]':28s} worsened / fitted parameters")
    for c in doc["candidates"]:
        kept = " <- kept" if (c["model"], c["scope"]) == (doc["model"], doc["scope"]) else ""
        print(f"  {c['model']:17s} {c['scope']:8s} {c['objective']:.4g}{_iv(c['objective_interval']):20s} "
              f"{', '.join(c['worsened']) or '-'}{kept}")
        print("      " + ", ".join(f"{k} {v:.4g}" for k, v in c["params_fitted"].items()))
    o = doc["objective"]
    print(f"  {'scene as given':26s} {o['before']:.4g}{_iv(o['before_interval'])}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hidden", nargs="+", choices=list(HIDDEN), default=["tof", "structured_light"])
    p.add_argument("--target-frames", type=int, default=40)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--budget", type=int, default=60)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="keep the targets and the fits here")
    a = p.parse_args()
    print(machine())
    root = a.out or Path(tempfile.mkdtemp(prefix="nocsforge-fit-bench-"))
    root.mkdir(parents=True, exist_ok=True)
    (root / "source.yaml").write_text(yaml.safe_dump(sized("scenes/default.yaml", a.width, a.height)))
    for model in a.hidden:
        rng = make_rng(a.seed, "fit-benchmark-hidden", model)
        truth = {k: float(rng.uniform(*r)) for k, r in HIDDEN[model].items()}
        target_scene = fitted_scene(scene_from_dict(sized("scenes/study_target.yaml", a.width, a.height)), model,
                                    truth, on_background=True)
        # keep the target's own harmonisation (fitted_scene sets the searched harmonize values)
        data = scene_to_dict(target_scene)
        data["harmonize"] = sized("scenes/study_target.yaml", a.width, a.height)["harmonize"]
        t0, c0 = time.perf_counter(), time.process_time()
        generate(scene_from_dict(data), root / f"target_{model}", frames=a.target_frames, val_frames=a.target_frames,
                 seed=1, progress=False, log=lambda s: None)
        print(f"\n=== hidden {model}: target generation {time.perf_counter() - t0:.1f} s wall, "
              f"{time.process_time() - c0:.1f} s CPU ({a.target_frames} frames, {a.width}x{a.height}, whole frame)")
        t0, c0 = time.perf_counter(), time.process_time()
        doc = fit_command(f"{root / f'target_{model}'}:nocsforge:val", str(root / "source.yaml"),
                          root / f"fit_{model}", frames=a.frames, max_frames=a.target_frames, budget=a.budget,
                          seed=a.seed, log=lambda s: None)
        timings = json.loads((root / f"fit_{model}" / "timings.json").read_text())
        print(f"fit: {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU; stages (s): "
              + ", ".join(f"{k} {v:.1f}" for k, v in timings.items() if k.endswith("_s")))
        for line in doc["summary"]:
            print("  " + line)
        print_candidates(doc)
        # the same objective at the hidden parameters, on the same scene frames and resamples:
        # below the fitted one, the search is the limit; above it, the statistics are
        g = GapConfig(max_frames=a.target_frames, seed=a.seed)
        tgt = measure_target(f"{root / f'target_{model}'}:nocsforge:val", a.target_frames, a.seed, g, False)
        src = scene_from_dict(sized("scenes/default.yaml", a.width, a.height))
        cache = render_frames(src, a.frames, a.seed)
        base = baseline(tgt, src, cache, g, seed=a.seed)
        at_truth = summary_distances(summary(measure_frames(cache, fitted_scene(src, model, truth, on_background=True), g),
                                             g), base.target_summary)
        print(f"  objective at the hidden parameters (same scene frames, no harmonize change): "
              f"{base.weighing.objective(at_truth):.4g}; fitted {doc['objective']['after']:.4g}")
        found = doc["model"] == model
        print(f"  picked the hidden model: {'yes' if found else 'NO'}")
        if found:
            print("  hidden vs fitted: " + ", ".join(f"{k} {v:.4g}/{doc['params_fitted'][k]:.4g}"
                                                     for k, v in truth.items()))
        else:
            print("  hidden: " + ", ".join(f"{k} {v:.4g}" for k, v in truth.items()))
        for k, d in doc["distances"].items():
            mark = "  WORSE" if d["worsened"] else ""
            print(f"    {k:24s} before {_v(d['before']):>9s}{_iv(d['before_interval']):22s} "
                  f"after {_v(d['after']):>9s}{_iv(d['after_interval']):22s} {d['unit']}{mark}")


if __name__ == "__main__":
    main()
