"""The project's one home of random seeds: every random stream is derived here from its parts.

A stream's randomness depends only on its parts (the run seed, a split, a frame index, a
stream name, ...), never on the process, the worker or the order of calls, so the same seed
gives the same bytes on any machine and with any number of workers. Python's ``hash`` is never
used (it is salted per process).

- :func:`seed_sequence` / :func:`make_rng`: the derivation, a numpy ``SeedSequence`` of the
  parts (``make_rng(seed, i)`` is exactly ``np.random.default_rng([seed, i])``);
- :func:`torch_seed`: an integer seed of the same derivation for ``torch.manual_seed``;
- :func:`hash_int`: text or bytes to an integer part (sha256), for names and contents.

Two older formulas stay, each named, because caches and generated datasets were made with
them and a new formula would change their bytes: :func:`stable_seed` (sha256 of ``repr`` of
mixed parts) and :func:`torch_seed32` (the sampler's 32-bit epoch seed).
"""
from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

# A str part of seed_sequence enters as the first 4 bytes of its sha256: the frame streams
# ("scene", "harmonize", "depth_sensor") were seeded that way.
_STR_PART_BYTES = 4


def digest(data: str | bytes) -> bytes:
    """sha256 of ``data`` (a str is UTF-8 encoded): the one hash behind every seed."""
    return hashlib.sha256(data.encode() if isinstance(data, str) else bytes(data)).digest()


def hash_int(data: str | bytes, n_bytes: int = 8) -> int:
    """The first ``n_bytes`` of :func:`digest` as a little-endian unsigned integer
    (8 bytes: a 64-bit seed; 16: a 128-bit SeedSequence entropy word)."""
    return int.from_bytes(digest(data)[:n_bytes], "little")


def seed_sequence(*parts: int | str) -> np.random.SeedSequence:
    """The one derivation: a ``SeedSequence`` of ``parts`` in order. Ints (>= 0) enter as they
    are; a str enters as ``hash_int(part, 4)``."""
    words = [hash_int(p, _STR_PART_BYTES) if isinstance(p, str) else int(p) for p in parts]
    return np.random.SeedSequence(words)


def make_rng(*parts: int | str) -> np.random.Generator:
    """A numpy Generator of :func:`seed_sequence` ``(*parts)``; ``make_rng(seed, i)`` draws
    exactly what ``np.random.default_rng([seed, i])`` draws."""
    return np.random.default_rng(seed_sequence(*parts))


def torch_seed(*parts: int | str) -> int:
    """A 63-bit seed for ``torch.manual_seed`` / ``torch.Generator.manual_seed`` from
    :func:`seed_sequence` (the top 63 bits of its first 64-bit word: torch takes int64)."""
    return int(seed_sequence(*parts).generate_state(2, np.uint64)[0] >> np.uint64(1))


def torch_seed32(*parts: int | str) -> int:
    """The first 32-bit word of :func:`seed_sequence`: the seed of the training sampler's
    draws per epoch (kept at 32 bits so an earlier run's sample order replays)."""
    return int(seed_sequence(*parts).generate_state(1)[0])


def stable_seed(*parts: Any) -> int:
    """A 64-bit seed from mixed parts (strings, ints, ids): ``hash_int(repr(parts))``. Kept
    for the instance caches, model points and RANSAC draws made with it (a change of formula
    would change their bytes)."""
    return hash_int(repr(parts))
