"""Content-keyed on-disk caches: an npz / JSON store and a manifest of stamped records.

Keys and atomic writes are :mod:`nocsforge_core.files` (``content_key``, ``atomic_write_bytes``).
A key is the sha256 of everything a cached result depends on (the bytes of the source files
and the settings that change the result), so an entry never goes stale: an edited file or a
changed setting gives a new key, and an old entry is simply never asked for again. Writes go
to a temporary file in the destination folder and are moved into place with ``os.replace``
(atomic on POSIX), so a crash or two workers writing the same key never leave a half-written
entry behind; a reader sees the old state or the whole new file.
"""
from __future__ import annotations

import io
import json
import logging
import os
import types
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from nocsforge_core.files import atomic_write_bytes, content_key

log = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    """The asset cache shared by every run of this user: ``$XDG_CACHE_HOME/nocsforge``, else
    ``~/.cache/nocsforge`` (entries are keyed by content and code, so sharing is safe)."""
    base = os.environ.get("XDG_CACHE_HOME") or ""
    root = Path(base).expanduser() if base.strip() and Path(base).expanduser().is_absolute() else Path.home() / ".cache"
    return root / "nocsforge"


def code_digest(*modules: types.ModuleType) -> str:
    """Digest of the source of ``modules`` (every ``.py`` file of a package): part of the keys
    of cached results that code computes, so editing the code never serves stale entries."""
    files: list[Path] = []
    for m in modules:
        path = Path(m.__file__).resolve()
        files += sorted(path.parent.rglob("*.py")) if path.name == "__init__.py" else [path]
    return content_key(*[f.read_bytes() for f in files])


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of an uncompressed ``.npz`` holding ``arrays`` (no pickled objects)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def atomic_save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> None:
    """Save ``arrays`` as an ``.npz`` at ``path`` atomically."""
    atomic_write_bytes(path, npz_bytes(arrays))


class CacheWriteError(OSError):
    """An asset cache entry could not be written (a full or read-only disk). It ends the run
    with one line naming the entry: counted as a skip, every later frame needing an entry
    would be skipped too, and the manifest would call the run complete."""


def _write_entry(path: Path, data: bytes) -> None:
    try:
        atomic_write_bytes(path, data)
    except OSError as err:
        raise CacheWriteError(err.errno, f"cannot write the asset cache: {err.strerror or err}", str(path)) from None


class DiskCache:
    """A folder of content-keyed entries: ``<root>/<namespace>/<key[:2]>/<key><suffix>``.

    ``hits`` / ``misses`` count lookups, so callers (and tests) can see where a result came
    from. A corrupt entry (truncated, unreadable) counts as a miss and is logged; the caller
    recomputes and overwrites it.
    """

    def __init__(self, root: str | os.PathLike, namespace: str):
        self.root = Path(root) / namespace
        self.root.mkdir(parents=True, exist_ok=True)
        self.hits = 0
        self.misses = 0

    def path(self, key: str, suffix: str = ".npz") -> Path:
        if len(key) < 8 or not all(c in "0123456789abcdef" for c in key):
            raise ValueError(f"cache key must be a hex digest, got {key!r}")
        return self.root / key[:2] / f"{key}{suffix}"

    def load_npz(self, key: str) -> dict[str, np.ndarray] | None:
        """The arrays stored under ``key``, or None on a miss."""
        p = self.path(key, ".npz")
        if not p.is_file():
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            log.warning("cache entry %s is unreadable (%s); recomputing it", p, e)
            self.misses += 1
            return None
        self.hits += 1
        return arrays

    def save_npz(self, key: str, arrays: Mapping[str, np.ndarray]) -> Path:
        p = self.path(key, ".npz")
        _write_entry(p, npz_bytes(arrays))
        return p

    def load_json(self, key: str, suffix: str = ".json") -> Any | None:
        """The JSON value stored under ``key`` + ``suffix``, or None (not counted as a miss:
        JSON entries are side records, e.g. skip verdicts, looked up before the main entry)."""
        p = self.path(key, suffix)
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError) as e:
            log.warning("cache entry %s is unreadable (%s); ignoring it", p, e)
            return None

    def save_json(self, key: str, value: Any, suffix: str = ".json") -> Path:
        p = self.path(key, suffix)
        _write_entry(p, json.dumps(value, sort_keys=True, indent=1).encode())
        return p

    def keys(self) -> Iterable[str]:
        """Keys of the stored npz entries (for inspection and tests)."""
        return sorted(p.stem for p in self.root.glob("*/*.npz"))


class StampedManifest:
    """A JSON file of ``key -> record`` whose records hold while their files are unchanged.

    Used for verdicts that are costly to find and cheap to reuse (which files a validation
    found unusable): each record carries the :func:`nocsforge_core.files.file_stamp` of its files,
    and a record whose files changed since is ignored. Updates are read-modify-write with an
    atomic replace; two concurrent writers may lose one another's update, which only costs a
    re-check later.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def read(self) -> dict:
        if not self.path.is_file():
            return {}
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError) as e:
            log.warning("manifest %s is unreadable (%s); ignoring it", self.path, e)
            return {}
        return data if isinstance(data, dict) else {}

    @staticmethod
    def valid(records: dict, key: str, stamp: list[int]) -> dict | None:
        """The record of ``key`` if it was written for files with this ``stamp``."""
        rec = records.get(key)
        return rec if isinstance(rec, dict) and rec.get("stamp") == stamp else None

    def update(self, changes: Mapping[str, dict | None]) -> None:
        """Set (record with a "stamp") or remove (None) entries, then write atomically."""
        records = self.read()
        for key, rec in changes.items():
            if rec is None:
                records.pop(key, None)
            else:
                records[key] = rec
        atomic_write_bytes(self.path, json.dumps(records, sort_keys=True, indent=1).encode())
