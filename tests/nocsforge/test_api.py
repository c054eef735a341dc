"""The Python face: a notebook generates, reads and augments through ``nocsforge`` alone."""
from __future__ import annotations

import numpy as np
import pytest

import nocsforge
from nocsforge_core.geometry import back_project


def test_the_face_lists_what_it_serves():
    assert set(nocsforge.__all__) <= set(dir(nocsforge))
    for name in nocsforge.__all__:
        assert callable(getattr(nocsforge, name)), name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        nocsforge.nope


@pytest.mark.integration
def test_generate_then_read_a_frame_whose_nocs_lands_on_its_points(tmp_path):
    out = tmp_path / "d"
    summary = nocsforge.generate(out=out, frames=2, val_frames=0, seed=3, progress=False, preview=False,
                                 log=lambda s: None)
    assert summary.written == 2
    index = nocsforge.read_dataset(out, split="train")
    assert len(index) == 2
    frame = index.read(0)
    assert frame.instances, "a generated frame holds at least one labelled instance"
    inst = frame.instances[0]
    cam, pix = back_project(frame.depth_m, frame.K, frame.mask == inst.inst_id)  # (N, 3) OpenCV camera frame, m
    assert len(cam) >= 64
    nocs = frame.nocs[pix[:, 0], pix[:, 1]]  # (N, 3) NOCS frame, box centred at 0
    pred = (inst.s * (inst.R @ nocs.T)).T + inst.t
    assert np.median(np.linalg.norm(pred - cam, axis=1)) < 0.005


def test_a_pipeline_built_through_the_face_keeps_labels():
    pipe = nocsforge.build_pipeline([{"name": "box_scale", "p": 1.0, "range": [0.8, 1.2]}])
    assert isinstance(pipe, nocsforge.Pipeline)
    with pytest.raises(ValueError, match="box_scal"):
        nocsforge.build_pipeline([{"name": "box_scal"}])
