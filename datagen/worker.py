"""Making one frame end to end: sample -> render -> compose -> write.

A :class:`FrameWorker` holds what a process needs (the asset library and one renderer) and
turns a frame index into files and a :class:`FrameOutcome` (written or skipped, why, and
the time per stage). It knows nothing about parallelism: executors in
:mod:`datagen.generate` and :mod:`datagen.executors` map frame indices to workers.
"""
from __future__ import annotations

import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from datagen.assets.library import AssetLibrary
from datagen.compose import Frame, compose
from datagen.config import SceneConfig
from datagen.sample import FrameSpec, sample_frame
from nocsforge_core.skips import FrameSkipped
from datagen.write import write_frame, write_model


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


class FrameWorker:
    """Makes frames of one scene and seed into ``out_dir``. ``assets``: the process's asset
    library when it has one already (e.g. the one the run validated); else one is built."""

    def __init__(self, cfg: SceneConfig, seed: int, out_dir: Path | None, cache_dir=None,
                 layout: str = "nocsforge", float_maps: bool = False, assets: AssetLibrary | None = None):
        from datagen.render import Renderer  # GL context only in the process that renders

        self.cfg, self.seed = cfg, int(seed)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.layout, self.float_maps = layout, float_maps
        self.assets = assets if assets is not None else AssetLibrary(cfg, cache_dir=cache_dir)
        self.renderer = Renderer(cfg.camera.width, cfg.camera.height)
        hc = cfg.harmonize
        self._match_noise = hc.enabled and hc.match_noise

    def close(self) -> None:
        self.renderer.close()

    def make(self, split: str, index: int) -> tuple[Frame | None, FrameOutcome]:
        """Sample, render and compose a frame (no writing). Retries with the next attempt
        number when a sample cannot be made or shows no category object."""
        timings: dict[str, float] = {}
        last: FrameSkipped | None = None
        for attempt in range(self.cfg.render.max_attempts):
            t0 = time.perf_counter()
            try:
                spec: FrameSpec = sample_frame(self.cfg, self.seed, split, index, self.assets, attempt=attempt)
            except FrameSkipped as err:
                last = err
                if err.reason in ("no_backgrounds", "no_models"):
                    break
                continue
            models = {o.model_id: self.assets.model(o.model_id) for o in spec.objects}
            background = self.assets.background(spec.background_id)
            t1 = time.perf_counter()
            out = self.renderer.render(spec, models, background.K)
            t2 = time.perf_counter()
            sigma = self.assets.noise_sigma(spec.background_id) if self._match_noise else None
            frame = compose(background, out, spec, self.cfg, noise_sigma=sigma)
            t3 = time.perf_counter()
            _add(timings, {"sampling": 1e3 * (t1 - t0), **out.timings_ms, "composition": 1e3 * (t3 - t2)})
            if any(i.cls_id > 0 for i in frame.instances):
                frame.timings_ms = timings
                return frame, FrameOutcome(split, index, "written", timings_ms=timings, n_instances=len(frame.instances))
            last = FrameSkipped("nothing_visible", f"{split}/{index} attempt {attempt}: no category object visible")
        assert last is not None
        return None, FrameOutcome(split, index, "skipped", last.reason, last.detail, timings)

    def _make_safe(self, split: str, index: int) -> tuple[Frame | None, FrameOutcome, list]:
        """:meth:`make`, with every failure turned into a counted skip, and the models the
        frame's visible instances use (resolved here, in the rendering thread)."""
        try:
            frame, result = self.make(split, index)
        except FrameSkipped as err:  # e.g. a background of the wrong size
            return None, FrameOutcome(split, index, "skipped", err.reason, err.detail), []
        except Exception as err:  # noqa: BLE001 - one bad asset must not end a long run
            where = traceback.extract_tb(err.__traceback__)[-1]
            return None, FrameOutcome(split, index, "skipped", f"error:{type(err).__name__}",
                                     f"{split}/{index}: {err} (at {Path(where.filename).name}:{where.lineno})"), []
        if frame is None:
            return None, result, []
        shown = {i.inst_id for i in frame.instances}
        models = [self.assets.model(o.model_id) for o in frame.spec.objects if o.inst_id in shown]
        return frame, result, models

    def _write(self, frame: Frame, result: FrameOutcome, models: list) -> FrameOutcome:
        t0 = time.perf_counter()
        for model in models:
            write_model(self.out_dir, frame.split, model, self.assets.model_obj(model.model_id))
        t1 = time.perf_counter()
        w = write_frame(self.out_dir, frame, self.cfg.output.png_compression, self.layout, self.float_maps)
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
