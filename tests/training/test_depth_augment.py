"""Depth-sensor augmentation in training, on the depth image before back-projection."""
import numpy as np
import pytest

from training.data_config import SourceConfig
from training.datasets import build_dataset
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    frames = [render_frame(demo_objects(v)) for v in range(2)]
    return write_nocsforge_dataset(tmp_path_factory.mktemp("d") / "ds", {"train": frames})


def _points(root, cache, block):
    src = {"layout": "nocsforge", "root": str(root), "split": "train", "depth_augment": block}
    ds, _ = build_dataset([src], n_points=256, seed=0, cache_dir=cache, n_model_points=0)
    return [ds[i] for i in range(len(ds))]


def test_depth_models_change_the_points_not_the_nocs_and_repeat(root, tmp_path):
    clean = _points(root, tmp_path / "c", [])
    block = [{"name": "depth", "model": "gaussian", "p": 1.0, "params": {"sigma_m": 0.005}}]
    noisy = _points(root, tmp_path / "c", block)
    again = _points(root, tmp_path / "c2", block)  # another cache: recomputed, same seeded depth
    assert len(clean) == len(noisy) == len(again) > 0
    for a, b, c in zip(clean, noisy, again, strict=True):
        assert np.array_equal(a["nocs"], b["nocs"])  # same pixels drawn, NOCS from the map
        dz = b["points"][:, 2] - a["points"][:, 2]
        assert 0.003 < dz.std() < 0.007  # the added 5 mm noise along the optical axis
        assert np.array_equal(b["points"], c["points"])
    # Residual to the label pose: noise now, exact before.
    s = clean[0]
    sz = np.linalg.norm(s["size"])
    resid_clean = np.abs(s["points"] - (sz * s["nocs"] @ s["R"].T + s["t"])).max()
    assert resid_clean < 0.003


def test_depth_augment_takes_depth_steps_only():
    with pytest.raises(ValueError, match="depth steps only"):
        SourceConfig(root="x", depth_augment=[{"name": "jitter"}])
    with pytest.raises(ValueError, match="gausian|allowed|model"):
        SourceConfig(root="x", depth_augment=[{"name": "depth", "model": "gausian"}])
