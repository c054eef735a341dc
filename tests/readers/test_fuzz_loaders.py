"""Issue 13: mutated data files thrown at the loaders (hypothesis).

Every loader must either accept the input or raise a ValueError (ConfigError, UnsafePickleError
and ResultsFormatError are ValueErrors) whose message names the file: never another exception,
never a hang (a generous per-example deadline), never code run from a pickle.
"""
from __future__ import annotations

import pickle
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datagen.config import load_scene
from nocsforge_core import safe_pickle
from nocsforge_core.camera25 import load_label, make_label, read_meta
from nocsforge_core.resources import DEFAULT_SCENE
from training.evaluate import load_results

FUZZ = settings(max_examples=40, deadline=timedelta(seconds=10), derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# (position as a fraction of the length, operation, byte)
EDITS = st.lists(st.tuples(st.floats(0, 1), st.sampled_from(["replace", "insert", "delete", "truncate"]),
                           st.integers(0, 255)), min_size=1, max_size=6)


def mutate(data: bytes, edits) -> bytes:
    b = bytearray(data)
    for frac, op, byte in edits:
        i = min(int(frac * len(b)), max(len(b) - 1, 0))
        if op == "replace" and b:
            b[i] = byte
        elif op == "insert":
            b.insert(i, byte)
        elif op == "delete" and b:
            del b[i]
        elif op == "truncate":
            del b[i:]
    return bytes(b)


def assert_clear(load, path: Path) -> None:
    """``load(path)`` succeeds or raises a ValueError naming ``path``."""
    try:
        load(path)
    except ValueError as err:
        assert path.name in str(err), f"{type(err).__name__} does not name the file: {err}"


def _label() -> dict:
    return make_label(class_ids=[1, 6], instance_ids=[3, 5], model_list=["a", "b"], bboxes=[[1, 2, 30, 40], [5, 6, 7, 8]],
                      rotations=[np.eye(3), np.eye(3)], translations=[[0, 0, 1.0], [0.1, 0, 1.2]], scales=[0.2, 0.3],
                      size=[[0.5, 0.7, 0.5], [0.6, 0.6, 0.53]], handle_visibility=[1, 0])


class Payload:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.fixture
def work(tmp_path):
    return tmp_path


@pytest.mark.slow  # about 4 s: each example validates a whole scene
@FUZZ
@given(edits=EDITS)
def test_mutated_scene_yaml(work, edits):
    path = work / "scene.yaml"
    path.write_bytes(mutate(DEFAULT_SCENE.read_bytes(), edits))
    assert_clear(load_scene, path)


@FUZZ
@given(text=st.text(alphabet=st.sampled_from(list("0123456789 -ab_\t\n\x00é")), max_size=80),
       raw=st.binary(max_size=20))
def test_mutated_meta_lines(work, text, raw):
    path = work / "0000_meta.txt"
    path.write_bytes(text.encode() + raw)
    assert_clear(read_meta, path)


@FUZZ
@given(edits=EDITS)
def test_mutated_label_json(work, edits):
    from nocsforge_core.camera25 import label_files

    path = work / "0000_label.json"
    path.write_bytes(mutate(label_files(_label())["label.json"], edits))
    assert_clear(load_label, path)


@FUZZ
@given(edits=EDITS, evil=st.booleans())
def test_mutated_label_pickle_never_runs_code(work, edits, evil):
    marker = work / "PWNED"
    label = _label()
    if evil:
        label["extra"] = Payload(marker)
    path = work / "0000_label.pkl"
    path.write_bytes(mutate(pickle.dumps(label, protocol=4), edits))
    assert_clear(load_label, path)
    assert_clear(safe_pickle.load, path)
    assert not marker.exists()


def _results() -> dict:
    eye = np.eye(4)[None].repeat(2, 0)
    return {"gt_class_ids": np.array([1, 2]), "gt_RTs": eye, "gt_scales": np.ones((2, 3)),
            "pred_class_ids": np.array([1, 2]), "pred_RTs": eye, "pred_scales": np.ones((2, 3)),
            "pred_scores": np.array([0.9, 0.8]), "gt_handle_visibility": np.array([1, 1])}


@FUZZ
@given(edits=EDITS, protocol=st.sampled_from([2, 4]))
def test_mutated_results_files(work, edits, protocol):
    path = work / "results_0000.pkl"
    path.write_bytes(mutate(pickle.dumps(_results(), protocol=protocol), edits))
    assert_clear(load_results, path)
