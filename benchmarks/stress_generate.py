"""Stress `nocsforge generate` to hunt a native crash (issue 13: one run in ~50 died with
``malloc(): smallbin double linked list corrupted`` at its first frame, right after another
run had filled the asset cache).

Runs short generations (2-4 frames) many times, each in a fresh process with
``PYTHONFAULTHANDLER=1`` (a native crash then prints the Python stack of every thread), and
cycles through the variables that could matter:

- workers: 1 (frames rendered in the main process) or 2 (spawned pool processes);
- writer thread: on (the pipelined encoder/writer thread of ``FrameWorker.run_pipelined``)
  or off (frames written in the rendering thread), for workers 1;
- cache: ``cold`` (a new cache folder), ``warm`` (the cache a previous run filled, the
  reported case: started right after that run ended) or ``shared`` (two runs at once on one
  cold cache, each filling it);
- EXR float maps on or off.

Prints one line per run and a table of outcomes per setting; any run ending by a signal, a
non-zero exit, or with ``Fatal Python error`` / ``malloc`` / ``corrupted`` in its output counts
as a crash, and its output is saved under ``--keep``.

    PYTHONPATH=. python benchmarks/stress_generate.py --runs 100 --work /tmp/stress

``--hostile``: instead, the fuzz and stress pass of issue 27 (:mod:`hostile_inputs`): every
hostile input once (``--rounds`` times), each command in a fresh process under a memory cap
(``--cap-gb``), checked for a documented exit status, a one-line message, no traceback, no
file touched outside its --out and a peak under the cap; prints per-case lines, the counts
per exit status and the failures.

    PYTHONPATH=. python benchmarks/stress_generate.py --hostile --work /tmp/hostile --cap-gb 6
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

# The child: generate with the writer thread switched off when asked (the sequential path is
# FrameWorker.run per frame, which writes the same bytes).
CHILD = r"""
import sys
from pathlib import Path
from datagen.config import load_scene
from datagen.generate import generate
import datagen.worker as w
out, cache, frames, seed, workers, writer, exr = sys.argv[1:8]
if writer == "off":
    w.FrameWorker.run_pipelined = lambda self, tasks: (self.run(*t) for t in tasks)
generate(load_scene(), Path(out), frames=int(frames), seed=int(seed), workers=int(workers), progress=False,
         preview=True, cache_dir=cache, float_maps=exr == "on", log=lambda s: None)
"""
BAD_WORDS = ("Fatal Python error", "malloc", "corrupted", "Segmentation fault", "double free")


def settings():
    """The cycle of settings: (workers, writer, cache, exr)."""
    combos = [(1, "on"), (1, "off"), (2, "off")]
    return [(w, wr, c, e) for (w, wr), c, e in itertools.product(combos, ("warm", "cold", "shared"), ("off", "on"))]


def launch(work: Path, tag: str, cache: Path, frames: int, seed: int, workers: int, writer: str, exr: str):
    out = work / f"out-{tag}"
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONFAULTHANDLER": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", CHILD, str(out), str(cache), str(frames), str(seed), str(workers),
                             writer, exr], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def crashed(rc: int, text: str) -> bool:
    return rc != 0 or any(w in text for w in BAD_WORDS)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--work", type=Path, default=Path("/tmp/nocsforge-stress"))
    ap.add_argument("--keep", type=Path, default=None, help="folder for the output of crashed runs (default WORK/crashes)")
    ap.add_argument("--frames", type=int, nargs=2, default=(2, 4), help="frames per run: min max")
    ap.add_argument("--hostile", action="store_true", help="run the hostile inputs of hostile_inputs.py instead")
    ap.add_argument("--cap-gb", type=float, default=6.0, help="--hostile: address-space cap per command (GB)")
    ap.add_argument("--rounds", type=int, default=1, help="--hostile: times each input is run")
    ap.add_argument("--only", nargs="*", default=None, help="--hostile: case names to run")
    args = ap.parse_args()
    if args.hostile:
        return hostile(args)
    work = args.work
    keep = args.keep or work / "crashes"
    work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    outcomes: Counter = Counter()
    crashes = []
    warm = work / "cache-warm"
    cycle = settings()
    t0 = time.perf_counter()
    for n in range(args.runs):
        workers, writer, cache_mode, exr = cycle[n % len(cycle)]
        frames = args.frames[0] + n % (args.frames[1] - args.frames[0] + 1)
        key = f"w{workers} writer-{writer} cache-{cache_mode} exr-{exr}"
        if cache_mode == "shared":
            cache = work / f"cache-shared-{n}"
            procs = [launch(work, f"{n}{c}", cache, frames, n + k, workers, writer, exr) for k, c in enumerate("ab")]
        else:
            cache = warm if cache_mode == "warm" else work / f"cache-cold-{n}"
            procs = [launch(work, str(n), cache, frames, n, workers, writer, exr)]
        for p in procs:
            text = p.communicate()[0]
            rc = p.returncode
            bad = crashed(rc, text)
            outcomes[(key, "crash" if bad else "ok")] += 1
            print(f"run {n:4d} {key:<40} frames {frames} rc {rc}{'  CRASH' if bad else ''}", flush=True)
            if bad:
                keep.mkdir(parents=True, exist_ok=True)
                (keep / f"run-{n}-{p.pid}.txt").write_text(text)
                crashes.append({"run": n, "setting": key, "rc": rc, "tail": text[-400:]})
        if cache_mode != "warm":
            shutil.rmtree(cache, ignore_errors=True)
        for p in work.glob("out-*"):
            shutil.rmtree(p, ignore_errors=True)
    wall = time.perf_counter() - t0
    runs = sum(outcomes.values())
    print(f"\n{runs} generate processes in {wall:.0f} s, crashes: {len(crashes)}")
    for key in sorted({k for k, _ in outcomes}):
        print(f"  {key:<40} ok {outcomes[(key, 'ok')]:4d}  crash {outcomes[(key, 'crash')]:3d}")
    print(json.dumps({"processes": runs, "crashes": crashes}, indent=1))
    return 1 if crashes else 0


def hostile(args) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from hostile_inputs import CASES, run_case

    work = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    cap = int(args.cap_gb * (1 << 30))
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"cap {args.cap_gb} GB per command")
    results = []
    for r in range(args.rounds):
        for case in CASES:
            if args.only and case.name not in args.only:
                continue
            res = run_case(case, work / f"round{r}", cap, timeout_s=900)
            results.append(res)
            flag = "  FAIL: " + "; ".join(res["problems"]) if res["problems"] else ""
            print(f"{res['case']:<24} rc {res['rc']}  {res['s']:6.1f} s  peak {res['peak'] >> 20:5d} MB  "
                  f"{res['message'][:90]}{flag}", flush=True)
    by_rc = Counter(res["rc"] for res in results)
    failures = [res for res in results if res["problems"]]
    print(f"\ninputs tried: {len(results)}; per exit code: {dict(sorted(by_rc.items()))}; failures: {len(failures)}; "
          f"largest peak {max(res['peak'] for res in results) >> 20} MB (cap {cap >> 20} MB)")
    for res in failures:
        print(f"  {res['case']}: {'; '.join(res['problems'])}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
