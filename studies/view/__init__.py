"""The dataset browser, ``nocsforge view DATASET [--compare B] --out DIR``: one HTML page that
opens offline (``DIR/index.html``, its PNGs in ``DIR/figures/``, nothing fetched) showing what
is in a dataset and what went wrong, for every layout :func:`nocsforge_readers.open_dataset`
reads (nocsforge, CAMERA25, REAL275, and any layout registered later).

Sections: a summary per dataset; the run's manifest (scene, seed, assets, skips) for a
nocsforge dataset; the skips by reason with the frames; per-category histograms of distance,
viewing elevation, in-plane rotation, visible fraction, metric size, mask pixels, objects per
frame and mug handle visibility (:mod:`~studies.view.plots`; the measures in
:mod:`~studies.view.collect`); with ``--compare``, the plots of ``nocsforge gap`` between the
first two (written in full to ``DIR/gap/``); then a grid of frame thumbnails, filterable by
category, split, skips and occlusion, each opening to its colour, NOCS map, depth and masks
with the projected 3D boxes and axes (:mod:`~studies.view.pictures`), linking the asset cards
of ``nocsforge assets`` (``--assets``) of its models. Datasets are named by their folders.

Why a ``view`` command rather than ``inspect --html``: ``inspect`` validates a dataset nocsforge
wrote (its manifest, every pixel's NOCS) and lives below training and studies; the browser reads
any layout, real data included, and draws with the studies' plots, so it is a study-level
command of its own (``inspect`` points to it).
"""
from studies.view.collect import DatasetView, FrameView, collect, measure_instances
from studies.view.command import add_arguments, run, view
from studies.view.page import build_page, write_page

__all__ = ["DatasetView", "FrameView", "collect", "measure_instances", "add_arguments", "run", "view", "build_page",
           "write_page"]
