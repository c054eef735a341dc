"""The logs of a training run: CSV files (appended across resumes; a column that appears later,
such as the loss parts of FAP-Net's second phase, widens the header and leaves the earlier
rows empty there) and, when the optional ``tensorboard`` package is installed, TensorBoard
scalars under ``OUT/tb``."""
from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

from nocsforge_core.files import atomic_write_text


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
                rows = csv.reader(f)
                header = next(rows, None) or []
                added = [k for k in fields if k not in header]
                if added:  # a column appeared (a loss part of a later phase): rewrite with the union
                    old_rows = list(csv.DictReader(f, fieldnames=header))
            if added:
                union = header + added
                text = io.StringIO()
                w = csv.DictWriter(text, fieldnames=union, extrasaction="ignore")
                w.writeheader()
                w.writerows(old_rows)
                atomic_write_text(path, text.getvalue())
            fields = union if added else header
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
