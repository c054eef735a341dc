"""The interface every pose/size estimator implements (:class:`PoseModel`; the contract is
in :mod:`training.models.registry`) and the per-category tables it starts from.

A model is built for one category set (:func:`building_for`, used by
:func:`training.models.registry.build_model`): ``model.categories`` / ``model.n_classes``
size its per-category tables (``mean_size``) and, for models that declare
``supports_category_sets``, its per-category heads; ``model.symmetric(batch)`` reads the set's
symmetry rule. The module-level :data:`N_CLASSES` is the default NOCS set's six.
"""
from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from typing import ClassVar

import numpy as np
import torch
from pydantic import BaseModel
from torch import nn

from augment.step import symmetric_tensor
from nocsforge_core.categories import CATEGORIES, NOCS, CategorySet

N_CLASSES = len(CATEGORIES)  # ids 1..6 of the NOCS set; index 0 of the per-class tables is unused

_BUILDING_FOR: ContextVar[CategorySet] = ContextVar("nocsforge_model_categories", default=NOCS)


@contextmanager
def building_for(categories: CategorySet):
    """Models constructed inside are sized for ``categories`` (``PoseModel.categories``)."""
    token = _BUILDING_FOR.set(categories)
    try:
        yield
    finally:
        _BUILDING_FOR.reset(token)


def default_mean_sizes(categories: CategorySet | None = None) -> torch.Tensor:
    """(n_classes + 1, 3) metres: a cube of the middle of each category's diagonal range
    (``categories``: None is the set being built for, NOCS outside :func:`building_for`).

    Only a fallback: training replaces it with the mean sizes of its training data
    (``PoseModel.set_size_prior``) and the checkpoint stores those.
    """
    cats = _BUILDING_FOR.get() if categories is None else categories
    table = torch.zeros(cats.n_classes + 1, 3)
    table[0] = 0.1
    for c in cats.categories:
        diag = 0.5 * (c.diagonal_range_m[0] + c.diagonal_range_m[1])
        table[c.cls_id] = diag / np.sqrt(3.0)
    return table


def symmetric_mask(cls_id: torch.Tensor, handle_visible: torch.Tensor | None) -> torch.Tensor:
    """(B,) bool: rotation about NOCS y is unobservable (nocsforge_core.categories.is_symmetric)."""
    return symmetric_tensor(cls_id, handle_visible)


class PoseModel(nn.Module):
    """The interface every estimator implements (see :mod:`training.models.registry`).

    Holds the per-category mean size table ``mean_size`` (N_CLASSES + 1, 3) metres as a
    buffer, so it travels in the state dict and so in checkpoints.
    """

    Config: ClassVar[type[BaseModel]]
    # What the model declares (checked against the training config at load time, listed by
    # ``nocsforge models``):
    needs_rgb: ClassVar[bool] = False          # batch["rgb"], ["choose"], ["mask"], ["crop_box"]
    needs_prior: ClassVar[bool] = False        # batch["prior"] (B, P, 3): the category shape prior
    needs_intrinsics: ClassVar[bool] = False   # batch["K"] (B, 3, 3)
    needs_model_points: ClassVar[bool] = False  # batch["model_points"] (B, M, 3)
    # Category ids whose rotation about NOCS y the model treats as unobservable; None keeps
    # the category set's rule (NOCS: bottle, bowl, can; a mug when its handle is hidden).
    symmetric_ids: ClassVar[frozenset[int] | None] = None
    # Whether the model sizes its per-category heads from ``self.n_classes`` (any category set);
    # the others know the six NOCS categories only and are refused for another set.
    supports_category_sets: ClassVar[bool] = False
    reference: ClassVar[str] = ""              # the paper (and public code) it follows
    faithful: ClassVar[str] = "yes"            # "yes" | "partial" (then ``departures`` says where)
    departures: ClassVar[tuple[str, ...]] = ()  # one line per place it departs from the paper/code

    def __init__(self) -> None:
        super().__init__()
        self.categories: CategorySet = _BUILDING_FOR.get()
        self.n_classes = self.categories.n_classes
        self.register_buffer("mean_size", default_mean_sizes(self.categories))
        # the set's symmetry rule as a (2, 256) table on the model's device; not in the state
        # dict (the checkpoint stores the set itself)
        self.register_buffer("symmetry_table", torch.from_numpy(np.array(self.categories.symmetry_table)),
                             persistent=False)
        # The discrete symmetry groups (n_classes + 1, M, 3, 3), padded with the identity; None
        # when every category has only the identity (NOCS): the loss then reads R as it is.
        groups = [self.categories.group(c, True)[1] for c in range(self.n_classes + 1)]
        m = max(len(g) for g in groups)
        padded = None
        if m > 1:
            padded = np.tile(np.eye(3), (self.n_classes + 1, m, 1, 1))
            for c, g in enumerate(groups):
                padded[c, :len(g)] = g
            padded = torch.as_tensor(padded, dtype=torch.float32)
        self.register_buffer("symmetry_groups", padded, persistent=False)  # None: a buffer slot left empty

    def set_size_prior(self, mean_size: torch.Tensor | np.ndarray) -> None:
        """Replace the (n_classes + 1, 3) metre table of category mean sizes."""
        table = torch.as_tensor(np.asarray(mean_size), dtype=torch.float32)
        n = self.n_classes
        if table.shape != (n + 1, 3) or not bool((table[1:] > 0).all()):
            raise ValueError(f"mean_size must be a positive ({n + 1}, 3) table, got {tuple(table.shape)}")
        self.mean_size.copy_(table.to(self.mean_size.device))

    def symmetric(self, batch: dict) -> torch.Tensor:
        """(B,) bool: the instances whose rotation about NOCS y this model treats as
        unobservable: ``cls_id`` in ``symmetric_ids``, or the category set's rule (NOCS:
        :func:`symmetric_mask`, mugs by ``handle_visible``) when that is None."""
        cls_id = batch["cls_id"]
        if self.symmetric_ids is None:
            hv = batch.get("handle_visible")
            visible = (torch.ones_like(cls_id, dtype=torch.bool) if hv is None
                       else hv.to(device=cls_id.device, dtype=torch.bool))
            return self.symmetry_table[visible.long(), cls_id.long()]
        ids = torch.tensor(sorted(self.symmetric_ids), dtype=cls_id.dtype, device=cls_id.device)
        return torch.isin(cls_id, ids)

    def nearest_symmetric_rotation(self, R_pred: torch.Tensor, R_gt: torch.Tensor, cls_id: torch.Tensor,
                                   symmetric: torch.Tensor) -> torch.Tensor:
        """``R_gt S`` (B, 3, 3) with ``S`` the element of each instance's discrete symmetry group
        closest to the prediction (by the y axes for instances ``symmetric`` about y, else by
        ``trace(R_pred^T R_gt S)``): the ground truth a loss should compare with, so that a
        box predicted half a turn off is not penalised (the evaluation's minimum over the
        group). ``R_gt`` unchanged when the set has no discrete group (NOCS)."""
        if self.symmetry_groups is None:
            return R_gt
        G = self.symmetry_groups.to(R_gt.dtype)[cls_id.long()]  # (B, M, 3, 3)
        cand = R_gt[:, None] @ G
        P = R_pred.detach()[:, None]
        score = torch.where(symmetric[:, None], (cand[..., 1] * P[..., 1]).sum(-1), (cand * P).sum((-1, -2)))
        return cand[torch.arange(len(cand), device=cand.device), score.argmax(1)]

    def set_epoch(self, epoch: int) -> None:
        """Told by the training loop at the start of each epoch (0-based); models whose loss
        changes with the epoch (FAP-Net's two phases) override it."""

    def forward(self, batch: dict) -> dict:  # pragma: no cover - interface
        raise NotImplementedError

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # pragma: no cover
        raise NotImplementedError

    def encode(self, batch: dict) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError
