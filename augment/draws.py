"""The random draws of the steps' torch paths (uniform, normal and a cheap quantized normal for
the large noise draws), made on the generator's device, and numpy's uniform helper."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch


def rand(generator: torch.Generator, shape: Sequence[int], device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """U(0, 1) drawn on the generator's device (so a CPU generator gives the same parameters for a
    CPU or CUDA batch), then moved to ``device``."""
    x = torch.rand(tuple(shape), generator=generator, device=generator.device, dtype=dtype)
    return x if x.device == torch.device(device) else x.to(device)


def randn(generator: torch.Generator, shape: Sequence[int], device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """N(0, 1), drawn like :func:`rand`."""
    x = torch.randn(tuple(shape), generator=generator, device=generator.device, dtype=dtype)
    return x if x.device == torch.device(device) else x.to(device)


# N(0, 1) by inverse CDF from 16 random bits per value: the 2^16 mid-bin quantiles of N(0, 1),
# rescaled to unit variance (they lack 2e-5 of it), looked up by the bits. torch's randn costs
# ~4 ns a value on CPU (Box-Muller on 32-bit uniforms); one 64-bit draw gives four 16-bit
# indices, and draw plus lookup take half of that; a scale and a clip are applied to the table
# once instead of to every draw. The values lie in +-4.32 (a normal leaves that range once in
# 65,000 draws) on a grid finer than 4e-5 near 0. Hand-written: torch has no cheaper normal sampler.
_NORMAL_TABLES: dict[tuple, torch.Tensor] = {}


def _normal_table(device: torch.device, dtype: torch.dtype, scale: float, clip: float | None) -> torch.Tensor:
    key = (torch.device(device), dtype, float(scale), clip)
    if key not in _NORMAL_TABLES:
        k = torch.arange(32768, dtype=torch.float64)
        upper = torch.special.ndtri(0.5 + (k + 0.5) / 65536.0)
        table = torch.cat([-upper.flip(0), upper])  # exactly antisymmetric: mean 0
        table = (table / table.square().mean().sqrt()).to(dtype).mul_(scale)  # the order of scaling a draw
        _NORMAL_TABLES[key] = (table if clip is None else table.clamp_(-clip, clip)).to(key[0])
    return _NORMAL_TABLES[key]


def randn_quantized(generator: torch.Generator, shape: Sequence[int], device: torch.device, dtype: torch.dtype,
                    scale: float = 1.0, clip: float | None = None) -> torch.Tensor:
    """``N(0, 1) * scale`` clipped to ``[-clip, clip]``, of ``shape``, from 16 bits a value (the
    comment above), drawn like :func:`rand`: for the large noise draws, where the cost of the
    draw matters and the far tail does not."""
    shape = tuple(shape)
    n = math.prod(shape)
    # all 64 bits (but one value): random_() without bounds leaves an int64's sign bit 0 (a biased 4th lane)
    bits = torch.empty(((n + 3) // 4,), dtype=torch.int64, device=generator.device).random_(-2**63, 2**63 - 1, generator=generator)
    idx = bits.view(torch.int16)[:n].to(torch.int32).add_(32768)
    x = _normal_table(generator.device, dtype, scale, clip).index_select(0, idx).view(shape)
    return x if x.device == torch.device(device) else x.to(device)


def uniform_numpy(rng: np.random.Generator, lo: float, hi: float, size=None) -> np.ndarray | float:
    return lo + (hi - lo) * rng.random(size)
