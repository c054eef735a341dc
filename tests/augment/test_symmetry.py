"""The torch and per-sample forms of the symmetry rule follow nocsforge_core.categories.is_symmetric;
a ``symmetric`` key (a model's own set) overrides it."""
from __future__ import annotations

import torch

from augment.step import symmetric_mask_numpy, symmetric_mask_torch, symmetric_tensor
from nocsforge_core.categories import is_symmetric


def _all_cases():
    ids = torch.arange(7).repeat(2)
    visible = torch.tensor([True] * 7 + [False] * 7)
    return ids, visible, [is_symmetric(int(c), bool(v)) for c, v in zip(ids, visible)]


def test_the_torch_form_is_the_rule():
    ids, visible, want = _all_cases()
    assert symmetric_tensor(ids, visible).tolist() == want
    assert symmetric_tensor(ids).tolist() == [is_symmetric(int(c)) for c in ids]
    assert symmetric_tensor(ids.reshape(2, 7), visible.reshape(2, 7)).reshape(-1).tolist() == want
    assert symmetric_mask_torch({"cls_id": ids, "handle_visible": visible}).tolist() == want
    assert symmetric_mask_torch({"cls_id": ids}).tolist() == [is_symmetric(int(c)) for c in ids]


def test_the_sample_form_is_the_rule():
    ids, visible, want = _all_cases()
    got = [symmetric_mask_numpy({"cls_id": int(c), "handle_visible": bool(v)}) for c, v in zip(ids, visible)]
    assert got == want
    assert symmetric_mask_numpy({"cls_id": 6}) is False  # a mug's handle defaults to visible


def test_a_symmetric_key_overrides_the_rule():
    ids = torch.tensor([1, 6, 3])
    own = torch.tensor([0, 1, 1], dtype=torch.uint8)
    assert symmetric_mask_torch({"cls_id": ids, "symmetric": own}).tolist() == [False, True, True]
    assert symmetric_mask_numpy({"cls_id": 1, "symmetric": False}) is False
