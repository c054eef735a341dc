"""The batched torch run's fast paths equal the plain formulas: the in-place deformations give the
same bits, the shared-block path of a shape step equals the separate-array path, the block is
dropped once a step replaces one of its views, and a pipeline run adds no keys of its own."""
import numpy as np
import pytest
import torch

from augment.diagnostics import label_consistency_error, synthetic_sample
from augment.pipeline import DEFAULT_PIPELINE, build_pipeline
from augment.shape import BoxCage, BoxScale, NonLinear, cubic_deform, cubic_deform_, taper_deform, taper_deform_
from augment.torch_ops import BLOCK, cf_block, from_cf, to_batch, to_cf


def _batch(n=18, dtype=torch.float64, seed=0, **keep):
    rng = np.random.default_rng(seed)
    batch = to_batch([synthetic_sample(rng, 1 + i % 6, 48, 96, handle_visible=bool(i % 4 < 2)) for i in range(n)], dtype=dtype)
    return {k: v for k, v in batch.items() if keep.get(k, True)}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_in_place_deformations_give_the_same_bits(dtype):
    g = torch.Generator().manual_seed(0)
    q = torch.rand((7, 3, 50), generator=g, dtype=dtype) - 0.5
    size = 0.3 + torch.rand((7, 3), generator=g, dtype=dtype)
    up, down = 0.8 + 0.4 * torch.rand((2, 7), generator=g, dtype=dtype)
    got = taper_deform_(q.clone(), size, up, down, torch.empty_like(q))
    assert torch.equal(got, taper_deform(q, size, up, down))
    axis = torch.nn.functional.one_hot(torch.tensor([0, 1, 1, 2, 1, 0, 1]), 3).to(dtype) * torch.tensor([1, 1, 1, 1, 0, 1, 1], dtype=dtype)[:, None]
    r_max, r_min = 1.1 + 0.2 * up, 0.7 + 0.2 * down
    got = cubic_deform_(q.clone(), size, r_max, r_min, axis, torch.empty_like(q))
    assert torch.equal(got, cubic_deform(q, size, r_max, r_min, axis))


@pytest.mark.parametrize("step", [BoxScale(p=1.0), BoxScale(p=0.5, flare=True), BoxCage(p=0.6), NonLinear(p=0.5)], ids=repr)
def test_block_path_equals_the_separate_arrays(step):
    batch = _batch()
    params = step.draw_torch(torch.Generator().manual_seed(3), batch)
    cf = to_cf(batch)
    assert cf_block(cf) is not None
    fast = from_cf(step._apply_torch(cf, params))
    plain_cf = to_cf(batch)
    plain_cf.pop(BLOCK)
    assert cf_block(plain_cf) is None
    plain = from_cf(step._apply_torch(plain_cf, params))
    assert set(fast) == set(plain) == set(batch)
    for k in ("points", "nocs", "model_points", "R", "t", "size"):
        torch.testing.assert_close(fast[k], plain[k], atol=1e-13, rtol=0)
    active = params["active"]
    assert 0 < int(active.sum())
    for k in ("points", "nocs", "model_points", "t", "size"):  # rows that did not fire are untouched
        assert torch.equal(fast[k][~active], batch[k][~active]), k
    err = label_consistency_error(fast)
    assert err["size_m"] < 1e-12 and err["unit_diagonal"] < 1e-12 and err["box_centre"] < 1e-12


def test_a_replaced_view_ends_the_block():
    cf = to_cf(_batch(4))
    assert cf_block(cf) is not None
    cf["points"] = cf["points"].clone()
    assert cf_block(cf) is None
    no_nocs = to_cf(_batch(4, nocs=False))
    assert BLOCK not in no_nocs and cf_block(no_nocs) is None
    back = from_cf(no_nocs)
    assert set(back) == set(_batch(4, nocs=False))


@pytest.mark.parametrize("keep_nocs", [True, False])
def test_pipeline_run_adds_no_keys_and_keeps_labels(keep_nocs):
    batch = _batch(24, dtype=torch.float32, nocs=keep_nocs)
    out = build_pipeline([{**e, "p": 1.0} if e["name"] != "jitter" else e for e in DEFAULT_PIPELINE]).apply_torch(
        batch, torch.Generator().manual_seed(5))
    assert set(out) == set(batch)
    for k, v in out.items():
        assert v.shape == batch[k].shape and v.dtype == batch[k].dtype and v.is_contiguous(), k
    err = label_consistency_error(out)
    assert err["size_m"] < 1e-6 and err["unit_diagonal"] < 1e-5 and err["rotation"] < 1e-5


def test_threads_option_gives_the_same_output_and_restores_the_setting():
    batch = _batch(12, dtype=torch.float32)
    pipe = build_pipeline(list(DEFAULT_PIPELINE))
    n = torch.get_num_threads()
    a = pipe.apply_torch(batch, torch.Generator().manual_seed(2))
    b = pipe.apply_torch(batch, torch.Generator().manual_seed(2), threads=1)
    assert torch.get_num_threads() == n
    for k in a:
        assert torch.equal(a[k], b[k]), k
    with pytest.raises(ValueError, match="threads must be >= 1"):
        pipe.apply_torch(batch, torch.Generator(), threads=0)
