"""Compare two nocsforge datasets by content: decoded images, masks, meta and labels.

    .venv/bin/python scripts/compare_datasets.py A B

File bytes may differ (PNG settings, JSON formatting); the decoded arrays and label values
may not. Exit 0 when every frame of A has an identical twin in B, 1 otherwise, and print the
first differences. Used to check that a refactor or a speed-up changed no output.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

IMAGES = ("color.png", "coord.png", "depth.png", "mask.png")


def compare(a: Path, b: Path, limit: int = 20) -> list[str]:
    diffs: list[str] = []
    metas = sorted(a.glob("*/*/*_meta.txt"))
    if not metas:
        return [f"{a}: no frames"]
    for meta in metas:
        rel = meta.relative_to(a)
        prefix = str(rel)[: -len("_meta.txt")]
        other = b / rel
        if not other.is_file():
            diffs.append(f"{rel}: missing in {b}")
            continue
        if meta.read_text() != other.read_text():
            diffs.append(f"{rel}: meta differs")
        for name in IMAGES:
            x = cv2.imread(str(a / f"{prefix}_{name}"), cv2.IMREAD_UNCHANGED)
            y = cv2.imread(str(b / f"{prefix}_{name}"), cv2.IMREAD_UNCHANGED)
            if x is None or y is None or x.shape != y.shape or not np.array_equal(x, y):
                diffs.append(f"{prefix}_{name}: pixels differ")
        la = json.loads((a / f"{prefix}_label.json").read_text())
        lb = json.loads((b / f"{prefix}_label.json").read_text())
        if la.keys() != lb.keys():
            diffs.append(f"{prefix}_label.json: keys differ")
        for k in la:
            if k in lb and la[k] != lb[k]:
                diffs.append(f"{prefix}_label.json: {k} differs")
        if len(diffs) >= limit:
            break
    return diffs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    diffs = compare(args.a, args.b)
    for d in diffs:
        print(d)
    n = len(list(args.a.glob("*/*/*_meta.txt")))
    print(f"{n} frames compared: {'identical content' if not diffs else f'{len(diffs)} differences'}")
    return 0 if not diffs else 1


if __name__ == "__main__":
    sys.exit(main())
