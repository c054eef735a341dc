"""Throughput of the augment library.

Prints the machine, then instances/s (and ms per batch) for every point-batch augmentation and
for the full default pipeline on a batch of B x N points (M model points each): the numpy
single-sample path looped over the batch, the torch batch path on CPU, and on CUDA when there is
one; then the same for ``color_jitter`` on RGB crops; then ms per 640x480 frame for each depth model of ``augment.depth.DEPTH_MODELS``.

Each single-step row runs the step with p = 1 (it fires on every sample it applies to: the box
cage only on bowls and mugs, the warp not on laptops); the default-pipeline row uses the
published probabilities. Times are the median of ``--reps`` runs after a warm-up (the best run in
brackets), so a busy shared machine shows as a gap between the two.

    .venv/bin/python benchmarks/augment_throughput.py [--batch 64] [--points 1024] [--reps 20] [--threads 2]
    .venv/bin/python benchmarks/augment_throughput.py --compare-hspose [--reps 40]

``--compare-hspose``: only the full default pipeline against the HS-Pose-style batched recipe
of ``benchmarks/hspose_augment.py``, in this process, interleaved rep by rep in rotating
order, with 1 and 2 torch threads: median ms per batch, instances/s and minor page faults per
call of each, and of the pipeline called with ``threads=1`` (the same output). A call faults
in whatever memory the allocator handed back to the system after the previous call, which
decides much of the comparison; to compare the arithmetic alone, run it with the allocator
told to keep its memory: ``MALLOC_MMAP_THRESHOLD_=1000000000 MALLOC_TRIM_THRESHOLD_=1000000000``.

On a shared machine, torch's OpenMP threads stall whenever another process holds a core (the
median then runs far above the best); ``--threads 1`` gives steadier numbers there.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch

from augment import depth as depth_models
from augment.diagnostics import synthetic_sample
from augment.pipeline import DEFAULT_PIPELINE, build_pipeline
from augment.step import to_batch
from nocsforge_core.categories import CAMERA_K

SINGLE_STEPS = [
    {"name": "box_scale", "p": 1.0},
    {"name": "box_scale", "p": 1.0, "flare": True},
    {"name": "box_cage", "p": 1.0},
    {"name": "nonlinear", "p": 1.0},
    {"name": "pose", "p": 1.0},
    {"name": "jitter", "p": 1.0},
    {"name": "outliers", "p": 1.0},
    {"name": "dropout", "p": 1.0},
    {"name": "dropout", "p": 1.0, "mode": "occlusion"},
    {"name": "canonicalize_symmetric", "p": 1.0},
]


def timed(fn, reps: int) -> tuple[float, float]:
    """(median, best) seconds of ``fn()`` over ``reps`` runs after one warm-up."""
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def label(entry: dict) -> str:
    extra = {k: v for k, v in entry.items() if k not in ("name", "p")}
    return entry["name"] + (" " + " ".join(f"{k}={v}" for k, v in extra.items()) if extra else "")


def row(name: str, B: int, numpy_s, cpu_s, cuda_s) -> str:
    def cell(t):
        if t is None:
            return f"{'-':>26}"
        med, best = t
        return f"{B / med:9.0f} /s {med * 1e3:7.2f} ms [{best * 1e3:5.2f}]"

    return f"{name:34s} {cell(numpy_s)} {cell(cpu_s)} {cell(cuda_s)}"


def bench_points(B: int, N: int, M: int, reps: int) -> None:
    rng = np.random.default_rng(0)
    samples = [synthetic_sample(rng, 1 + i % 6, N, M, handle_visible=bool(i % 4 < 2)) for i in range(B)]
    batch = to_batch(samples, dtype=torch.float32)
    cuda_batch = {k: v.cuda() for k, v in batch.items()} if torch.cuda.is_available() else None
    print(f"\npoint batches: B={B} N={N} M={M} float32; cells: instances/s, ms per batch [best ms]")
    print(f"{'augmentation':34s} {'numpy (per-sample loop)':>26} {'torch CPU':>26} {'torch CUDA':>26}")
    entries = [(label(e), [e]) for e in SINGLE_STEPS] + [("FULL default pipeline", list(DEFAULT_PIPELINE))]
    for name, block in entries:
        pipe = build_pipeline(block)
        nrng = np.random.default_rng(1)
        numpy_s = timed(lambda: [pipe.apply_numpy(s, nrng) for s in samples], max(3, reps // 5))
        gen = torch.Generator().manual_seed(1)
        cpu_s = timed(lambda: pipe.apply_torch(batch, gen), reps)
        cuda_s = None
        if cuda_batch is not None:
            cgen = torch.Generator(device="cuda").manual_seed(1)

            def run_cuda():
                pipe.apply_torch(cuda_batch, cgen)
                torch.cuda.synchronize()

            cuda_s = timed(run_cuda, reps)
        print(row(name, B, numpy_s, cpu_s, cuda_s), flush=True)


def minor_faults() -> int:
    """Minor page faults of this process so far (0 where ``resource`` is missing)."""
    try:
        import resource
    except ImportError:  # not on Windows
        return 0
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def compare_hspose(B: int, N: int, M: int, reps: int, threads: tuple[int, ...] = (1, 2)) -> None:
    """The default pipeline and the HS-Pose-style recipe on the same batch, interleaved.

    The reference gets what HS-Pose's data loader provides (the y-symmetry flags, the NOCS scale
    and its per-sample ``aug_bb`` / ``aug_rt_t`` / ``aug_rt_r``, drawn afresh each rep outside
    the timed call, as HS-Pose draws them in its dataset); the pipeline draws all its
    parameters inside its timed call."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from hspose_augment import data_augment, draw_loader_params

    from augment.step import symmetric_mask_torch

    rng = np.random.default_rng(0)
    samples = [synthetic_sample(rng, 1 + i % 6, N, M, handle_visible=bool(i % 4 < 2)) for i in range(B)]
    batch = to_batch(samples, dtype=torch.float32)
    pipe = build_pipeline(list(DEFAULT_PIPELINE))
    gen = torch.Generator().manual_seed(1)
    ref_gen = torch.Generator().manual_seed(1)
    sym, nocs_scale = symmetric_mask_torch(batch), torch.linalg.norm(batch["size"], dim=1)
    loader = {}

    def reference():
        data_augment(batch["points"], batch["R"], batch["t"], batch["size"], batch["model_points"], nocs_scale, sym,
                     batch["cls_id"], *loader["params"], ref_gen)

    runs = {
        "HS-Pose data_augment (reference)": (lambda: loader.update(params=draw_loader_params(B, ref_gen)), reference),
        "nocsforge FULL default pipeline": (lambda: None, lambda: pipe.apply_torch(batch, gen)),
        "nocsforge, apply_torch(threads=1)": (lambda: None, lambda: pipe.apply_torch(batch, gen, threads=1)),
    }
    times = {(n, th): [] for n in runs for th in threads}
    faults = {(n, th): [] for n in runs for th in threads}
    for _ in range(2):  # warm-up
        for prepare, fn in runs.values():
            prepare()
            fn()
    names = list(runs)
    for rep in range(reps):
        for th in threads:
            torch.set_num_threads(th)
            # Each call's cost depends on what ran before it (memory the allocator handed back to
            # the OS is faulted in again, ~2.5 us a 4 KB page on the development VM): rotate the
            # order so no run always follows the same one, and count the page faults of each call.
            for name in names[rep % len(names):] + names[:rep % len(names)]:
                prepare, fn = runs[name]
                prepare()
                f0 = minor_faults()
                t0 = time.perf_counter()
                fn()
                times[name, th].append(time.perf_counter() - t0)
                faults[name, th].append(minor_faults() - f0)
    print(f"\nHS-Pose comparison: B={B} N={N} M={M} float32, torch CPU, {reps} reps in rotating order; "
          "median ms per batch, instances/s [best ms], median page faults per call")
    for th in threads:
        for name in runs:
            ts = times[name, th]
            med = statistics.median(ts)
            print(f"  threads={th} {name:34s} {med * 1e3:7.2f} ms {B / med:9.0f} /s [{min(ts) * 1e3:6.2f}] "
                  f"{statistics.median(faults[name, th]):6.0f} faults")
        ref = statistics.median(times[list(runs)[0], th])
        print(f"  threads={th} nocsforge speed relative to the reference: "
              f"{ref / statistics.median(times[list(runs)[1], th]):.2f}x "
              f"(with threads=1: {ref / statistics.median(times[list(runs)[2], th]):.2f}x)")


def bench_images(B: int, reps: int, crops: tuple[int, ...] = (64, 192)) -> None:
    """``color_jitter`` on batches of RGB crops (B, 3, S, S) float in [0, 1]: the cpu recipes' 64
    and SGPA's published 192."""
    print(f"\nRGB crops: B={B} float32, color_jitter p=1; cells: instances/s, ms per batch [best ms]")
    pipe = build_pipeline([{"name": "color_jitter", "p": 1.0}])
    for S in crops:
        rng = np.random.default_rng(0)
        samples = [{"rgb": rng.random((3, S, S), dtype=np.float32), "points": np.zeros((1, 3), np.float32)} for _ in range(B)]
        batch = {"rgb": torch.from_numpy(np.stack([x["rgb"] for x in samples])), "points": torch.zeros(B, 1, 3)}
        nrng = np.random.default_rng(1)
        numpy_s = timed(lambda: [pipe.apply_numpy(x, nrng) for x in samples], max(3, reps // 5))
        gen = torch.Generator().manual_seed(1)
        cpu_s = timed(lambda: pipe.apply_torch(batch, gen), reps)
        cuda_s = None
        if torch.cuda.is_available():
            cuda_batch = {k: v.cuda() for k, v in batch.items()}
            cgen = torch.Generator(device="cuda").manual_seed(1)

            def run_cuda():
                pipe.apply_torch(cuda_batch, cgen)
                torch.cuda.synchronize()

            cuda_s = timed(run_cuda, reps)
        print(row(f"color_jitter {S}x{S}", B, numpy_s, cpu_s, cuda_s), flush=True)


def bench_depth(reps: int) -> None:
    h, w = 480, 640
    yy, xx = np.mgrid[:h, :w]
    depth = (0.9 - 0.0004 * (yy - h / 2)).astype(np.float32)  # a tilted table
    depth[(np.abs(yy - 260) < 60) & (np.abs(xx - 320) < 80)] = 0.7  # a box on it
    print("\ndepth models: ms per 640x480 frame [best]")
    for name in sorted(depth_models.DEPTH_MODELS):
        rng = np.random.default_rng(0)
        try:
            med, best = timed(lambda: depth_models.apply_depth_model(name, depth, CAMERA_K, rng), max(3, reps // 4))
        except Exception as e:  # report and go on: one model failing says nothing about the others
            print(f"{name:20s} failed: {type(e).__name__}: {e}")
            continue
        print(f"{name:20s} {med * 1e3:8.2f} ms [{best * 1e3:6.2f}]", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--model-points", type=int, default=1024)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's own)")
    ap.add_argument("--no-depth", action="store_true")
    ap.add_argument("--compare-hspose", action="store_true",
                    help="only the default pipeline against the HS-Pose-style reference, 1 and 2 threads")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {platform.platform()} | python {platform.python_version()} | {platform.processor() or platform.machine()}")
    print(f"cpus: {os.cpu_count()} | torch {torch.__version__} threads {torch.get_num_threads()} | numpy {np.__version__}")
    if torch.cuda.is_available():
        print(f"cuda: {torch.cuda.get_device_name(0)}")
    else:
        print("cuda: not available")
    try:
        load = os.getloadavg()
        print(f"load average: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (other work on the machine skews the medians)")
    except OSError:
        pass
    if args.compare_hspose:
        with torch.no_grad():
            compare_hspose(args.batch, args.points, args.model_points, args.reps)
        return
    with torch.no_grad():
        bench_points(args.batch, args.points, args.model_points, args.reps)
        bench_images(args.batch, args.reps)
    if not args.no_depth:
        bench_depth(args.reps)


if __name__ == "__main__":
    main()
