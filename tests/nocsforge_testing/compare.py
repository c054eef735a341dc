"""Dataset comparisons shared by the generation tests."""
from __future__ import annotations

import filecmp
from pathlib import Path


def dataset_files(root: Path) -> list[str]:
    """Every file of a dataset, relative to ``root``, without its asset cache."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and ".cache" not in p.parts)


def assert_same_bytes(a: Path, b: Path) -> None:
    """The two datasets hold the same files with the same bytes (and at least one file)."""
    fa, fb = dataset_files(a), dataset_files(b)
    assert fa, f"{a}: no files"
    assert fa == fb
    _, mismatch, errors = filecmp.cmpfiles(a, b, fa, shallow=False)
    assert not mismatch and not errors, mismatch[:5]
