"""Reading the pickles of the field's formats without running code from them.

SPD ``_label.pkl`` files, NOCS ``gts/*/results_*.pkl`` and results pickles hold only numpy
arrays, numpy scalars and plain containers. A plain ``pickle.load`` would also import and call
anything a crafted file names (``os.system``, ...), and datasets and results are things people
download. :func:`loads` admits exactly the globals numpy needs to rebuild arrays, dtypes and
scalars (under their numpy 1 and numpy 2 module names, and the Python 2 names of NOCS-era
files) and fails with :class:`UnsafePickleError` naming the file and the refused global
otherwise. (The standard library's documented way: override ``Unpickler.find_class``.)

The admitted constructors that take a size (``bytearray(n)``, ``ndarray(shape)``, numpy's
``_reconstruct``) are wrapped so that no call may ask for more bytes than the pickle itself holds
(plus a small floor): a genuine pickle carries every byte of its arrays, so a 48-byte file that
asks for a 2 GB buffer is refused before anything is allocated.
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

# Floor of the allocation budget, bytes: room for the empty arrays and small buffers a genuine
# tiny pickle makes, far below anything that could hurt.
_MIN_BUDGET = 1 << 16

_NUMPY_GLOBALS = {
    ("multiarray", "_reconstruct"), ("multiarray", "scalar"), ("numeric", "_frombuffer"),
}
_ALLOWED = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"), ("builtins", "slice"),
    ("builtins", "bytearray"), ("__builtin__", "set"), ("__builtin__", "frozenset"), ("__builtin__", "complex"),
    ("collections", "OrderedDict"), ("copyreg", "_reconstructor"), ("copy_reg", "_reconstructor"),
    ("builtins", "object"), ("__builtin__", "object"), ("_codecs", "encode"),
}
for _prefix in ("numpy.core", "numpy._core"):
    for _mod, _name in _NUMPY_GLOBALS:
        _ALLOWED.add((f"{_prefix}.{_mod}", _name))


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """A pickle that names a global outside the data-only allow list."""


class _DataUnpickler(pickle.Unpickler):
    def __init__(self, file, where: str, budget: int = _MIN_BUDGET, **kw):
        super().__init__(file, **kw)
        self.where = where
        self.budget = max(int(budget), _MIN_BUDGET)

    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED:
            raise UnsafePickleError(f"{self.where}: refused to load: the pickle names {module}.{name}, "
                                    f"not numpy data (only arrays, dtypes, scalars and plain containers "
                                    f"are read)")
        if (module, name) in (("copyreg", "_reconstructor"), ("copy_reg", "_reconstructor")):
            return _reconstructor
        if (module, name) == ("builtins", "bytearray"):
            return self._bytearray
        if (module, name) == ("numpy", "ndarray"):
            return _sized_ndarray(self)
        if name == "_reconstruct":
            real = super().find_class(module, name)
            return lambda subtype, shape, dtype: self._reconstruct(real, subtype, shape, dtype)
        return super().find_class(module, name)

    def check_alloc(self, nbytes: int, what: str) -> None:
        """Refuse a constructor call asking for more than the pickle's own size (bytes)."""
        if nbytes > self.budget:
            raise UnsafePickleError(f"{self.where}: refused to load: the pickle asks {what} for {nbytes} "
                                    f"bytes, more than the {self.budget} bytes it could hold")

    def array_bytes(self, shape, dtype, what: str) -> None:
        """Check the byte size of an array of ``shape`` and ``dtype`` against the budget."""
        dims = (shape,) if isinstance(shape, int) else shape
        if not isinstance(dims, (tuple, list)) or not all(isinstance(d, int) and d >= 0 for d in dims):
            raise UnsafePickleError(f"{self.where}: refused to load: {what} got the shape {shape!r:.80}, "
                                    f"not a tuple of non-negative integers")
        n = np.dtype(dtype).itemsize
        for d in dims:  # Python integers: no overflow on a crafted shape
            n *= d
        self.check_alloc(n, what)

    def _bytearray(self, *args):
        # bytearray(n) allocates n zero bytes; bytearray(b"...") / (str, encoding) copy what is there.
        if args and isinstance(args[0], int):
            self.check_alloc(args[0], "bytearray")
        return bytearray(*args)

    def _reconstruct(self, real, subtype, shape, dtype):
        if getattr(subtype, "_sized_stand_in", False):
            subtype = np.ndarray  # find_class handed out the size-checked stand-in for ndarray
        self.array_bytes(shape, dtype, "numpy's _reconstruct")
        return real(subtype, shape, dtype)


def _sized_ndarray(unpickler: _DataUnpickler) -> type:
    """A stand-in for ``numpy.ndarray`` whose construction checks the requested size first.

    It is a class so that both ``REDUCE`` (a call) and ``NEWOBJ`` (``cls.__new__(cls, ...)``) of a
    crafted pickle go through the check; what it builds is a plain ``numpy.ndarray``.
    """

    class _SizedNdarray:
        _sized_stand_in = True

        def __new__(cls, shape=(), dtype=float, *args, **kw):
            if kw.get("buffer", args[0] if args else None) is None:
                unpickler.array_bytes(shape, dtype, "numpy.ndarray")
            return np.ndarray(shape, dtype, *args, **kw)

    return _SizedNdarray


def _reconstructor(cls, base, state):
    # copyreg._reconstructor would call ``base.__new__(cls)`` for any class: allow it only for
    # the numpy and builtin types the allow list already admits.
    import copyreg

    if not (isinstance(cls, type) and (cls.__module__.startswith("numpy") or cls in (set, frozenset, object))):
        raise UnsafePickleError(f"refused to reconstruct an object of {cls!r}")
    return copyreg._reconstructor(cls, base, state)


_BROKEN = (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, KeyError, TypeError,
           ValueError, OverflowError, MemoryError, RecursionError)


def loads(data: bytes, where: str = "<bytes>"):
    """Unpickle data-only ``data`` (Python 3 or, with latin1 strings, Python 2 pickles)."""
    try:
        try:
            return _DataUnpickler(io.BytesIO(data), where, len(data)).load()
        except UnicodeDecodeError:  # Python 2 pickles (NOCS era) need latin1 for numpy buffers
            return _DataUnpickler(io.BytesIO(data), where, len(data), encoding="latin1").load()
    except UnsafePickleError:
        raise
    except _BROKEN as err:  # a damaged file (the latin1 retry of a damaged one included)
        raise ValueError(f"{where}: not a readable pickle ({type(err).__name__}: {err})") from None


def load(path: str | Path):
    """Unpickle the data-only file at ``path``; errors name the file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot be read ({err.strerror})") from None
    return loads(data, str(path))
