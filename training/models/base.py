"""The interface every pose/size estimator implements (:class:`PoseModel`; the contract is
in :mod:`training.models.registry`) and the per-category tables it starts from."""
from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from pydantic import BaseModel
from torch import nn

from augment.step import symmetric_tensor
from nocsforge_core.categories import CATEGORIES

N_CLASSES = len(CATEGORIES)  # ids 1..6; index 0 of the per-class tables is unused


def default_mean_sizes() -> torch.Tensor:
    """(N_CLASSES + 1, 3) metres: a cube of the middle of each category's diagonal range.

    Only a fallback: training replaces it with the mean sizes of its training data
    (``PoseModel.set_size_prior``) and the checkpoint stores those.
    """
    table = torch.zeros(N_CLASSES + 1, 3)
    table[0] = 0.1
    for c in CATEGORIES:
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
    # the nocsforge_core.categories rule (bottle, bowl, can; a mug when its handle is hidden).
    symmetric_ids: ClassVar[frozenset[int] | None] = None
    reference: ClassVar[str] = ""              # the paper (and public code) it follows
    faithful: ClassVar[str] = "yes"            # "yes" | "partial" (then ``departures`` says where)
    departures: ClassVar[tuple[str, ...]] = ()  # one line per place it departs from the paper/code

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean_size", default_mean_sizes())

    def set_size_prior(self, mean_size: torch.Tensor | np.ndarray) -> None:
        """Replace the (N_CLASSES + 1, 3) metre table of category mean sizes."""
        table = torch.as_tensor(np.asarray(mean_size), dtype=torch.float32)
        if table.shape != (N_CLASSES + 1, 3) or not bool((table[1:] > 0).all()):
            raise ValueError(f"mean_size must be a positive ({N_CLASSES + 1}, 3) table, got {tuple(table.shape)}")
        self.mean_size.copy_(table.to(self.mean_size.device))

    def symmetric(self, batch: dict) -> torch.Tensor:
        """(B,) bool: the instances whose rotation about NOCS y this model treats as
        unobservable: ``cls_id`` in ``symmetric_ids``, or the nocsforge_core.categories rule
        (:func:`symmetric_mask`, mugs by ``handle_visible``) when that is None."""
        cls_id = batch["cls_id"]
        if self.symmetric_ids is None:
            return symmetric_mask(cls_id, batch.get("handle_visible"))
        ids = torch.tensor(sorted(self.symmetric_ids), dtype=cls_id.dtype, device=cls_id.device)
        return torch.isin(cls_id, ids)

    def set_epoch(self, epoch: int) -> None:
        """Told by the training loop at the start of each epoch (0-based); models whose loss
        changes with the epoch (FAP-Net's two phases) override it."""

    def forward(self, batch: dict) -> dict:  # pragma: no cover - interface
        raise NotImplementedError

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # pragma: no cover
        raise NotImplementedError

    def encode(self, batch: dict) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError
