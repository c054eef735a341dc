"""The Ray executor: frames mapped onto Ray actors, one renderer per actor.

Local processes live in :func:`datagen.generate.run_local`; array jobs use ``--shard``.
With Ray, every actor holds a :class:`~datagen.worker.FrameWorker` (assets loaded once per
actor) and writes into the same output folder, which must be on a file system shared by the
cluster's nodes. Frames depend only on (scene, seed, split, index), so the bytes are the
same as with any other executor.
"""
from __future__ import annotations

import os
from pathlib import Path


def run_ray(cfg, seed: int, out: Path, tasks: list[tuple[str, int]], workers: int, cache_dir=None,
            layout: str = "nocsforge", float_maps: bool = False, address: str | None = None):
    """Yield FrameOutcomes for ``tasks`` on ``workers`` Ray actors. ``address``: an existing
    cluster ("auto" or "ray://host:port"); None starts a local Ray instance for this run."""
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
    lp = max(1, (os.cpu_count() or 2) // max(1, workers))
    cfg_json = cfg.model_dump_json()

    @ray.remote(num_cpus=1)
    class RayFrameWorker:
        def __init__(self):
            os.environ["LP_NUM_THREADS"] = str(lp)
            from datagen.config import SceneConfig
            from datagen.worker import FrameWorker

            self.w = FrameWorker(SceneConfig.model_validate_json(cfg_json), seed, Path(out), cache_dir=cache_dir,
                                 layout=layout, float_maps=float_maps)

        def run(self, split: str, index: int):
            return self.w.run(split, index)

    try:
        actors = [RayFrameWorker.remote() for _ in range(max(1, workers))]
        pool = ActorPool(actors)
        yield from pool.map_unordered(lambda a, t: a.run.remote(*t), tasks)
    finally:
        if started_here:
            ray.shutdown()
