"""How a batched torch run holds its arrays and threads: the channel-first layout of points,
NOCS and model points (one block, pooled on CPU), the way back to (B, N, 3), the per-sample row
update every step uses, and torch's thread setting for a run. The steps (:mod:`augment.shape`,
:mod:`augment.points`, ...) compute on this layout; :mod:`augment.pipeline` runs them in it."""
from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import torch


# The torch paths run channel-first: points, nocs and model_points as (B, 3, N). Broadcasting a
# per-sample (B, 3) or (B, 1) factor over (B, N, 3) runs torch's CPU kernels with an inner loop
# of 3 (measured 4-8x slower than over a contiguous N; a batched 3x3 bmm 18x), so a pipeline
# transposes once in and once out. When a batch has all three, they are views of one (B, 3,
# N + N + M) block (``cf[BLOCK]``), the array the shape steps deform, so a shape step gathers and
# writes back its rows once instead of three arrays and a concatenation. Numpy sample paths run
# the same formulas on the transposed views (3, N).
CF_KEYS = ("points", "nocs", "model_points")
BLOCK = "_channel_first_block"


def _numpy_ok(x: torch.Tensor) -> bool:
    return x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64) and not (x.requires_grad or x.is_conj() or x.is_neg())


def _channel_first(arrays: Sequence[torch.Tensor], pooled: bool = False) -> torch.Tensor:
    """(B, N_i, 3) arrays -> one (B, 3, sum N_i) contiguous array: fresh, or with ``pooled`` (CPU)
    a buffer of :class:`BlockPool`'s pool that no caller holds."""
    x = arrays[0]
    if all(a.dtype == x.dtype and _numpy_ok(a) for a in arrays):
        # numpy's transposing copy is ~3x faster than torch's for an inner dimension of 3
        parts = [a.detach().numpy().transpose(0, 2, 1) for a in arrays]
        shape = (x.shape[0], 3, sum(a.shape[1] for a in arrays))
        out = BLOCKS.take(shape, x.dtype) if pooled else torch.empty(shape, dtype=x.dtype)
        np.concatenate(parts, axis=2, out=out.numpy())
        return out
    return torch.cat([a.transpose(1, 2) for a in arrays], -1).contiguous()


class BlockPool:
    """Reused CPU buffers for the channel-first block of a pipeline run (:func:`to_cf` with
    ``pooled``). The block is the run's own scratch (``from_cf`` copies out of it), and a fresh
    2-3 MB array costs a page fault per 4 KB page whenever the allocator has handed that memory
    back to the system, which it does between batches of a training loop: measured 1.4 ms of a
    4.6 ms run on the development VM. A buffer is taken for a run and given back after it, so
    concurrent runs (threads) never share one; a few per shape and dtype are kept."""

    def __init__(self, per_key: int = 2, keys: int = 4):
        self.per_key, self.keys = per_key, keys
        self._free: dict[tuple, list[torch.Tensor]] = {}
        self._lock = threading.Lock()

    def take(self, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        with self._lock:
            free = self._free.get((tuple(shape), dtype))
            if free:
                return free.pop()
        return torch.empty(shape, dtype=dtype)

    def give_back(self, block: torch.Tensor) -> None:
        key = (tuple(block.shape), block.dtype)
        with self._lock:
            if key not in self._free and len(self._free) >= self.keys:
                self._free.pop(next(iter(self._free)))  # the oldest shape
            free = self._free.setdefault(key, [])
            if len(free) < self.per_key:
                free.append(block)


BLOCKS = BlockPool()


def release_cf(cf: Mapping[str, Any], out: Mapping[str, Any]) -> None:
    """Give a pooled block of ``cf`` (:func:`to_cf` with ``pooled``) back to :data:`BLOCKS` once
    ``out`` (what the run returns) holds no view of it."""
    block = cf.get(BLOCK)
    if block is None or block.device.type != "cpu":
        return
    ptr = block.untyped_storage().data_ptr()
    if not any(isinstance(v, torch.Tensor) and v.device.type == "cpu" and v.untyped_storage().data_ptr() == ptr for v in out.values()):
        BLOCKS.give_back(block)


def to_cf(batch: Mapping[str, Any], pooled: bool = False) -> dict[str, Any]:
    """A channel-first copy of a batch: ``points``, ``nocs``, ``model_points`` become fresh (B, 3, N)
    tensors (never aliasing the input; views of one block when all three are there, see
    :data:`BLOCK`); other keys are shared. ``pooled``: the block comes from :data:`BLOCKS`, and
    the caller hands it back with :func:`release_cf` when the run is done."""
    out = dict(batch)
    keys = [k for k in CF_KEYS if k in batch]
    if len(keys) == 3 and len({batch[k].dtype for k in keys}) == 1 and len({batch[k].device for k in keys}) == 1:
        block = _channel_first([batch[k] for k in keys], pooled)
        start = 0
        for k in keys:
            n = batch[k].shape[1]
            out[k] = block[..., start:start + n]
            start += n
        out[BLOCK] = block
        return out
    for k in keys:
        out[k] = _channel_first([batch[k]])
    return out


def cf_block(cf: Mapping[str, Any]) -> torch.Tensor | None:
    """The block of ``cf`` if ``points``, ``nocs``, ``model_points`` are still its views (a step
    that put a new array in their place ends that), else None."""
    block = cf.get(BLOCK)
    if block is None:
        return None
    start = 0
    for k in CF_KEYS:
        x = cf.get(k)
        if (x is None or x.dtype != block.dtype or x.shape[:2] != block.shape[:2] or x.stride() != block.stride()
                or x.data_ptr() != block.data_ptr() + start * block.element_size()):
            return None
        start += x.shape[-1]
    return block if start == block.shape[-1] else None


def _channel_last(x: torch.Tensor) -> torch.Tensor:
    """(B, 3, N) -> a fresh (B, N, 3) contiguous array."""
    if _numpy_ok(x):
        # three strided numpy copies, one per coordinate: ~2x faster than torch.stack(unbind) and
        # ~4x faster than numpy's or torch's transposing copy for an inner dimension of 3
        src = x.detach().numpy()
        out = np.empty((src.shape[0], src.shape[2], 3), dtype=src.dtype)
        for c in range(3):
            out[..., c] = src[:, c]
        return torch.from_numpy(out)
    return torch.stack(x.unbind(1), -1)  # 2x faster than transpose().contiguous()


def from_cf(cf: Mapping[str, Any]) -> dict[str, Any]:
    """Back to the (B, N, 3) contiguous layout."""
    out = dict(cf)
    out.pop(BLOCK, None)
    for k in CF_KEYS:
        if k in cf:
            out[k] = _channel_last(cf[k])
    return out


def update_rows(cf: Mapping[str, Any], active: torch.Tensor, fn, keys: Iterable[str]) -> dict[str, Any]:
    """Run ``fn(sub, take) -> {key: new value}`` on the samples where ``active`` and write the
    results back. ``sub`` holds ``keys`` of ``cf`` (those present) restricted to those samples
    (a training batch's images are not copied) and ``take(x)`` restricts a per-sample parameter
    the same way. The point arrays (owned by the run, see
    :func:`to_cf`) are updated in place (an out-of-place index_copy would copy the whole
    (B, 3, N) array for a few rows); other keys (the caller's R, t, size) out of place."""
    idx = torch.nonzero(active, as_tuple=False)[:, 0]
    out = dict(cf)
    if idx.numel() == 0:
        return out
    keys = [k for k in keys if k in cf]
    if idx.numel() == active.numel():
        out.update(fn({k: cf[k] for k in keys}, lambda x: x))
        return out

    def take(x):
        return x.index_select(0, idx)

    sub = {k: take(cf[k]) for k in keys}
    for k, v in fn(sub, take).items():
        v = v if v.dtype == cf[k].dtype else v.to(cf[k].dtype)
        out[k] = cf[k].index_copy_(0, idx, v) if k in CF_KEYS else cf[k].index_copy(0, idx, v)
    return out


_THREADS_LOCK = threading.Lock()
_THREADS_HELD = {"depth": 0, "saved": 0}


@contextlib.contextmanager
def torch_threads(n: int | None):
    """torch's CPU thread count set to ``n`` for the block and restored after (None: left as is).
    The setting is process-wide: concurrent blocks nest (the first sets it, the last restores
    it), and other threads' torch calls meanwhile run with ``n`` threads too."""
    if n is None:
        yield
        return
    with _THREADS_LOCK:
        if _THREADS_HELD["depth"] == 0:
            _THREADS_HELD["saved"] = torch.get_num_threads()
            if n != _THREADS_HELD["saved"]:
                torch.set_num_threads(n)
        _THREADS_HELD["depth"] += 1
    try:
        yield
    finally:
        with _THREADS_LOCK:
            _THREADS_HELD["depth"] -= 1
            if _THREADS_HELD["depth"] == 0 and torch.get_num_threads() != _THREADS_HELD["saved"]:
                torch.set_num_threads(_THREADS_HELD["saved"])
