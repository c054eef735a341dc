"""The shards of the extraction cache (:mod:`training.datasets`): the extracted instances of a
run of frames packed in a few arrays (:func:`nocsforge_readers.instances.pack_frames`), one ``.npy``
file each plus ``header.json`` in one folder, written atomically and read back as memory
maps, so a sample reads only its own rows."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from nocsforge_core.files import TMP_PREFIX, TMP_SUFFIX, default_mode
from nocsforge_core.seeds import stable_seed
from nocsforge_readers.instances import extract_instances, pack_frames

_MAPPED = ("pn", "pix", "rgb", "mask")  # big arrays: memory-mapped; the small ones are read


def write_shard(path: Path, arrays: dict[str, np.ndarray], header: dict) -> None:
    """Write a shard folder atomically: fill a temporary folder, then rename it. If another
    process finished the same shard first, its (identical) folder is kept. (A folder, so not
    nocsforge_core.files.atomic_write, which writes one file.)"""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{path.name}.", suffix=TMP_SUFFIX, dir=path.parent))
    try:
        # mkdtemp makes the folder 0700, which the rename would keep: give it the umask's mode
        # (other users and cluster nodes read a shared cache).
        os.chmod(tmp, default_mode(directory=True))
        for name, a in arrays.items():
            np.save(tmp / f"{name}.npy", np.ascontiguousarray(a))
        (tmp / "header.json").write_text(json.dumps(header))
        try:
            os.replace(tmp, path)
        except OSError:
            if not (path / "header.json").is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def read_shard(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, header) of a shard folder; the big arrays memory-mapped (read-only)."""
    header = json.loads((Path(path) / "header.json").read_text())
    arrays = {}
    for f in Path(path).glob("*.npy"):
        big = f.stem in _MAPPED and f.stat().st_size > (1 << 16)
        arrays[f.stem] = np.load(f, mmap_mode="r" if big else None)
    return arrays, header


def extract_shard(args):
    """Extract frames ``start:stop`` of ``index`` into one pack; write it to ``path`` (and
    return only its header) or return (arrays, header) when path is None. ``params`` are the
    extraction parameters of the cache key (its ``depth_augment`` entries are what ``depth``,
    the built Pipeline or None, applies)."""
    index, (start, stop), params, path, depth = args
    params = {k: v for k, v in params.items() if k != "depth_augment"}
    frames = [extract_instances(augment_depth(index.read(i, rgb=params["with_rgb"]), depth), **params)
              for i in range(start, stop)]
    arrays, header = pack_frames(frames)
    if path is None:
        return arrays, header
    write_shard(Path(path), arrays, header)
    return None, header


def augment_depth(frame, pipeline):
    """The frame with its depth passed through the depth steps of ``pipeline`` (an
    augment.pipeline.Pipeline, or None for none), seeded by the frame id, so every extraction
    of a frame gives the same depth."""
    if pipeline is None:
        return frame
    rng = np.random.default_rng(stable_seed("depth_augment", frame.frame_id))
    frame.depth_m = pipeline.apply_depth(frame.depth_m, frame.K, rng)
    return frame
