"""Folder helpers of the layout readers: listing a folder, the NOCS release's data root and
split folders, and its ``gts/`` ground-truth files."""
from __future__ import annotations

import os
import re
from pathlib import Path


def listdir(d: Path) -> set[str]:
    """The names in folder ``d`` (empty when it does not exist)."""
    try:
        return set(os.listdir(d))
    except FileNotFoundError:
        return set()


def sub_root(root: Path, name: str) -> tuple[Path, Path]:
    """(data root, data root / name) for a root that is either the data folder or ``name``."""
    if (root / name).is_dir():
        return root, root / name
    if root.name == name and root.is_dir():
        return root.parent, root
    raise FileNotFoundError(f"{root}: expected a folder {name}/ inside it (or {root} to be {name}/ itself)")


def split_dir(base: Path, split: str, what: str) -> Path:
    """``base / split``; a FileNotFoundError listing the splits that are there."""
    d = base / split
    if not d.is_dir():
        have = sorted(p.name for p in base.iterdir() if p.is_dir())
        raise FileNotFoundError(f"{d}: no {what} split {split!r}; found splits {have}")
    return d


def index_gts(gts_dir: Path, pattern: str) -> dict[tuple[str, str], Path]:
    """NOCS ``gts/<split>/results_*.pkl`` files by the two groups of ``pattern`` (folder, frame)."""
    out = {}
    if gts_dir.is_dir():
        for name in os.listdir(gts_dir):
            m = re.search(pattern, name)
            if name.startswith("results_") and m:
                out[(m.group(1), m.group(2))] = gts_dir / name
    return out
