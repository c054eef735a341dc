"""Reading the pickles of the field's formats without running code from them.

SPD ``_label.pkl`` files, NOCS ``gts/*/results_*.pkl`` and results pickles hold only numpy
arrays, numpy scalars and plain containers. A plain ``pickle.load`` would also import and call
anything a crafted file names (``os.system``, ...), and datasets and results are things people
download. :func:`loads` admits exactly the globals numpy needs to rebuild arrays, dtypes and
scalars (under their numpy 1 and numpy 2 module names, and the Python 2 names of NOCS-era
files) and fails with :class:`UnsafePickleError` naming the file and the refused global
otherwise. (The standard library's documented way: override ``Unpickler.find_class``.)
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path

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
    def __init__(self, file, where: str, **kw):
        super().__init__(file, **kw)
        self.where = where

    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED:
            raise UnsafePickleError(f"{self.where}: refused to load: the pickle names {module}.{name}, "
                                    f"not numpy data (only arrays, dtypes, scalars and plain containers "
                                    f"are read)")
        if (module, name) in (("copyreg", "_reconstructor"), ("copy_reg", "_reconstructor")):
            return _reconstructor
        return super().find_class(module, name)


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
            return _DataUnpickler(io.BytesIO(data), where).load()
        except UnicodeDecodeError:  # Python 2 pickles (NOCS era) need latin1 for numpy buffers
            return _DataUnpickler(io.BytesIO(data), where, encoding="latin1").load()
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
