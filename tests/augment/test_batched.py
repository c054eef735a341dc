"""The batched torch run's fast paths equal the plain formulas: the in-place deformations give the
same bits, the shared-block path of a shape step equals the separate-array path, the block is
dropped once a step replaces one of its views, a pipeline run adds no keys of its own, its pooled
block never leaks into an output, the thread setting is restored however calls overlap, and the
quantized normal of the point jitter has the moments and the range it states."""
import threading

import numpy as np
import pytest
import torch

from augment.diagnostics import label_consistency_error, synthetic_sample
from augment.pipeline import DEFAULT_PIPELINE, build_pipeline
from augment.shape import BoxCage, BoxScale, NonLinear, cubic_deform, cubic_deform_, taper_deform, taper_deform_
from augment.draws import _normal_table, randn_quantized
from augment.layout import BLOCK, BlockPool, BLOCKS, cf_block, from_cf, to_cf, torch_threads
from augment.step import to_batch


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
    got = taper_deform_(q.clone(), size, up, down)
    assert torch.equal(got, taper_deform(q, size, up, down))
    axis = torch.nn.functional.one_hot(torch.tensor([0, 1, 1, 2, 1, 0, 1]), 3).to(dtype) * torch.tensor([1, 1, 1, 1, 0, 1, 1], dtype=dtype)[:, None]
    r_max, r_min = 1.1 + 0.2 * up, 0.7 + 0.2 * down
    got = cubic_deform_(q.clone(), size, r_max, r_min, axis)
    assert torch.equal(got, cubic_deform(q, size, r_max, r_min, axis))
    xy = axis * torch.tensor([1.0, 1.0, 0.0], dtype=dtype)  # no z axis: only rows x, y are computed
    got = cubic_deform_(q.clone(), size, r_max, r_min, xy, slice(0, 2))
    assert torch.equal(got, cubic_deform(q, size, r_max, r_min, xy))
    assert NonLinear()._channels == slice(0, 2) and NonLinear(axes={"can": "z"})._channels == slice(2, 3)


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
    b = pipe.apply_torch(batch, torch.Generator().manual_seed(2), threads=None)
    c = pipe.apply_torch(batch, torch.Generator().manual_seed(2), threads=2)
    assert torch.get_num_threads() == n
    for k in a:
        assert torch.equal(a[k], b[k]) and torch.equal(a[k], c[k]), k
    with pytest.raises(ValueError, match="threads must be >= 1"):
        pipe.apply_torch(batch, torch.Generator(), threads=0)
    with pytest.raises(ValueError, match="threads must be >= 1"):
        pipe.apply_torch(batch, torch.Generator(), threads="two")


def test_pooled_block_is_reused_and_never_aliases_an_output():
    batch = _batch(10, dtype=torch.float32)
    pipe = build_pipeline([{**e, "p": 1.0} if "p" in e else e for e in DEFAULT_PIPELINE])
    first = pipe.apply_torch(batch, torch.Generator().manual_seed(3))
    kept = {k: v.clone() for k, v in first.items()}
    key = ((10, 3, 48 + 48 + 96), torch.float32)
    pooled = BLOCKS._free.get(key, [])
    assert pooled, "the run's block went back to the pool"
    ptr = pooled[-1].data_ptr()
    second = pipe.apply_torch(batch, torch.Generator().manual_seed(4))  # reuses that buffer
    assert BLOCKS._free[key][-1].data_ptr() == ptr
    for k, v in first.items():  # the second run wrote into the pooled buffer, not into these
        assert torch.equal(v, kept[k]), k
        assert v.data_ptr() != ptr and second[k].data_ptr() != ptr, k
    assert not torch.equal(first["points"], second["points"])


def test_torch_threads_restores_the_setting_when_calls_overlap():
    before = torch.get_num_threads()
    inside, release = threading.Event(), threading.Event()
    seen = []

    def worker():
        with torch_threads(1):
            inside.set()
            release.wait(10)

    th = threading.Thread(target=worker)
    th.start()
    inside.wait(10)
    with torch_threads(1):  # enters while the worker holds the setting, leaves first
        seen.append(torch.get_num_threads())
    seen.append(torch.get_num_threads())  # the worker still holds it
    release.set()
    th.join(10)
    assert seen == [1, 1] and torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before


def test_quantized_normal_moments_range_and_seed():
    base = _normal_table(torch.device("cpu"), torch.float64, 1.0, None)
    assert base.numel() == 65536 and torch.equal(base, -base.flip(0))  # antisymmetric: mean exactly 0
    assert abs(float(base.square().mean()) - 1.0) < 1e-12 and 4.3 < float(base.max()) < 4.35
    g = torch.Generator().manual_seed(0)
    x = randn_quantized(g, (1000, 1001), torch.device("cpu"), torch.float64)  # n not a multiple of 4
    assert x.shape == (1000, 1001)
    assert abs(float(x.mean())) < 3e-3 and abs(float(x.std()) - 1.0) < 3e-3
    frac = float((x.abs() < 1.0).double().mean())
    assert abs(frac - 0.682689) < 3e-3  # the normal's mass within one sigma
    y = randn_quantized(torch.Generator().manual_seed(0), (1000, 1001), torch.device("cpu"), torch.float64, 0.001, 0.0015)
    assert torch.equal(y, (x * 0.001).clamp(-0.0015, 0.0015))  # scale and clip on the table = on the draw
    assert torch.equal(x, randn_quantized(torch.Generator().manual_seed(0), (1000, 1001), torch.device("cpu"), torch.float64))


def test_block_pool_keeps_a_few_buffers_per_shape_and_drops_the_oldest_shape():
    pool = BlockPool(per_key=2, keys=2)
    a, b, c = (pool.take((2, 3, 5), torch.float32) for _ in range(3))
    assert len({x.data_ptr() for x in (a, b, c)}) == 3  # nothing free yet: three fresh buffers
    for x in (a, b, c):
        pool.give_back(x)
    assert len(pool._free[((2, 3, 5), torch.float32)]) == 2  # per_key
    assert pool.take((2, 3, 5), torch.float32).data_ptr() in {a.data_ptr(), b.data_ptr()}
    pool.give_back(torch.empty((1, 3, 5), dtype=torch.float64))
    pool.give_back(torch.empty((4, 3, 5)))  # a third shape: the oldest one goes
    assert set(pool._free) == {((1, 3, 5), torch.float64), ((4, 3, 5), torch.float32)}
