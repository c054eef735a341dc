"""``python -m datagen.assets.procedural_meshes OUT.png``: write a contact sheet of the
built-in meshes (``--bench N`` also times N instances per pool)."""
from __future__ import annotations

import argparse
import time

import numpy as np

from datagen.assets.procedural_meshes import SPLITS, builtin_model
from datagen.assets.procedural_meshes.sheet import contact_sheet
from nocsforge_core.categories import CATEGORY_NAMES, DISTRACTOR_NAME


def main() -> None:
    ap = argparse.ArgumentParser(description="Contact sheet (PNG) of the built-in procedural meshes.")
    ap.add_argument("out", help="PNG path to write")
    ap.add_argument("--per-category", type=int, default=4)
    ap.add_argument("--split", default="train", choices=SPLITS)
    ap.add_argument("--start", type=int, default=0, help="first index shown")
    ap.add_argument("--only", nargs="*", default=None, help="pools to show (default: all)")
    ap.add_argument("--bench", type=int, default=0, help="also time N instances per pool")
    args = ap.parse_args()
    contact_sheet(args.out, args.per_category, args.split, args.start, args.only)
    print(f"wrote {args.out}")
    for name in list(CATEGORY_NAMES) + [DISTRACTOR_NAME] if args.bench else []:
        times, faces = [], []
        for i in range(args.bench):
            t0 = time.perf_counter()
            m = builtin_model(name, args.split, i)
            times.append(time.perf_counter() - t0)
            faces.append(len(m.mesh.faces))
        ms = 1e3 * np.asarray(times)
        print(f"{name:10s} ms/instance median {np.median(ms):5.1f} max {ms.max():5.1f}   faces {min(faces)}-{max(faces)}")


if __name__ == "__main__":
    main()
