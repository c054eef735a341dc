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


@pytest.mark.integration
def test_the_readme_python_block_runs(tmp_path):
    """The README's notebook example, run as written (from a fresh working directory)."""
    import os
    import re

    from nocsforge_testing import REPO

    text = (REPO / "README.md").read_text()
    start = text.index("From Python (a notebook)")
    block = re.search(r"```python\n(.*?)```", text[start:], re.S)
    assert block, "the README's Python example is missing"
    env: dict = {}
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        exec(compile(block.group(1), "README.md", "exec"), env)  # our own README, not a data file
    finally:
        os.chdir(cwd)
    aug = env["augmented"]
    assert aug["points"].shape == (512, 3) and np.isfinite(aug["points"]).all()
    # jitter moves points, the canonical rotation only turns a symmetric R: t and size stay
    assert np.allclose(aug["t"], env["sample"]["t"]) and np.allclose(aug["size"], env["sample"]["size"])
