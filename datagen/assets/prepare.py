"""Asset preparation ahead of frames: every background, its support plane and every built-in
mesh of a scene made once per machine, in parallel, before the first frame.

Without it, first use lands inside frames: a built-in background is rendered (~0.3 s), its
plane detected, a procedural mesh built (~10 ms) and its ``model.obj`` exported (~30 ms) in
the middle of a frame, so a cold run is slow and uneven. :func:`prepare_assets` lists the
disk-cache entries a scene's frames may read (built-in backgrounds, the planes of all
backgrounds, built-in meshes of the categories the scene draws), skips the ones present, and
makes the rest on ``workers`` processes with a progress bar of its own. Entries are the ones
the :class:`~datagen.assets.library.AssetLibrary` would write on first use (same keys, same
content), so preparing changes no output. Without a disk cache there is nothing to keep and
nothing is done.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
from dataclasses import dataclass

from datagen.assets.sources import BuiltinBackgrounds, BuiltinMeshes
from datagen.config import SceneConfig
from nocsforge_core.skips import Skipped
from nocsforge_core.categories import DISTRACTOR_NAME

_LIB = None  # the AssetLibrary of a preparation process
# Runs this long prepare by default: a full pool costs ~1 min of CPU once per machine, which a
# run of a few frames (a preview, a test) would not pay back.
PREPARE_MIN_FRAMES = 200


@dataclass
class Preparation:
    """What :func:`prepare_assets` found and did (counts of entries)."""

    present: int = 0
    made: int = 0
    unusable: int = 0  # backgrounds without a plane, unreadable files (counted skips later)

    def summary(self) -> str:
        return (f"assets: {self.made} prepared now, {self.present} ready in the cache"
                + (f", {self.unusable} unusable" if self.unusable else ""))


def pending_jobs(lib) -> tuple[list[tuple[str, str]], int]:
    """(jobs, present): the ``("plane", bg_id)`` / ``("mesh", model_id)`` jobs whose cache
    entries are missing for the library ``lib`` (which must have a disk cache), and how many
    entries are there already. A plane job also makes its background's entry."""
    jobs: list[tuple[str, str]] = []
    present = 0
    planes = lib.planes
    for split in ("train", "val"):
        for bg_id in lib.background_ids(split):
            done = planes.is_cached(bg_id)
            if done and isinstance(lib.backgrounds, BuiltinBackgrounds):
                done = lib.backgrounds.is_cached(bg_id)
            present += done
            if not done:
                jobs.append(("plane", bg_id))
    if isinstance(lib.meshes, BuiltinMeshes) and lib.meshes.cache is not None:
        oc = lib.cfg.objects
        cats = [c for c in lib.cfg.category_set.names if oc.categories.get(c, 0.0) > 0]
        if oc.distractors[1] > 0:
            cats.append(DISTRACTOR_NAME)
        for split in ("train", "val"):
            for c in cats:
                for model_id in lib.model_ids(c, split):
                    if lib.meshes.is_cached(model_id):
                        present += 1
                    else:
                        jobs.append(("mesh", model_id))
    return jobs, present


def run_job(lib, job: tuple[str, str]) -> bool:
    """Make the cache entries of one job with ``lib``; False when the asset is unusable."""
    kind, ident = job
    try:
        if kind == "plane":
            lib.plane(ident)
        else:
            lib.meshes.load(ident)
    except Skipped as err:
        if err.kind != "frame":  # the jobs hold validated meshes only: a mesh skip here is an error
            raise
        return False
    return True


def _init(cfg_json: str, cache_dir: str, parent_pid: int | None = None) -> None:
    global _LIB
    from datagen.assets.library import AssetLibrary
    from datagen.executors import exit_with_parent

    if parent_pid is not None:  # a killed run leaves no process filling the cache
        exit_with_parent(parent_pid)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # a closed terminal's SIGHUP: the parent ends the run

    _LIB = AssetLibrary(SceneConfig.model_validate_json(cfg_json), cache_dir=cache_dir)


def _run(job: tuple[str, str]) -> bool:
    return run_job(_LIB, job)


def prepare_assets(lib, workers: int = 1, progress: bool = True, log=print) -> Preparation:
    """Make the missing cache entries of ``lib``'s scene (an AssetLibrary) on ``workers``
    processes (this one when 1, filling ``lib``'s memory caches on the way). Returns the counts."""
    report = Preparation()
    if lib.cache_dir is None:
        return report
    jobs, report.present = pending_jobs(lib)
    if not jobs:
        return report
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="asset", desc="prepare assets", file=sys.stderr, dynamic_ncols=True)
    try:
        if workers <= 1 or len(jobs) < 8:
            results = (run_job(lib, j) for j in jobs)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(workers, initializer=_init,
                                                initargs=(lib.cfg.model_dump_json(), str(lib.cache_dir), os.getpid()))
            results = pool.imap_unordered(_run, jobs, chunksize=4)
        try:
            for ok in results:
                report.made += ok
                report.unusable += not ok
                if bar is not None:
                    bar.update(1)
        finally:
            if pool is not None:
                pool.close()
                pool.join()
    finally:
        if bar is not None:
            bar.close()
    log(report.summary())
    return report
