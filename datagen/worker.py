"""Making one frame end to end: sample -> render -> compose -> write.

:func:`make_frame` is the one frame loop (sample, render and compose, with the retries), used
by the :class:`FrameWorker` here and by ``nocsforge fit`` (:mod:`studies.fit.search`). A
:class:`FrameWorker` holds what a process needs (the job, the asset library, one renderer and
the scene's built depth-sensor pipeline) and turns a frame index into files and a
:class:`FrameOutcome` (written or skipped, why, and the time per stage). It knows nothing
about parallelism: :mod:`datagen.executors` maps frame indices to workers.
"""
from __future__ import annotations

import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from datagen.assets.cache import CacheWriteError
from datagen.assets.base import Background
from datagen.assets.library import AssetLibrary
from datagen.compose import Frame, compose, depth_sensor_pipeline
from datagen.config import SceneConfig
from datagen.job import GenerateJob
from datagen.render import Renderer, RenderOut
from datagen.sample import FrameSpec, sample_frame
from nocsforge_core.skips import Skipped
from datagen.assets.background_bop import clutter_model
from datagen.write import model_mug_meta, write_frame, write_model
from nocsforge_core.camera25 import MUG_CLASS_ID


@dataclass
class FrameOutcome:
    """What became of one frame (sent back from worker processes)."""

    split: str
    index: int
    status: str  # "written" | "skipped"
    reason: str = ""
    detail: str = ""
    timings_ms: dict = field(default_factory=dict)
    n_instances: int = 0
    # time.time() when the frame was given up (the outcome's creation) or written (set by the write)
    finished_at: float = field(default_factory=time.time)


@dataclass
class MadeFrame:
    """A composed frame and what it was composed from (``nocsforge fit`` composes the same
    background and render again with each candidate's scene)."""

    frame: Frame
    background: Background
    render: RenderOut


def make_frame(cfg: SceneConfig, seed: int, split: str, index: int, assets: AssetLibrary, renderer: Renderer,
               depth_sensor=None, timings: dict | None = None) -> MadeFrame:
    """Sample, render and compose frame ``index`` of ``split`` (no writing), retrying with
    the next attempt number when a sample cannot be made or shows no category object, up to
    ``cfg.render.max_attempts``. ``renderer``: one of the scene's image size (one per
    process: it holds the GL context). ``depth_sensor``: ``cfg``'s
    :func:`~datagen.compose.depth_sensor_pipeline` (built per frame when None and the scene
    has one). ``timings``: milliseconds per stage are added to it.

    Raises a frame :class:`~nocsforge_core.skips.Skipped`: the last attempt's reason when no
    attempt gives a frame (at once for ``no_backgrounds`` / ``no_models``, which no other
    attempt changes), or an unusable model or background of the sample (not retried).
    """
    timings = {} if timings is None else timings
    hc = cfg.harmonize
    match_noise = hc.enabled and hc.match_noise
    last: Skipped | None = None
    for attempt in range(cfg.render.max_attempts):
        t0 = time.perf_counter()
        try:
            spec: FrameSpec = sample_frame(cfg, seed, split, index, assets, attempt=attempt)
        except Skipped as err:
            last = err
            if err.reason in ("no_backgrounds", "no_models"):
                break
            continue
        models = {o.model_id: assets.model(o.model_id) for o in spec.objects}
        background = assets.background(spec.background_id)
        t1 = time.perf_counter()
        out = renderer.render(spec, models, background.K)
        t2 = time.perf_counter()
        sigma = assets.noise_sigma(spec.background_id) if match_noise else None
        frame = compose(background, out, spec, cfg, noise_sigma=sigma, depth_sensor=depth_sensor)
        t3 = time.perf_counter()
        _add(timings, {"sampling": 1e3 * (t1 - t0), **out.timings_ms, "composition": 1e3 * (t3 - t2)})
        if any(i.cls_id > 0 for i in frame.instances):
            return MadeFrame(frame, background, out)
        last = Skipped("nothing_visible", f"{split}/{index} attempt {attempt}: no category object visible")
    assert last is not None
    raise last


class FrameWorker:
    """Makes the frames of ``job`` into ``job.out``. ``assets``: the process's asset library
    when it has one already (e.g. the one the run validated); else one is built."""

    def __init__(self, job: GenerateJob, assets: AssetLibrary | None = None):
        cfg = job.scene
        self.job, self.cfg, self.seed = job, cfg, int(job.seed)
        self.out_dir = Path(job.out)
        self.assets = assets if assets is not None else AssetLibrary(cfg, cache_dir=job.cache_dir)
        self.renderer = Renderer(cfg.camera.width, cfg.camera.height)
        self.depth_sensor = depth_sensor_pipeline(cfg)  # validated once, applied to every frame

    def close(self) -> None:
        self.renderer.close()

    def make(self, split: str, index: int) -> tuple[Frame | None, FrameOutcome]:
        """:func:`make_frame` with this worker's assets and renderer: the frame (None when
        every attempt failed) and its outcome."""
        timings: dict[str, float] = {}
        try:
            made = make_frame(self.cfg, self.seed, split, index, self.assets, self.renderer, self.depth_sensor, timings)
        except Skipped as err:
            return None, FrameOutcome(split, index, "skipped", err.reason, err.detail, timings)
        frame = made.frame
        frame.timings_ms = timings
        return frame, FrameOutcome(split, index, "written", timings_ms=timings, n_instances=len(frame.instances))

    def _make_safe(self, split: str, index: int) -> tuple[Frame | None, FrameOutcome, list]:
        """:meth:`make`, with every failure turned into a counted skip, and the models the
        frame's visible instances use (resolved here, in the rendering thread)."""
        try:
            frame, result = self.make(split, index)
        except CacheWriteError:  # a full cache disk fails every frame alike: end the run
            raise
        except Exception as err:  # noqa: BLE001 - one bad asset must not end a long run
            where = traceback.extract_tb(err.__traceback__)[-1]
            return None, FrameOutcome(split, index, "skipped", f"error:{type(err).__name__}",
                                     f"{split}/{index}: {err} (at {Path(where.filename).name}:{where.lineno})"), []
        if frame is None:
            return None, result, []
        shown = {i.inst_id for i in frame.instances}
        models = [self.assets.model(o.model_id) for o in frame.spec.objects if o.inst_id in shown]
        models += [clutter_model(mid, c) for mid, c in frame.clutter.items()]  # a BOP background's objects
        return frame, result, models

    def _write(self, frame: Frame, result: FrameOutcome, models: list) -> FrameOutcome:
        t0 = time.perf_counter()
        layout = self.job.layout
        mug_meta = {}
        for model in models:
            own = layout == "nocsforge" and model.model_id not in frame.clutter  # clutter: exported here
            write_model(self.out_dir, frame.split, model, self.assets.model_obj(model.model_id) if own else None, layout)
            if layout == "camera25" and model.cls_id == MUG_CLASS_ID:
                mug_meta[model.model_id] = model_mug_meta(model)
        t1 = time.perf_counter()
        w = write_frame(self.out_dir, frame, self.cfg.output.png_compression, layout, self.job.float_maps, mug_meta)
        w["write"] += 1e3 * (t1 - t0)
        _add(result.timings_ms, w)
        result.finished_at = time.time()
        return result

    def run(self, split: str, index: int) -> FrameOutcome:
        """Make and write one frame (and the models it uses)."""
        frame, result, models = self._make_safe(split, index)
        return result if frame is None else self._write(frame, result, models)

    def run_pipelined(self, tasks: list[tuple[str, int]]):
        """Yield a FrameOutcome per task, encoding and writing frame i in a thread while frame
        i + 1 is sampled and rendered (OpenCV's PNG encoder and file I/O release the GIL).
        The bytes are those of :meth:`run`."""
        with ThreadPoolExecutor(max_workers=1) as pool:
            pending = None
            for split, index in tasks:
                frame, result, models = self._make_safe(split, index)
                if pending is not None:
                    yield pending.result()
                    pending = None
                if frame is None:
                    yield result
                else:
                    pending = pool.submit(self._write, frame, result, models)
            if pending is not None:
                yield pending.result()


def _add(acc: dict, new: dict) -> None:
    for k, v in new.items():
        acc[k] = acc.get(k, 0.0) + v
