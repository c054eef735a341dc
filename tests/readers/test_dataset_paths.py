"""Issue 27: a path read from a dataset file never leads out of the dataset.

Model ids (and synsets) in ``_meta.txt`` and a label's ``model_list`` become model-file paths.
Each row is a reader (nocsforge, CAMERA25, REAL275, ``inspect``) and a hostile id: ``../``, an
absolute path, or a model entry that is a symlink out of the dataset. Each must be a one-line
ValueError (``inspect``: a failure) naming the file and the id, and no file outside is read.
"""
from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from datagen.inspect import inspect_dataset
from nocsforge_core.categories import REAL_K
from nocsforge_core.files import check_data_name, inside_dataset
from nocsforge_readers import open_dataset
from nocsforge_testing.synthetic_data import (demo_objects, render_frame, write_camera25_dataset, write_nocsforge_dataset,
                                              write_real275_dataset)

HOSTILE = ["dotdot", "absolute", "symlink"]


@pytest.fixture(scope="module")
def frame():
    return render_frame(demo_objects(0))


@pytest.fixture(scope="module")
def real_frame():
    objs = demo_objects(0)
    return render_frame(objs, K=REAL_K)


def _first_cat(frame):
    return next(o for o in frame.objects if o.cls_id > 0 and frame.pixels[o.inst_id] > 0)


def _retarget_meta(meta: Path, model_id: str, new_id: str) -> None:
    lines = [ln.split() for ln in meta.read_text().splitlines()]
    meta.write_text("".join(" ".join(f[:-1] + [new_id if f[-1] == model_id else f[-1]]) + "\n" for f in lines))


def _outside_copy(src: Path, outside: Path) -> Path:
    """A copy of a model (folder or file) outside the dataset, as a hostile dataset would point at."""
    outside.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, outside)
    else:
        shutil.copy(src, outside)
    return outside


def _hostile_obj_models(root: Path, meta: Path, models: Path, model_id: str, synset: str, kind: str,
                        tmp: Path) -> str:
    """Make the dataset ``root`` point out of itself for ``model_id``; returns the id expected in the error."""
    d = models / synset / model_id
    if kind == "symlink":
        _outside_copy(d, tmp / "elsewhere" / model_id)
        shutil.rmtree(d)
        d.symlink_to(tmp / "elsewhere" / model_id, target_is_directory=True)
        return model_id
    target = _outside_copy(d, tmp / "elsewhere" / synset / model_id)
    new = f"../../../../elsewhere/{synset}/{model_id}" if kind == "dotdot" else str(target)
    _retarget_meta(meta, model_id, new)
    return new


def _check_error(err: pytest.ExceptionInfo, where: str, model_id: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg and where in msg and repr(model_id) in msg and "refusing to read it" in msg, msg


@pytest.mark.parametrize("kind", HOSTILE)
def test_nocsforge_reader_stays_inside(tmp_path, frame, kind):
    root = write_nocsforge_dataset(tmp_path / "ds", {"train": [frame]}, labels=("json",))
    o = _first_cat(frame)
    meta = root / "train" / "00000" / "0000_meta.txt"
    bad = _hostile_obj_models(root, meta, root / "obj_models" / "train", o.model_id, o.synset, kind, tmp_path)
    if kind != "symlink":  # the label names the same id as the meta
        lab_path = root / "train" / "00000" / "0000_label.json"
        lab = json.loads(lab_path.read_text())
        lab["model_list"] = [bad if m == o.model_id else m for m in lab["model_list"]]
        lab_path.write_text(json.dumps(lab))
    ix = open_dataset(root)
    if kind == "symlink":
        ix.read(0)
        with pytest.raises(ValueError) as err:
            ix.model_points(o.model_id, 64)
        _check_error(err, "obj_models/train", bad)
        assert "symlink" in str(err.value) and "elsewhere" in str(err.value)
        with pytest.raises(ValueError, match="symlink"):
            ix.model_nocs_extents(o.model_id)
    else:
        with pytest.raises(ValueError) as err:
            ix.read(0)
        _check_error(err, "0000_meta.txt", bad)


@pytest.mark.parametrize("kind", HOSTILE)
def test_camera25_reader_stays_inside(tmp_path, frame, kind):
    root = write_camera25_dataset(tmp_path / "ds", [frame], label=False)
    o = _first_cat(frame)
    meta = root / "CAMERA" / "train" / "00000" / "0000_meta.txt"
    bad = _hostile_obj_models(root, meta, root / "obj_models" / "train", o.model_id, o.synset, kind, tmp_path)
    ix = open_dataset(root, "camera25", "train")
    if kind == "symlink":
        with pytest.raises(ValueError) as err:  # recovered poses need the model's extents
            ix.read(0)
        _check_error(err, "obj_models/train", bad)
    else:
        with pytest.raises(ValueError) as err:
            ix.read(0)
        _check_error(err, "0000_meta.txt", bad)
        with pytest.raises(ValueError) as err:  # a prior asks for the model by id directly
            ix.model_points(bad, 64)


@pytest.mark.parametrize("kind", HOSTILE)
def test_real275_reader_stays_inside(tmp_path, real_frame, kind):
    root = write_real275_dataset(tmp_path / "ds", [real_frame])
    o = _first_cat(real_frame)
    models = root / "obj_models" / "real_test"
    meta = root / "Real" / "test" / "scene_1" / "0000_meta.txt"
    ix = open_dataset(root, "real275", "test")
    if kind == "symlink":
        for ext in (".obj", ".txt"):
            _outside_copy(models / f"{o.model_id}{ext}", tmp_path / "elsewhere" / f"{o.model_id}{ext}")
            (models / f"{o.model_id}{ext}").unlink()
            (models / f"{o.model_id}{ext}").symlink_to(tmp_path / "elsewhere" / f"{o.model_id}{ext}")
        with pytest.raises(ValueError) as err:
            ix.model_points(o.model_id, 64)
        _check_error(err, "obj_models/real_test", o.model_id)
        with pytest.raises(ValueError, match="symlink"):
            ix.model_nocs_extents(o.model_id)  # the scanned size comes from the model's .txt
        return
    for ext in (".obj", ".txt"):
        _outside_copy(models / f"{o.model_id}{ext}", tmp_path / "elsewhere" / f"{o.model_id}{ext}")
    bad = f"../../../elsewhere/{o.model_id}" if kind == "dotdot" else str(tmp_path / "elsewhere" / o.model_id)
    _retarget_meta(meta, o.model_id, bad)
    ix = open_dataset(root, "real275", "test")
    with pytest.raises(ValueError) as err:
        ix.read(0)
    _check_error(err, "0000_meta.txt", bad)
    with pytest.raises(ValueError) as err:  # prior / predict ask the reader for the model by id
        ix.model_points(bad, 64)
    _check_error(err, "obj_models/real_test", bad)


@pytest.mark.parametrize("kind", HOSTILE)
def test_inspect_stays_inside(tmp_path, frame, kind, monkeypatch):
    # the fixture's NOCS maps are analytic, a little off 8-bit rounding: loosen that check only
    monkeypatch.setattr("datagen.inspect.NOCS_TOLERANCE", 0.01)
    root = write_nocsforge_dataset(tmp_path / "ds", {"train": [frame]})
    before = inspect_dataset(root)
    n_models = len({o.model_id for o in frame.objects})
    assert before.ok and before.models_checked == n_models, before.failures
    o = _first_cat(frame)
    meta = root / "train" / "00000" / "0000_meta.txt"
    bad = _hostile_obj_models(root, meta, root / "obj_models" / "train", o.model_id, o.synset, kind, tmp_path)
    if kind != "symlink":  # label twins name the same id (they must agree with each other)
        for p in (root / "train" / "00000" / "0000_label.json", root / "train" / "00000" / "0000_label.pkl"):
            if p.suffix == ".json":
                lab = json.loads(p.read_text())
                lab["model_list"] = [bad if m == o.model_id else m for m in lab["model_list"]]
                p.write_text(json.dumps(lab))
            else:
                lab = pickle.loads(p.read_bytes())
                lab["model_list"] = [bad if m == o.model_id else m for m in lab["model_list"]]
                p.write_bytes(pickle.dumps(lab, protocol=4))
    report = inspect_dataset(root)
    assert not report.ok and "all checks passed" not in report.text()
    hits = [f for f in report.failures if repr(bad) in f and "refusing to read it" in f]
    assert len(hits) == 1, report.failures
    assert ("0000_meta.txt" in hits[0]) != (kind == "symlink")
    # the outside model is never opened: a symlinked one is left out of the models checked
    # (a bad meta id leaves the frame's models unchecked: which file was meant is unknown)
    assert report.models_checked == (n_models - 1 if kind == "symlink" else 0)


@pytest.mark.parametrize("name, ok", [("abc123", True), ("a.b_norm", True), ("..", False), ("../x", False),
                                      ("x/../../y", False), ("/etc/passwd", False), ("", False), ("a\0b", False),
                                      (3, False)])
def test_check_data_name_table(name, ok):
    if ok:
        assert check_data_name(name, source="m.txt") == name
    else:
        with pytest.raises(ValueError, match=r"m.txt: model id .* not a name inside the dataset"):
            check_data_name(name, source="m.txt")


def test_a_symlinked_models_folder_is_the_users_setup(tmp_path):
    """The models folder itself may be a link (shared storage); entries inside it must stay in it."""
    real = tmp_path / "store" / "obj_models"
    (real / "syn" / "m1").mkdir(parents=True)
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "obj_models").symlink_to(real, target_is_directory=True)
    assert inside_dataset(tmp_path / "ds" / "obj_models", "syn", "m1", source="x") == tmp_path / "ds/obj_models/syn/m1"
    (real / "syn" / "m2").symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(ValueError, match="symlink to .* outside"):
        inside_dataset(tmp_path / "ds" / "obj_models", "syn", "m2", source="x")
