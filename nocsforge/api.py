"""The Python face of nocsforge: the few calls a notebook needs, each a thin wrapper over the
package that does the work (BlenderProc's ``api`` style). Nothing here holds logic of its own.

- :func:`generate`: a CAMERA25-style dataset from a scene (:func:`datagen.generate.generate`).
- :func:`read_dataset`: the frames of one split of a nocsforge / CAMERA25 / REAL275 folder
  (:func:`nocsforge_readers.open_dataset`); ``index.read(i)`` decodes a frame.
- :func:`train`: a training run from a config file (:func:`training.loop.train`).
- :func:`evaluate`: the NOCS metric of a folder of NOCS-format results (:mod:`training.evaluate`).

The package face also re-exports, from their owners, :func:`datagen.config.load_scene` (a scene
YAML as a validated :class:`~datagen.config.SceneConfig`) and :class:`augment.pipeline.Pipeline` /
:func:`~augment.pipeline.build_pipeline` (an augment block validated into steps, applied to numpy
samples or batched torch tensors).
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from datagen.config import SceneConfig, load_scene
from nocsforge_readers import DatasetIndex, open_dataset

# Pipeline and build_pipeline are re-exported by the package face straight from augment.pipeline
# (which imports torch): a user who only generates or reads never pays for it.
__all__ = ["generate", "read_dataset", "evaluate", "train"]


def generate(scene: str | Path | SceneConfig | None = None, out: str | Path = "out/demo", frames: int = 100,
             seed: int = 0, workers: int = 1, **options):
    """Make (or complete) the dataset ``out`` from ``scene`` (a YAML path, a loaded
    :class:`SceneConfig`, or None for the built-in default scene). ``options`` are those of
    :func:`datagen.generate.generate` (``val_frames``, ``layout``, ``float_maps``, ``progress``,
    ``preview``, ``cache_dir``, ...). Returns the run's :class:`datagen.generate.RunSummary`."""
    from datagen.generate import generate as _generate

    cfg = scene if isinstance(scene, SceneConfig) else load_scene(scene)
    return _generate(cfg, Path(out), frames=frames, seed=seed, workers=workers, **options)


def read_dataset(root: str | Path, split: str = "train", layout: str = "auto", **options) -> DatasetIndex:
    """The frames of ``split`` under ``root``; ``layout``: auto | nocsforge | camera25 | real275 | bop.
    ``options``: ``depth``, ``cache_dir``, ``max_frames`` of :func:`nocsforge_readers.open_dataset`.
    ``len(index)`` frames; ``index.read(i)`` -> a :class:`nocsforge_readers.FrameRecord`
    (images, and per instance the pose in the OpenCV camera frame, metres)."""
    return open_dataset(root, layout, split, **options)


def train(config: str | Path, recipe: str | None = None, **overrides) -> dict:
    """Train as the YAML ``config`` says (``recipe``: which of a model file's recipes);
    ``overrides`` replace top-level config keys (e.g. ``out_dir``). Returns the run's summary."""
    from training.config import load_config
    from training.loop import train as _train

    cfg = load_config(config, recipe)
    if overrides:
        cfg = cfg.model_copy(update=overrides)
    return _train(cfg)


def evaluate(results: str | Path | Sequence[str | Path], out: str | Path | None = None,
             iou: str | Sequence[str] | None = None, categories=None) -> dict:
    """The NOCS metric (mAP at the 3D IoU and rotation / translation thresholds) of a results
    folder or pickle files; writes ``metrics.json``, ``metrics.md`` and ``ap_curves.png`` to
    ``out`` (default: ``<results>/evaluation``) and returns the metrics. ``categories``: the
    category set of the class ids (a name, a YAML file or a set; default: the results folder's
    ``categories.yaml``, else NOCS's six)."""
    from training.evaluate import DEFAULT_IOU_METHODS, evaluate as _evaluate, load_results, results_category_set

    paths = [results] if isinstance(results, (str, Path)) else list(results)
    first = Path(paths[0])
    out = Path(out) if out is not None else (first if first.is_dir() else first.parent) / "evaluation"
    cats = results_category_set(paths, categories)
    return _evaluate(load_results(paths, cats), out, DEFAULT_IOU_METHODS if iou is None else iou)
