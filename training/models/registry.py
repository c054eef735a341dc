"""The estimators training can build, by name, and the contract each one keeps.

Contract (what :class:`~training.models.base.PoseModel` subclasses implement):

- Input: the batch dict of the instance contract (:mod:`nocsforge_readers.instances`, stacked by
  :func:`training.datasets.collate` and moved to the device). Always: ``points`` (B, N, 3)
  float32 metres in the OpenCV camera frame, ``cls_id`` (B,) int64 1-based, ``handle_visible``
  (B,) bool; during training also the labels ``R`` (B, 3, 3), ``t`` (B, 3) m, ``size`` (B, 3) m
  and ``nocs`` (B, N, 3). On request of the training config's ``data`` block (which is checked
  against the declarations below when it loads):

  ==================  =========================================================  ===================
  key                 shape, dtype, meaning                                      asked by
  ==================  =========================================================  ===================
  ``model_points``    (B, M, 3) float32, the object model's surface, NOCS frame  ``n_model_points: M``
  ``rgb``             (B, 3, C, C) float32 in [0, 1], the square crop            ``with_rgb: true``
  ``mask``            (B, C, C) bool, the instance's mask in the crop            ``with_rgb: true``
  ``choose``          (B, N) int64, flat index ``row * C + col`` in the crop of   ``with_rgb: true``
                      each point's pixel
  ``crop_box``        (B, 4) float32, y1 x1 y2 x2 of the crop in image pixels     ``with_rgb: true``
  ``K``               (B, 3, 3) float32, OpenCV intrinsics of the source         ``with_intrinsics: true``
  ``prior``           (B, P, 3) float32, the category's shape prior, NOCS frame   ``prior: {kind, points: P}``
                      (:mod:`training.priors`; the same rows for one category)
  ``symmetric``       (B,) bool, the model's own symmetric set (training only)   ``symmetric_ids`` set
  ==================  =========================================================  ===================

  (C = ``data.crop_size``.) Bookkeeping (``frame_id``, ``inst_id``) passes through. A model
  ignores what it does not use; ``nocsforge predict`` gives a checkpoint's model the same keys.
- ``forward(batch)`` returns a dict with ``R`` (B, 3, 3) rotation NOCS -> camera, ``t``
  (B, 3) metres and ``size`` (B, 3) metric box extents (metres); optionally ``nocs``
  (B, N, 3), the NOCS coordinates of the input points (``nocsforge predict --pose-source
  nocs`` fits the pose to them with Umeyama). Other keys are the model's own (e.g. the
  residuals its loss reads).
- ``loss(pred, batch) -> (total, {name: part})``: scalar tensors; the parts are logged as
  ``loss_<name>`` (train_log.csv) and ``val_loss_<name>`` (val_log.csv).
- ``encode(batch) -> (B, F)``: per-instance features (``nocsforge gap --checkpoint``
  measures a Frechet distance on them).
- ``Config``: a pydantic model of its hyper-parameters (the ``model.params`` block of a
  training config, validated at load time); the constructor takes an instance of it.
- Declarations (class attributes of :class:`~training.models.base.PoseModel`): ``needs_rgb``,
  ``needs_prior``, ``needs_intrinsics``, ``needs_model_points``, ``symmetric_ids``,
  ``reference``, ``faithful``, ``departures`` (one line each, naming the switch that turns it off
  where there is one); optionally ``sees_depth = False`` for a model that reads no depth points at
  test time (FAP-Net), whose study floor is then the RGB-only trivial predictor
  (:mod:`studies.floor`); ``set_epoch(epoch)`` is called at the start of
  each epoch; ``symmetric(batch)`` gives the (B,) symmetric mask a loss should use.
  ``nocsforge models`` lists them for every entry of :data:`MODELS`.
- The per-category mean size table ``mean_size`` (a buffer, so it is checkpointed) is set
  from the training labels before training (``set_size_prior``).

A new estimator (Query6DoF's learnable category queries, SGPA, ...) gets its own module in
this package, subclasses ``PoseModel`` and is added to :data:`MODELS`.
"""
from __future__ import annotations

from nocsforge_core.categories import NOCS, CategorySet
from training.models.base import PoseModel, building_for
from training.models.baseline import BaselineModel
from training.models.fapnet import FAPNet
from training.models.gsnet import GSNet
from training.models.lanet import LANet
from training.models.query6dof import Query6DoFModel
from training.models.sgpa import SGPAModel

MODELS: dict[str, type[PoseModel]] = {
    "baseline": BaselineModel,
    "query6dof": Query6DoFModel,  # Wang et al., ICCV 2023
    "sgpa": SGPAModel,            # Chen et al., ICCV 2021
    "lanet": LANet,               # LA-Net, Electronics 2024
    "gsnet": GSNet,
    "fapnet": FAPNet,
}


def build_model(name: str, params: dict | None = None, categories: CategorySet | None = None) -> PoseModel:
    """A registered model from its name and its ``Config`` parameters (validated), for the
    category set ``categories`` (None: NOCS's six); a model that knows only the NOCS
    categories is refused for another set, naming those that take any set."""
    if name not in MODELS:
        raise KeyError(f"model.name: unknown model {name!r}; expected one of {sorted(MODELS)}")
    cls = MODELS[name]
    cats = NOCS if categories is None else categories
    if cats != NOCS and not cls.supports_category_sets:
        able = sorted(n for n, c in MODELS.items() if c.supports_category_sets)
        raise ValueError(f"model.name: {name!r} knows only the six NOCS categories (its per-category heads and "
                         f"symmetric ids are NOCS's); category set {cats.name!r} trains with {able}")
    with building_for(cats):
        return cls(cls.Config(**(params or {})))
