"""Issue 27: ``nocsforge fit`` reads a target's images and K only, never its labels.

The README says fit needs no labels; it used to read every frame's ``_label.pkl`` (and
``_meta.txt``) through the dataset reader. A target whose label files are a crafted pickle,
garbage or missing must measure exactly as the intact one does, without opening them.
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset


class Payload:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.fixture(scope="module")
def frames():
    return [render_frame(demo_objects(0), width=320, height=240)]


@pytest.fixture(scope="module")
def clean_stats(frames, tmp_path_factory):
    from studies.fit.command import measure_target
    from studies.gap.measure import GapConfig

    clean = write_nocsforge_dataset(tmp_path_factory.mktemp("clean"), {"train": frames})
    return _stats(measure_target(f"{clean}:nocsforge:train", 10, 0, GapConfig(min_windows_per_bin=1)))


def _evil_labels(root: Path, marker: Path) -> None:
    for p in root.glob("train/*/*_label.pkl"):
        p.write_bytes(pickle.dumps({"x": Payload(marker)}, protocol=4))


def _garbage_labels(root: Path, marker: Path) -> None:
    for p in list(root.glob("train/*/*_label.*")) + list(root.glob("train/*/*_meta.txt")):
        p.write_bytes(b"\x00\xffnot a label")


def _no_labels(root: Path, marker: Path) -> None:
    for p in root.glob("train/*/*_label.*"):
        p.unlink()


def _stats(s):
    return {k: np.asarray(getattr(s, k)).tolist() for k in ("plane_d", "plane_r", "plane_a", "quant_d", "quant_s",
                                                             "hole_d", "hole_r")} | {"counts": s.counts,
            "images": {k: v.tolist() for k, v in s.images.items()}, "frames": s.frames}


@pytest.mark.parametrize("damage", [_evil_labels, _garbage_labels, _no_labels], ids=lambda f: f.__name__.strip("_"))
def test_fit_measures_a_target_without_reading_its_labels(tmp_path, frames, clean_stats, monkeypatch, damage):
    import nocsforge_core.camera25 as c25
    from studies.fit.command import measure_target
    from studies.gap.measure import GapConfig

    damaged = write_nocsforge_dataset(tmp_path / "damaged", {"train": frames})
    marker = tmp_path / "ran"
    damage(damaged, marker)
    cfg = GapConfig(min_windows_per_bin=1)
    for name in ("load_label", "load_gts", "read_meta", "load_pickle", "read_label_dict"):
        if hasattr(c25, name):
            monkeypatch.setattr(c25, name, lambda *a, _n=name, **k: pytest.fail(f"fit called {_n}"))
    import nocsforge_readers.base as base
    for name in ("load_label", "load_gts", "read_meta"):
        monkeypatch.setattr(base, name, lambda *a, _n=name, **k: pytest.fail(f"fit called {_n}"))
    got = _stats(measure_target(f"{damaged}:nocsforge:train", 10, 0, cfg))
    assert got == clean_stats and got["frames"] == 1 and got["counts"]["pixels"] > 0
    assert not marker.exists()
