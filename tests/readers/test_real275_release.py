"""A REAL275 train folder in the release's exact naming (``Real/train/scene_N/%04d_*``,
``obj_models/real_train/<name>_norm.{obj,txt}``, SPD's ``obj_models/real_train.pkl`` and
``mug_meta.pkl``, ``Real/train/mug_handle.pkl``) read by nocsforge's REAL275 reader: the poses
it recovers are the ones the frames were rendered with. SPD's own ``annotate_real_train`` on
the same folder is in the integration tier (tests/datagen/test_public_code.py)."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nocsforge_core.categories import REAL_K
from nocsforge_readers import open_dataset
from nocsforge_testing.synthetic_data import (demo_objects, render_frame, write_real275_dataset,
                                              write_real275_release_extras)


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    objs = demo_objects(0)
    for o in objs:
        o.model_id = f"{o.model_id}_norm"  # the release's meta names carry the _norm suffix
    frames = [render_frame(objs, K=REAL_K)]  # one 640 x 480 frame: the ray cast is the cost
    root = tmp_path_factory.mktemp("real275")
    write_real275_dataset(root, frames, split="train", gts=False)
    mug_meta = write_real275_release_extras(root, frames, split="train")
    return root, frames, mug_meta


def test_tree_is_the_releases(release):
    root, frames, mug_meta = release
    scene = root / "Real" / "train" / "scene_1"
    for j in range(len(frames)):
        for ext in ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt"):
            assert (scene / f"{j:04d}_{ext}").is_file(), ext
        for line in (scene / f"{j:04d}_meta.txt").read_text().splitlines():
            inst, cls, name = line.split(" ")  # REAL meta: three fields, the model's _norm name
            assert name.endswith("_norm")
    names = {o.model_id for fr in frames for o in fr.objects}
    for name in names:
        obj = root / "obj_models" / "real_train" / f"{name}.obj"
        assert obj.is_file() and obj.with_suffix(".txt").is_file()
        o = next(o for fr in frames for o in fr.objects if o.model_id == name)
        dims = np.loadtxt(obj.with_suffix(".txt"))  # SPD: scale = ||loadtxt(<name>_norm.txt)||
        assert dims.shape == (3,) and np.linalg.norm(dims) == pytest.approx(o.s, rel=1e-6)
    points = pickle.loads((root / "obj_models" / "real_train.pkl").read_bytes())
    assert sorted(points) == sorted(o.model_id for o in frames[0].objects if o.cls_id > 0)
    assert all(p.shape == (1024, 3) and p.dtype == np.float32 for p in points.values())
    assert sorted(mug_meta) == ["mug_a_norm"]
    assert np.linalg.norm(2 * np.abs(points["mug_a_norm"]).max(0)) == pytest.approx(1.0, rel=1e-5)
    handles = pickle.loads((root / "Real" / "train" / "mug_handle.pkl").read_bytes())
    assert handles == {"scene_1_res": {0: 0}}  # the fixture mug's handle is hidden


def test_reader_recovers_the_written_poses(release):
    root, frames, _ = release
    ix = open_dataset(root, split="train")
    assert ix.layout == "real275" and ix.frame_ids == ["Real/train/scene_1/0000"]
    seen = 0
    for i, fr in enumerate(frames):
        rec = ix.read(i, rgb=False)
        assert sorted(lab.inst_id for lab in rec.instances) == [1, 2, 3]
        for lab in rec.instances:
            o = next(o for o in fr.objects if o.inst_id == lab.inst_id)
            assert lab.source == "recovered" and lab.model_id == o.model_id and lab.cls_id == o.cls_id
            assert lab.s == pytest.approx(o.s, rel=1e-6)  # the scanned diagonal from _norm.txt
            assert np.linalg.norm(lab.t - o.t) < 1e-3
            assert Rotation.from_matrix(lab.R @ o.R.T).magnitude() < np.radians(0.5)
            seen += 1
    assert seen == 3
