"""Executors: a run's frames mapped onto workers, each a :class:`~datagen.worker.FrameWorker`.

- ``local``: this process when one worker is asked for, else that many spawned processes
  on this machine (:func:`run_local`);
- ``ray``: Ray actors, one renderer per actor (:func:`run_ray`), on a cluster whose nodes
  share the output folder's file system.

Array jobs on a cluster scheduler use ``--shard`` (:mod:`datagen.generate`) with either.
Every worker gets the run's :class:`~datagen.job.GenerateJob` whole, and frames depend only
on (scene, seed, split, index), so the bytes are the same with any executor and worker count.
"""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys

from datagen.job import GenerateJob

_WORKER = None  # the FrameWorker of a local worker process
_PARENT_PID = None  # the run's process, which a local worker process must not outlive
_PR_SET_PDEATHSIG = 1  # prctl option: a signal for this process when its parent dies (Linux)


def run_frames(job: GenerateJob, tasks: list[tuple[str, int]], workers: int, executor: str = "local",
               address: str | None = None, assets=None):
    """Yield a FrameOutcome per (split, index) of ``tasks``, in the order they finish, on
    ``executor`` (``local`` or ``ray``) with ``workers`` workers. ``assets``: this process's
    AssetLibrary (used by the in-process worker); ``address``: the Ray cluster's."""
    if executor == "local":
        return run_local(job, tasks, workers, assets)
    return run_ray(job, tasks, workers, address)


def _lp_threads(workers: int) -> int:
    """llvmpipe threads per worker process: the machine's cores shared out."""
    return max(1, (os.cpu_count() or 2) // max(1, workers))


def exit_with_parent(parent_pid: int) -> None:
    """End this process when ``parent_pid`` (its parent) dies: a killed run must not leave
    workers writing frames into ``--out`` and printing BrokenPipeError tracebacks. On Linux the
    kernel sends SIGTERM (whose default ends the process without a traceback); elsewhere
    :func:`_run_chunk` checks the parent before each chunk."""
    global _PARENT_PID
    _PARENT_PID = parent_pid
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the check per chunk remains
            pass
    _exit_if_orphaned()  # the parent may have died before the request took effect


def _exit_if_orphaned() -> None:
    if _PARENT_PID is not None and os.getppid() != _PARENT_PID:
        os._exit(0)


def _init_worker(job: GenerateJob, lp_threads: int, parent_pid: int | None = None) -> None:
    os.environ["LP_NUM_THREADS"] = str(lp_threads)  # llvmpipe threads per process
    # Ctrl-C reaches the whole process group: the parent handles it (summary, manifest) and
    # ends the pool; workers printing their own KeyboardInterrupt tracebacks would bury that.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A closed terminal sends SIGHUP to the whole foreground group too: the parent ends the run
    # (manifest, summary, exit 129) and stops the pool, as for Ctrl-C.
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if parent_pid is not None:
        exit_with_parent(parent_pid)
    global _WORKER
    from datagen.worker import FrameWorker

    _WORKER = FrameWorker(job)


def _run_chunk(chunk: list[tuple[str, int]]):
    """A few frames in a row, each encoded and written while the next renders (the write is
    mostly fsync wait, which would otherwise leave the worker's core idle)."""
    _exit_if_orphaned()
    return list(_WORKER.run_pipelined(chunk))


def run_local(job: GenerateJob, tasks: list[tuple[str, int]], workers: int, assets=None):
    """Yield FrameOutcomes for ``tasks`` on ``workers`` local processes (spawned, never
    forked: a forked GL context hangs), or in this process when ``workers`` is 1, with
    ``assets`` (this process's AssetLibrary) when given."""
    if workers <= 1:
        from datagen.worker import FrameWorker

        w = FrameWorker(job, assets=assets)
        try:
            yield from w.run_pipelined(tasks)
        finally:
            w.close()
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(job, _lp_threads(workers), os.getpid())) as pool:
        size = max(1, min(4, len(tasks) // (2 * workers)))  # small enough to keep the workers balanced
        chunks = [tasks[i:i + size] for i in range(0, len(tasks), size)]
        for outcomes in pool.imap_unordered(_run_chunk, chunks):
            yield from outcomes


def run_ray(job: GenerateJob, tasks: list[tuple[str, int]], workers: int, address: str | None = None):
    """Yield FrameOutcomes for ``tasks`` on ``workers`` Ray actors, each holding a
    FrameWorker (assets loaded once per actor) that writes into ``job.out``, which must be on
    a file system shared by the cluster's nodes. ``address``: an existing cluster ("auto" or
    "ray://host:port"); None starts a local Ray instance for this run."""
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise ValueError("--executor ray needs the 'ray' package: pip install 'ray>=2.9'") from None

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address is None:
            kwargs["num_cpus"] = max(1, workers)
        ray.init(address=address, **kwargs)
    lp = _lp_threads(workers)

    @ray.remote(num_cpus=1)
    class RayFrameWorker:
        def __init__(self):
            os.environ["LP_NUM_THREADS"] = str(lp)
            from datagen.worker import FrameWorker

            self.w = FrameWorker(job)

        def run(self, split: str, index: int):
            return self.w.run(split, index)

    try:
        actors = [RayFrameWorker.remote() for _ in range(max(1, workers))]
        pool = ActorPool(actors)
        yield from pool.map_unordered(lambda a, t: a.run.remote(*t), tasks)
    finally:
        if started_here:
            ray.shutdown()
