"""File and identity helpers shared by every package: atomic writes, content keys, JSON (seeds:
:mod:`nocsforge_core.seeds`).

Atomic writes go to a temporary file in the destination folder and are moved into place with
``os.replace`` (atomic on POSIX), so a crash or two workers writing the same path never leave a
half-written file behind; a reader sees the old state or the whole new file. Temporary names
follow one distinctive pattern (:data:`TMP_PREFIX` ... :data:`TMP_SUFFIX`), so only files that
nocsforge itself made are ever cleaned up.

A content key is the sha256 of everything a cached result depends on, so a cache entry never
goes stale: an edited file or a changed setting gives a new key.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

_CHUNK = 1 << 20
TMP_PREFIX = ".nocsforge-"  # temporary files: .nocsforge-<name>.<random>.tmp
TMP_SUFFIX = ".tmp"


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None], *, fsync: bool = True) -> None:
    """Write ``path`` by calling ``write(f)`` on a temporary file in its folder, then rename.

    The file gets the mode the process umask gives (``mkstemp`` would leave 0600, unreadable
    to other users and cluster nodes of a shared file system)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _umask() -> int:
    # os.umask can only be read by setting it; set it back at once.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(directory: bool = False) -> int:
    """The mode the umask gives a new file (or folder): what ``open`` / ``mkdir`` would give."""
    return (0o777 if directory else 0o666) & ~_umask()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary name, fsync, rename)."""
    atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def is_own_tmp(name: str) -> bool:
    """Whether a file name is one of nocsforge's temporary files (safe to remove when stale)."""
    return name.startswith(TMP_PREFIX) and name.endswith(TMP_SUFFIX)


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def content_key(*parts: Any) -> str:
    """Hex sha256 over ``parts`` (bytes, str, numbers, or JSON-able mappings / lists).

    Each part is serialised canonically (JSON with sorted keys; bytes as they are) and
    length-prefixed, so ``("ab", "c")`` and ``("a", "bc")`` give different keys.
    """
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, (bytes, bytearray, memoryview)):
            blob = bytes(part)
        else:
            blob = json.dumps(part, sort_keys=True, separators=(",", ":"), default=str).encode()
        h.update(len(blob).to_bytes(8, "little"))
        h.update(blob)
    return h.hexdigest()


# The lock file of an output folder (hidden: not part of the dataset, removed when the run ends).
LOCK_NAME = ".nocsforge.lock"


class OutputLock:
    """A run's lock on its output folder (:func:`lock_output`); :meth:`release` on any exit."""

    def __init__(self, fd: int, path: Path, shared: bool):
        self.fd, self.path, self.shared = fd, path, shared

    def release(self) -> None:
        """Unlock; the last holder removes the lock file (a shared holder is the last when it
        can take the lock exclusively)."""
        import fcntl

        if self.fd < 0:
            return
        try:
            if self.shared:
                fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            self.path.unlink(missing_ok=True)  # before the unlock: a waiting run re-opens the path
        except BlockingIOError:
            pass  # other shards still hold it: the last one removes it
        finally:
            os.close(self.fd)
            self.fd = -1


def _lock_holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    return os.read(fd, 512).decode("utf-8", "replace").strip()


def lock_output(folder: str | os.PathLike, *, shared: bool = False, log: Callable[[str], None] = print) -> OutputLock:
    """Lock the existing ``folder`` for one run: exclusively, or ``shared`` by the shards of
    one run (which write into one folder by design; a whole run then waits for none of them).
    ValueError naming the folder and the holder when another run holds it. The kernel drops
    the lock of a process that dies (``flock``), so a lock file still naming a holder when the
    lock is free was left by a killed run: that is reported (``log``) and taken over."""
    import fcntl
    import socket

    path = Path(folder) / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _lock_holder(fd) or "shards of one run"
            os.close(fd)
            raise ValueError(f"{folder}: another nocsforge run ({holder}) is writing into this folder; wait "
                             f"for it to end or choose another --out") from None
        try:  # the previous holder may have removed the file between our open and flock
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    left = _lock_holder(fd)
    if left:
        log(f"warning: {path}: left by a run that ended without releasing it ({left}); taken over")
        os.ftruncate(fd, 0)
    if not shared:
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
    return OutputLock(fd, path, shared)


@contextmanager
def locked_output(folder: str | os.PathLike, *, log: Callable[[str], None] = print):
    """``folder`` (made when missing) locked exclusively for the body (:func:`lock_output`):
    the one writer of a command's output folder (``assets --out``, ``fit --out``). A folder
    this made is removed again when the body left it empty (a refused or failed command)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out {folder}: exists and is not a folder")
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    try:
        lock = lock_output(folder, log=log)
    except ValueError:
        if created:
            folder.rmdir()
        raise
    try:
        yield folder
    finally:
        lock.release()
        if created and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


@contextmanager
def folder_mutex(folder: str | os.PathLike):
    """Hold an exclusive ``flock`` on the folder itself for a short critical section (blocking):
    the shards of one run share the output lock, so what one checks and writes first (the
    manifest naming the run's settings) must not interleave with another's. No file is made."""
    import fcntl

    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the lock


def refuse_foreign_outputs(out: str | os.PathLike, names: list[str], marker: str, marker_keys: dict[str, Any],
                           command: str) -> None:
    """Refuse to write the outputs ``names`` of ``command`` into ``out`` over a file nocsforge
    did not write: ValueError naming the first such file. The folder counts as an earlier
    output of ``command`` (whose files may be replaced) when its JSON file ``marker`` holds
    ``marker_keys`` (a value of None: the key is present, any value); otherwise any of ``names``
    already there is the user's own."""
    out = Path(out)
    try:
        doc = json.loads((out / marker).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        doc = None
    if isinstance(doc, dict) and all(k in doc and (v is None or doc[k] == v) for k, v in marker_keys.items()):
        return
    for name in names:
        if (out / name).exists() or (out / name).is_symlink():
            raise ValueError(f"{out / name}: already there and not written by {command}; refusing to overwrite "
                             f"it (choose another --out, or move the file)")


def check_data_name(name: Any, *, source: str | os.PathLike, what: str = "model id",
                    root: str | os.PathLike | None = None) -> str:
    """``name`` (a model id or synset read from the data file ``source``) as a plain name: a
    ValueError naming ``source`` and the name when it is absolute, holds a ``..`` component or a
    NUL, or is empty, so that no reader ever joins it into a path leading out of its dataset."""
    if not isinstance(name, str) or not name or "\0" in name or os.path.isabs(name) or ".." in Path(name).parts:
        where = f" {root}" if root is not None else ""
        raise ValueError(f"{source}: {what} {name!r} is not a name inside the dataset{where} "
                         f"(absolute, '..' or empty); refusing to read it")
    return name


def inside_dataset(root: str | os.PathLike, *parts: str, source: str | os.PathLike, what: str = "model id",
                   name: str | None = None) -> Path:
    """``root / parts...``, where ``parts`` were read from the data file ``source`` (a model id in a
    ``_meta.txt``, a label's ``model_list``, or a listed folder entry), checked to stay inside
    the dataset ``root``.

    ValueError (one line naming ``source`` and the id ``name``, by default the parts joined)
    for a part :func:`check_data_name` refuses, and for a path that resolves (symlinks
    followed) outside ``root``: a dataset file must never make a reader open a file elsewhere
    (a mesh built into a prior, or "checked" by ``inspect``). ``root`` itself may be a symlink
    (a dataset's ``obj_models`` linked to shared storage is the user's setup): containment is
    checked against its resolved path. The path need not exist."""
    root = Path(root)
    shown = name if name is not None else "/".join(parts)
    for part in parts:
        check_data_name(part, source=source, what=what, root=root)
    path = root.joinpath(*parts)
    real, real_root = path.resolve(), root.resolve()
    if real != real_root and real_root not in real.parents:
        raise ValueError(f"{source}: {what} {shown!r}: {path} is a symlink to {real}, outside the dataset {root}; "
                         f"refusing to read it")
    return path


def file_stamp(*paths: str | os.PathLike) -> list[list]:
    """Cheap identity of files for cache keys: ``[absolute path, mtime_ns, size]`` each."""
    out = []
    for p in paths:
        st = os.stat(p)
        out.append([str(Path(p).resolve()), st.st_mtime_ns, st.st_size])
    return out


def to_jsonable(obj: Any) -> Any:
    """numpy arrays, scalars, paths, tuples and sets inside ``obj`` -> plain JSON values, recursively.
    Non-finite floats become None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj
