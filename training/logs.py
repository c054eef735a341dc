"""The logs of a training run: CSV files (appended across resumes) and, when the optional
``tensorboard`` package is installed, TensorBoard scalars under ``OUT/tb``."""
from __future__ import annotations

import csv
import sys
from pathlib import Path


class Logs:
    """CSV files (appended across resumes) and optional TensorBoard, on rank 0 only."""

    def __init__(self, out_dir: Path, enabled: bool, tensorboard: bool) -> None:
        self.out_dir, self.enabled = out_dir, enabled
        self.tb = None
        if enabled and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # the tensorboard package is optional
                print("[train] tensorboard is not installed: logging to CSV only", file=sys.stderr)
            else:
                self.tb = SummaryWriter(str(out_dir / "tb"))

    def write(self, name: str, row: dict, step: int) -> None:
        if not self.enabled:
            return
        path = self.out_dir / name
        fields = list(row)
        new = not path.exists()
        if not new:
            with open(path, newline="") as f:
                header = next(csv.reader(f), None)
            if header != fields:  # a new column appeared (e.g. a loss part): keep a fixed header
                fields = header or fields
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        if self.tb is not None:
            prefix = name.split("_")[0]
            for k, v in row.items():
                if isinstance(v, (int, float)) and k not in ("step", "epoch"):
                    self.tb.add_scalar(f"{prefix}/{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
