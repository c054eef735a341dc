"""Hostile but small inputs to the core loaders: refused quickly, with bounded memory."""
from __future__ import annotations

import pickle
import resource
from collections import OrderedDict

import numpy as np
import pytest

from nocsforge_core import safe_pickle

_HUGE = b"J\xff\xff\xff\x3f"  # BININT 2**30 - 1

# (name, pickle bytes, what the refusal names)
_SIZE_BOMBS = [
    ("bytearray(n)", b"\x80\x04cbuiltins\nbytearray\n" + _HUGE + b"\x85R.", "bytearray"),
    ("ndarray(shape)", b"\x80\x04cnumpy\nndarray\n" + _HUGE + b"\x85R.", "numpy.ndarray"),
    ("ndarray NEWOBJ", b"\x80\x04cnumpy\nndarray\n" + _HUGE + b"\x85\x85\x81.", "numpy.ndarray"),
    ("_reconstruct shape", b"\x80\x04cnumpy._core.multiarray\n_reconstruct\ncnumpy\nndarray\n" + _HUGE
     + b"\x85C\x01b\x87R.", "_reconstruct"),
    ("_reconstruct numpy1", b"\x80\x04cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n" + _HUGE
     + b"\x85C\x01b\x87R.", "_reconstruct"),
]


@pytest.mark.parametrize("name,data,names", _SIZE_BOMBS, ids=[c[0] for c in _SIZE_BOMBS])
def test_size_taking_constructors_are_bounded(name, data, names):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(safe_pickle.UnsafePickleError) as err:
        safe_pickle.loads(data, "bomb.pkl")
    msg = str(err.value)
    assert msg.startswith("bomb.pkl: refused to load") and names in msg and "\n" not in msg
    # ru_maxrss is in KiB on Linux: nothing near the gigabyte asked for was touched
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 64 * 1024


_GENUINE = [
    {"a": np.arange(70000, dtype=np.float64).reshape(700, 100), "b": np.zeros((0, 3), np.uint8)},
    [np.array(["x", "yz"]), np.array([1, "a", None], dtype=object), np.float32(2.5), np.int64(3)],
    (bytearray(b"abc"), bytearray(100000), set([1, 2]), frozenset("ab"), OrderedDict(a=1), 1 + 2j, slice(1, 5)),
    np.ones((4, 4), dtype=[("x", "<f4"), ("y", "<i2")]),
]


@pytest.mark.parametrize("proto", [3, 4, 5])
@pytest.mark.parametrize("i", range(len(_GENUINE)))
def test_genuine_pickles_still_load(i, proto):
    obj = _GENUINE[i]
    back = safe_pickle.loads(pickle.dumps(obj, protocol=proto), "ok.pkl")
    assert _same(back, obj)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes() \
            if a.dtype != object else list(a) == list(b)
    if isinstance(a, dict):
        return type(a) is type(b) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b
