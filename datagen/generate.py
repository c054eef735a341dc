"""A generation run: which frames to make, on which executor, and the run's bookkeeping.

Frames of a run are (split, index) pairs; a frame's bytes depend only on (scene, seed,
split, index), so the output does not depend on the worker count or the order. Finished
frames (their ``_meta.txt`` exists) are skipped, so rerunning an interrupted command
completes the dataset. ``manifest.json`` holds the scene, the seed, versions and the
counts, and nothing that depends on the machine or the run (no timings), so it is
byte-identical between runs too.
"""
from __future__ import annotations

import json
import platform
import shutil
import signal
import sys
import threading
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from datagen import executors
from datagen.config import SceneConfig, scene_to_dict
from datagen.job import GenerateJob
from datagen.preflight import (assets_digest, check_arguments, check_compatible, check_frame_memory, check_out_folder,
                                ignored_mesh_folders, keep_users_preview, refuse_files_in_the_way,
                                remove_stale_temporaries,
                                unused_mesh_folders_warning)
from nocsforge_core.camera25 import FRAMES_PER_FOLDER, frame_done
from nocsforge_core.category_set import CATEGORIES_FILE
from nocsforge_core.files import atomic_write_text, folder_mutex, lock_output

MANIFEST_VERSION = 1
MAX_LISTED_SKIPS = 200  # skipped frames (per reason) and asset files (per kind) named in the manifest


@dataclass
class RunPlan:
    n_train: int
    n_val: int

    def frames(self) -> list[tuple[str, int]]:
        return [("train", i) for i in range(self.n_train)] + [("val", i) for i in range(self.n_val)]


def plan_frames(cfg: SceneConfig, frames: int, val_frames: int | None = None) -> RunPlan:
    """Split ``frames`` into train and val by the scene's ``output.val_fraction`` (or an
    explicit ``val_frames``)."""
    if frames < 1:
        raise ValueError(f"--frames must be >= 1, got {frames}")
    n_val = int(round(frames * cfg.output.val_fraction)) if val_frames is None else int(val_frames)
    if not 0 <= n_val <= frames:
        raise ValueError(f"--val-frames must lie in 0..{frames}, got {n_val}")
    return RunPlan(frames - n_val, n_val)


@dataclass
class RunSummary:
    written: int = 0
    already_done: int = 0
    skipped: Counter = field(default_factory=Counter)
    skip_examples: dict = field(default_factory=dict)
    # reason -> [{"frame": split/%05d/%04d, "detail": ...}] (at most 2 x MAX_LISTED_SKIPS kept each; the
    # manifest lists the first MAX_LISTED_SKIPS by id): which frames were skipped and why, for nocsforge view
    skipped_frames: dict = field(default_factory=dict)
    timings_ms: dict = field(default_factory=dict)
    frames_timed: int = 0
    wall_s: float = 0.0
    # Seconds from the start of the frames to each frame's end, as the worker clocked it (worker
    # processes send results a chunk at a time, so arrival times would bunch), in order.
    done_s: list = field(default_factory=list)

    def rate_after(self, first: int) -> float | None:
        """Frames/s between the ``first``-th frame to finish and the last (the steady rate,
        start-up and first-use costs left out); None with fewer than ``first + 2`` frames."""
        done = sorted(self.done_s)
        if len(done) < first + 2:
            return None
        span = done[-1] - done[first - 1] if first > 0 else done[-1]
        return (len(done) - first) / span if span > 0 else None

    def add(self, result) -> None:
        if result.status == "written":
            self.written += 1
            self.frames_timed += 1
            for k, v in result.timings_ms.items():
                self.timings_ms[k] = self.timings_ms.get(k, 0.0) + v
        else:
            self.skipped[result.reason] += 1
            self.skip_examples.setdefault(result.reason, result.detail)
            listed = self.skipped_frames.setdefault(result.reason, [])
            folder, j = divmod(int(result.index), FRAMES_PER_FOLDER)
            listed.append({"frame": f"{result.split}/{folder:05d}/{j:04d}", "detail": str(result.detail)[:300]})
            if len(listed) > 2 * MAX_LISTED_SKIPS:  # bounded, and the same frames whatever order they end in
                del _by_frame(listed)[MAX_LISTED_SKIPS:]

    def listed_skips(self) -> dict:
        """Per reason, the first ``MAX_LISTED_SKIPS`` skipped frames by frame id: workers (and a
        resume, which makes the skipped frames again) finish frames in varying order, the
        manifest's bytes must not follow it."""
        return {r: _by_frame(v)[:MAX_LISTED_SKIPS] for r, v in sorted(self.skipped_frames.items())}

    def text(self) -> str:
        rate = self.written / self.wall_s if self.wall_s > 0 else 0.0
        steady = self.rate_after(10)
        after = f"; {steady:.2f} after the first 10" if steady is not None else ""
        lines = [f"frames written: {self.written} ({rate:.2f} frames/s{after}), already present: {self.already_done}, "
                 f"skipped: {sum(self.skipped.values())}"]
        for reason, n in sorted(self.skipped.items()):
            lines.append(f"  skipped {n} x {reason}: e.g. {self.skip_examples.get(reason, '')}")
        if self.frames_timed:
            per = {k: v / self.frames_timed for k, v in self.timings_ms.items()}
            lines.append("  mean ms per frame: " + ", ".join(f"{k} {v:.1f}" for k, v in per.items()))
        return "\n".join(lines)


def _by_frame(listed: list[dict]) -> list[dict]:
    listed.sort(key=lambda e: e["frame"])  # split/folder/index, zero-padded: id order
    return listed


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version  # pyrender is imported by datagen.render only

    import cv2
    import numpy
    import trimesh
    try:
        own = version("nocsforge")
    except PackageNotFoundError:
        own = "unknown"
    return {"nocsforge": own, "python": platform.python_version(), "numpy": numpy.__version__,
            "trimesh": trimesh.__version__, "pyrender": version("pyrender"), "opencv": cv2.__version__}


def write_manifest(job: GenerateJob, plan: RunPlan, summary: RunSummary | None, K, extra: dict | None = None) -> str:
    """Write ``job.out/manifest.json``; returns its status: ``complete`` when every planned
    frame is written or was skipped by this run, ``failed`` when this run ended with not one
    frame in the dataset (every frame skipped: a dataset of nothing is no finished dataset),
    ``partial`` otherwise (an interrupted run, or one shard of several: rerun without
    ``--shard`` to finish)."""
    out, cfg = job.out, job.scene
    counts = {}
    n_done = 0
    for split, n in (("train", plan.n_train), ("val", plan.n_val)):
        done = sum(frame_done(out, split, i, job.layout) for i in range(n))
        n_done += done
        counts[split] = {"frames_requested": n, "frames": done}
    n_skipped = sum(summary.skipped.values()) if summary else 0
    status = "complete" if summary is not None and n_done + n_skipped == plan.n_train + plan.n_val else "partial"
    if status == "complete" and n_done == 0 and n_skipped:
        status = "failed"
    manifest = {
        "format": "nocsforge", "version": MANIFEST_VERSION, "status": status,
        "layout": job.layout, "float_maps": bool(job.float_maps),
        "seed": int(job.seed),
        "width": cfg.camera.width, "height": cfg.camera.height,
        "intrinsics": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])},
        "splits": counts,
        "skipped": dict(sorted(summary.skipped.items())) if summary else {},
        # only when a frame was skipped: a run without skips writes the manifest it always did
        **({"skipped_frames": summary.listed_skips()} if summary and summary.skipped_frames
           else {}),
        "scene": scene_to_dict(cfg),
        "categories": {"file": CATEGORIES_FILE, "name": cfg.category_set.name, "digest": cfg.category_set.digest,
                       "names": list(cfg.category_set.names)},
        "versions": versions(),
        **(extra or {}),
    }
    # The set first: a reader that finds the manifest finds what its class ids mean.
    atomic_write_text(out / CATEGORIES_FILE, cfg.category_set.to_yaml())
    written = _previous_written(out)
    if written:  # what nocsforge wrote besides the frames stays named (datagen.preflight.own_file)
        manifest["written"] = written
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return status


def _previous_written(out: Path) -> dict:
    try:
        old = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}
    written = old.get("written") if isinstance(old, dict) else None
    return {str(k): str(v) for k, v in written.items()} if isinstance(written, dict) else {}


def record_written(out: Path, name: str) -> None:
    """Name ``out/name`` in the manifest's ``written`` record (its sha256): the files besides
    the frames that nocsforge wrote and may replace on a later run (:func:`datagen.preflight.own_file`)."""
    from nocsforge_core.files import sha256_file

    path = out / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest.setdefault("written", {})[name] = sha256_file(out / name)
    atomic_write_text(path, json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n; None -> (0, 1)."""
    if text is None:
        return 0, 1
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 3/100), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard i/n needs 0 <= i < n, got {text!r}")
    return i, n


# The signals a run ends on as on Ctrl-C: a scheduler's or ``kill``'s stop, and a closed terminal
# or ssh session (SIGHUP). The command exits 128 + the signal's number (143, 129).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class RunTerminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP during a run: handled as Ctrl-C is (partial manifest, the summary so
    far), and the command exits :attr:`exit_code` (128 + the signal: 143, 129) instead of 130."""

    exit_code = 128 + int(signal.SIGTERM)

    def __init__(self, signum: int = int(signal.SIGTERM)):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.exit_code = 128 + int(signum)


@contextmanager
def _sigterm_as_interrupt():
    """SIGTERM or SIGHUP raises :class:`RunTerminated` in the run's thread while the body runs;
    later ones are ignored so the manifest is written whole. Only the main thread may take
    signals: elsewhere (a notebook's worker thread) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        raise RunTerminated(signum)

    before = {s: signal.signal(s, stop) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)


def generate(cfg: SceneConfig, out: Path, frames: int = 100, seed: int = 0, workers: int = 1,
             val_frames: int | None = None, progress: bool = True, preview: bool = True,
             cache_dir=None, log=print, layout: str = "nocsforge", float_maps: bool = False,
             shard: str | None = None, executor: str = "local", address: str | None = None,
             prepare: bool | None = None, force: bool = False) -> RunSummary:
    """Make (or complete) the dataset ``out``. Returns the run's summary.

    shard ``"i/n"``: make only the frames at positions ``i, i + n, i + 2n, ...`` of the plan
    (for array jobs on a cluster scheduler; all shards write into the same ``out``).
    executor ``local`` (processes on this machine) or ``ray`` (``address`` of a running
    cluster, or a local Ray instance when None).
    prepare: make the asset cache's missing entries ahead of the frames
    (:mod:`datagen.assets.prepare`); None: when the run makes at least ``PREPARE_MIN_FRAMES``.
    ``force``: add to a folder holding frames but no manifest, or one made from other asset
    files (:mod:`datagen.preflight`).

    Bad arguments, a bad ``out`` and unusable assets raise ValueError before a frame is made;
    an ``out`` folder this call created is then removed again. Ctrl-C writes the manifest
    (``partial``), logs the summary so far and raises KeyboardInterrupt; so do SIGTERM and SIGHUP, raising
    :class:`RunTerminated` (a KeyboardInterrupt). ``out`` is locked for
    the run (:func:`nocsforge_core.files.lock_output`): a second run into it is refused.
    """
    out = Path(out)
    check_arguments(frames, workers, layout, executor, cfg.category_set)
    check_frame_memory(cfg, workers, executor)
    plan = plan_frames(cfg, frames, val_frames)
    shard_i, shard_n = parse_shard(shard)
    check_out_folder(out)
    # One writer per folder, from before the checks of what it holds to the manifest's last
    # write (the shards of one run share it); an out made here goes again if nothing came of it.
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        lock = lock_output(out, shared=shard_n > 1, log=log)
    except ValueError:
        if created:
            out.rmdir()
        raise
    try:
        with _sigterm_as_interrupt():
            return _generate_locked(cfg, out, plan, shard_i, shard_n, created, seed, workers, progress, preview,
                                    cache_dir, log, layout, float_maps, executor, address, prepare, force)
    finally:
        lock.release()
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()


def _generate_locked(cfg: SceneConfig, out: Path, plan: RunPlan, shard_i: int, shard_n: int, created: bool, seed,
                     workers, progress, preview, cache_dir, log, layout, float_maps, executor, address, prepare,
                     force) -> RunSummary:
    """:func:`generate` once ``out`` is locked (``created``: this call made it)."""
    from datagen.assets.library import scene_intrinsics

    if cache_dir is None:  # shared by runs; every worker must read the same validated lists
        from datagen.assets.cache import default_cache_dir

        cache_dir = str(default_cache_dir())
    job = GenerateJob(cfg, int(seed), out, cache_dir, layout, float_maps)  # what every worker gets
    foreign_folder = not created and not (out / "manifest.json").is_file()  # nothing in it is known to be ours
    splits = tuple(s for s, n in (("train", plan.n_train), ("val", plan.n_val)) if n > 0)
    try:
        K = scene_intrinsics(cfg)
        if shard_n > 1:  # shards share the lock: the first names the run's settings, the others match them
            with folder_mutex(out):
                check_compatible(out, cfg, seed, layout, float_maps, None, force)
                if not (out / "manifest.json").is_file() and not foreign_folder:  # (--force: nothing written yet)
                    write_manifest(job, plan, None, K, {})
        elif not created:  # before the asset library creates OUT/.cache
            check_compatible(out, cfg, seed, layout, float_maps, None, force)
        assets = _checked_assets(cfg, cache_dir, log, splits)
        digest = assets_digest(cfg, cache_dir)
        check_compatible(out, cfg, seed, layout, float_maps, digest, force)
        if preview and keep_users_preview(out, force, log):
            preview = False
        out.mkdir(parents=True, exist_ok=True)
    except BaseException:  # a bad input, or Ctrl-C before the first frame
        if created and shard_n == 1 and out.is_dir():  # shards may share a new out: keep it
            shutil.rmtree(out)  # made by this call only (it did not exist before)
        raise
    # With shards, another job's temporary files may be in flight in out.
    remove_stale_temporaries(out, cache_dir, out_too=shard_n == 1)
    all_frames = plan.frames()[shard_i::shard_n]
    tasks = [f for f in all_frames if not frame_done(out, *f, layout)]
    if foreign_folder:  # only with --force (check_compatible refused it otherwise)
        refuse_files_in_the_way(out, tasks, layout, float_maps, preview)
    summary = RunSummary(already_done=len(all_frames) - len(tasks))
    from datagen.assets.prepare import PREPARE_MIN_FRAMES, prepare_assets  # ahead of frames, once per cache

    if (prepare if prepare is not None else len(tasks) >= PREPARE_MIN_FRAMES):
        prepare_assets(assets, workers if executor == "local" else 1, progress, log)
    ignored = ignored_mesh_folders(cfg)
    if ignored:
        log(f"warning: {unused_mesh_folders_warning(ignored, cfg.category_set)}")
    extra = {"assets_digest": digest, "asset_skips": _asset_skips(assets), "ignored_mesh_folders": len(ignored)}
    files = _asset_skip_files(assets)
    if files:  # only then: a run without skipped assets writes the manifest it always did
        extra["asset_skip_files"] = files
    write_manifest(job, plan, None, K, extra)
    t0, t0_wall = time.perf_counter(), time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="frame", desc="generate", file=sys.stderr, dynamic_ncols=True)
    interrupted: KeyboardInterrupt | None = None  # Ctrl-C, SIGTERM or SIGHUP (RunTerminated)
    results = None
    try:
        results = executors.run_frames(job, tasks, workers, executor, address, assets)
        for result in results:
            summary.add(result)
            summary.done_s.append(result.finished_at - t0_wall)
            if bar is not None:
                bar.update(1)
                if summary.skipped:
                    bar.set_postfix(skipped=sum(summary.skipped.values()))
    except KeyboardInterrupt as err:
        interrupted = err
    finally:
        if results is not None and hasattr(results, "close"):
            results.close()  # joins the writer thread / ends the pool before the manifest
        if bar is not None:
            bar.close()
    summary.wall_s = time.perf_counter() - t0
    if layout == "camera25":  # mug_meta.pkl from every mug model written so far, this run's and earlier
        from datagen.write import write_camera25_extras

        write_camera25_extras(out, {"train": plan.n_train, "val": plan.n_val}, cfg.category_set)
    if shard_n > 1:
        summary.skipped.clear()  # another shard's frames may still be running: not "complete"
    status = write_manifest(job, plan, None if interrupted else summary, K, extra)
    log(f"status: {status}" + (" (interrupted: rerun the same command to finish)" if interrupted else ""))
    if interrupted:
        log(summary.text())
        raise interrupted
    if preview:
        from datagen.preview import write_preview

        if write_preview(out, out / "preview.png"):
            record_written(out, "preview.png")
    log(summary.text())
    return summary


def _asset_skip_files(assets) -> dict:
    """Which asset files the validation skipped and why (kind -> [{path, reason, detail}], at most
    MAX_LISTED_SKIPS each; for the manifest, only when there are any)."""
    out = {}
    for kind, report in getattr(assets, "reports", {}).items():
        files = getattr(report, "files", None)
        if files:
            out[kind] = [{"path": str(path), "reason": reason, "detail": str(detail)[:300]}
                         for path, reason, detail in sorted(files, key=lambda f: str(f[0]))[:MAX_LISTED_SKIPS]]
    return out


def _asset_skips(assets) -> dict:
    """Assets the validation skipped, by kind and reason (for the manifest)."""
    out = {}
    for kind, report in getattr(assets, "reports", {}).items():
        skipped = getattr(report, "skipped", None)
        if skipped:
            out[kind] = dict(sorted(skipped.items()))
    return out


def _checked_assets(cfg: SceneConfig, cache_dir, log=print, splits: tuple[str, ...] = ("train", "val")):
    """This process's AssetLibrary, validated: fail before any frame is rendered when a
    requested category has no usable model or a split (of those the run renders) no background."""
    from datagen.assets.library import AssetLibrary

    lib = AssetLibrary(cfg, cache_dir=cache_dir)
    wanted = [c for c in cfg.category_set.names if cfg.objects.categories.get(c, 0) > 0]
    lib.validate(wanted, log, splits)
    for split in splits:
        missing = [c for c in wanted if not lib.model_ids(c, split)]
        if missing:
            raise ValueError(f"no usable {split} models for categories {missing}: check objects.folders "
                             f"or set their weight in objects.categories to 0")
        if not lib.background_ids(split):
            raise ValueError(f"no {split} backgrounds: check backgrounds.folders")
    return lib
