"""The one symmetry rule (nocsforge_core.categories.is_symmetric) and its batch form."""
from __future__ import annotations

import numpy as np
import pytest

from nocsforge_core.categories import BY_NAME, SYMMETRY_TABLE, is_symmetric, symmetric_mask

# (category, handle visible, symmetric about NOCS +y)
CASES = [("bottle", True, True), ("bottle", False, True), ("bowl", True, True), ("bowl", False, True),
         ("can", True, True), ("can", False, True), ("camera", True, False), ("camera", False, False),
         ("laptop", True, False), ("laptop", False, False), ("mug", True, False), ("mug", False, True)]


@pytest.mark.parametrize("name, visible, want", CASES)
def test_the_rule(name, visible, want):
    assert is_symmetric(BY_NAME[name].cls_id, visible) is want
    assert is_symmetric(BY_NAME[name].cls_id, int(visible)) is want  # 0/1 as stored in labels


def test_a_distractor_is_not_symmetric_and_handles_default_to_visible():
    assert not is_symmetric(0, False) and not is_symmetric(0)
    assert not is_symmetric(BY_NAME["mug"].cls_id)


def test_the_batch_form_is_the_rule_per_instance():
    ids = np.array([BY_NAME[n].cls_id for n, _, _ in CASES])
    visible = np.array([v for _, v, _ in CASES])
    assert symmetric_mask(ids, visible).tolist() == [w for _, _, w in CASES]
    assert symmetric_mask(ids).tolist() == [is_symmetric(int(c), True) for c in ids]
    assert symmetric_mask(ids, visible.astype(np.int32)).dtype == bool
    assert SYMMETRY_TABLE.shape == (2, 256) and not SYMMETRY_TABLE.flags.writeable
    assert all(SYMMETRY_TABLE[v, c] == is_symmetric(c, bool(v)) for v in (0, 1) for c in range(256))
