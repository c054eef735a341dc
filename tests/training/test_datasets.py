"""Instance datasets: filters with counts, the sample contract, seeded sampling, the on-disk
cache, weighted mixing of sources and collate, on analytic fixture frames."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from torch.utils.data import DataLoader

from nocsforge_core.geometry import rotation_y
from training.datasets import InstanceDataset, SourceConfig, build_dataset, collate
from nocsforge_readers import DatasetIndex, open_dataset
from nocsforge_testing.synthetic_data import (FixtureObject, demo_objects, render_frame, write_camera25_dataset,
                              write_nocsforge_dataset)

R0 = rotation_y(0.4)


def filter_frames():
    """A: three instances kept. B: a laptop filling the view (box > 600 px wide) -> frame
    dropped. C: a bottle kept, a tiny far can (< 64 px), a mug hidden behind the bottle.
    D: only a distractor -> no instances."""
    a = render_frame(demo_objects(0))
    b = render_frame([FixtureObject(1, 5, "laptop_big", "box", [1, 0.3, 0.8], R0, [0, 0.05, 0.55], 0.9),
                      FixtureObject(2, 1, "bottle_a", "prism24", [0.35, 0.9, 0.35], R0, [0.1, 0, 1.2], 0.2)])
    c = render_frame([FixtureObject(1, 1, "bottle_a", "prism24", [0.35, 0.9, 0.35], R0, [0, 0, 0.7], 0.2),
                      FixtureObject(2, 4, "can_tiny", "prism12", [0.5, 0.7, 0.5], R0, [0.3, 0.1, 1.4], 0.02),
                      FixtureObject(3, 6, "mug_a", "prism12", [0.5, 0.55, 0.5], R0, [0, 0, 1.0], 0.1)])
    d = render_frame([FixtureObject(4, 0, "distractor_a", "box", [0.5, 0.5, 0.7], R0, [0, 0, 1.0], 0.2)])
    return [a, b, c, d]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    frames = filter_frames()
    write_nocsforge_dataset(root / "nf", {"train": frames})
    write_camera25_dataset(root / "cam", [render_frame(demo_objects(3))], label=True)
    return root, frames


def test_filters_drop_what_they_should_with_counts(data):
    root, frames = data
    a, b, c, d = frames
    assert c.pixels[3] == 0 and 0 < c.pixels[2] < 64  # the fixture does what the test needs
    rows, cols = np.nonzero(b.mask == 1)
    assert cols.max() + 1 - cols.min() > 600
    ds = InstanceDataset(open_dataset(root / "nf"), n_model_points=0)
    st = ds.stats()
    assert st["frames"] == {"listed": 4, "kept": 2, "dropped": {"broken_box": 1, "no_instances": 1}}
    assert st["instances"] == {"labelled": 8, "kept": 4,
                               "dropped": {"few_points": 1, "in_dropped_frame": 2, "not_in_mask": 1}}
    assert [(ds[i]["frame_id"], ds[i]["inst_id"]) for i in range(len(ds))] == [
        ("train/00000/0000", 1), ("train/00000/0000", 2), ("train/00000/0000", 3), ("train/00000/0002", 1)]
    # the pixel threshold is exact: the tiny can is kept at min_pixels = its pixel count
    keep = InstanceDataset(open_dataset(root / "nf"), n_model_points=0, min_pixels=c.pixels[2])
    drop = InstanceDataset(open_dataset(root / "nf"), n_model_points=0, min_pixels=c.pixels[2] + 1)
    assert len(keep) == 5 and len(drop) == 4


def test_samples_follow_the_contract(data):
    root, frames = data
    ds = InstanceDataset(open_dataset(root / "nf"), n_points=256, n_model_points=512)
    truth = {o.inst_id: o for o in frames[0].objects}
    for i in range(3):
        s = ds[i]
        assert s["points"].shape == (256, 3) and s["points"].dtype == np.float32
        assert s["nocs"].shape == (256, 3) and s["model_points"].shape == (512, 3)
        assert s["R"].shape == (3, 3) and s["t"].shape == (3,) and s["size"].shape == (3,)
        assert s["cls_id"].dtype == np.int64 and s["cls_id"].shape == ()
        o = truth[s["inst_id"]]
        assert int(s["cls_id"]) == o.cls_id and bool(s["handle_visible"]) == o.handle_visible
        np.testing.assert_allclose(s["size"], o.s * o.extents, rtol=1e-6)
        scale = np.linalg.norm(s["size"])
        resid = s["points"] - (scale * s["nocs"] @ s["R"].T + s["t"])
        assert np.abs(resid).max() < 1.5e-3  # 8-bit NOCS and mm depth
        mp = s["model_points"]
        np.testing.assert_allclose((mp.max(0) - mp.min(0)) * scale, s["size"], rtol=0.03)


def test_seeded_sampling_repeats_and_pads_by_repetition(data):
    root, frames = data
    ix = open_dataset(root / "nf")
    ds = InstanceDataset(ix, n_points=1024, n_model_points=0, seed=3)
    same = InstanceDataset(open_dataset(root / "nf"), n_points=1024, n_model_points=0, seed=3)
    other = InstanceDataset(ix, n_points=1024, n_model_points=0, seed=4)
    for i in range(len(ds)):
        assert ds[i]["points"].tobytes() == ds[i]["points"].tobytes() == same[i]["points"].tobytes()
        assert ds[i]["points"].tobytes() != other[i]["points"].tobytes()
    e0 = ds[0]["points"].copy()
    ds.set_epoch(1)
    assert ds[0]["points"].tobytes() != e0.tobytes()
    ds.set_epoch(0)
    assert ds[0]["points"].tobytes() == e0.tobytes()
    # enough pixels: 1024 distinct ones; short (the mug, 2997 px < 4096): each pixel 1-2 times
    assert len(np.unique(ds[0]["points"], axis=0)) == 1024
    big = InstanceDataset(ix, n_points=4096, n_model_points=0)
    mug = big[2]
    assert mug["inst_id"] == 3 and frames[0].pixels[3] < 4096
    _, counts = np.unique(mug["points"], axis=0, return_counts=True)
    assert len(counts) == frames[0].pixels[3] and set(counts) == {1, 2}


def test_instance_cache_is_reused_and_invalidated(data, tmp_path, monkeypatch):
    root, _ = data
    cache = tmp_path / "cache"
    kw = dict(n_model_points=64, cache_dir=cache, frames_per_shard=2)
    first = InstanceDataset(open_dataset(root / "nf"), **kw)
    assert len(list((cache / "shards").glob("*/header.json"))) == 2  # 4 frames, 2 per shard
    assert list((cache / "indexes").glob("*.json")) and not list(cache.rglob("*.tmp"))
    reads = []
    real_read = DatasetIndex.read
    monkeypatch.setattr(DatasetIndex, "read", lambda self, i, **k: reads.append(i) or real_read(self, i, **k))
    again = InstanceDataset(open_dataset(root / "nf"), **kw)
    assert reads == [] and again.stats() == first.stats()
    for i in range(len(first)):
        a, b = first[i], again[i]
        assert all(np.array_equal(a[k], b[k]) for k in ("points", "nocs", "R", "t", "size", "model_points"))
        assert type(b["points"]) is np.ndarray  # a copy, not a view of the memory map
    uncached = InstanceDataset(open_dataset(root / "nf"), n_model_points=64)
    assert all(np.array_equal(uncached[i]["points"], first[i]["points"]) for i in range(len(first)))
    reads.clear()
    color = root / "nf" / "train" / "00000" / "0002_color.png"
    st = color.stat()
    os.utime(color, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    InstanceDataset(open_dataset(root / "nf"), **kw)
    assert reads == [2, 3]  # only the shard of the changed frame is extracted again
    labels = first.labels()
    assert labels["cls_id"].tolist() == [int(first[i]["cls_id"]) for i in range(len(first))]
    np.testing.assert_allclose(labels["size"], np.stack([first[i]["size"] for i in range(len(first))]), rtol=1e-6)
    assert [tuple(x) for x in first.items] == [(0, 0), (0, 1), (0, 2), (2, 0)]
    assert first.frame_instances(2).instances[0].label.inst_id == 1


def test_weighted_mixing_draws_sources_in_ratio(data):
    root, _ = data
    ds, factory = build_dataset([{"layout": "nocsforge", "root": root / "nf", "weight": 1.0},
                                 SourceConfig(layout="camera25", root=root / "cam", split="train", weight=3.0)],
                                n_points=64, n_model_points=0)
    sizes = [len(d) for d in ds.datasets]
    assert sizes == [4, 3]
    n = 20000
    draws = list(factory(n))
    share = np.mean([ds.source_of(i) for i in draws])
    sigma = np.sqrt(0.75 * 0.25 / n)
    assert abs(share - 0.75) < 4 * sigma, share
    # within a source every item is equally likely (chi-square-free check: +-5 sigma each)
    counts = np.bincount(draws, minlength=len(ds))
    expect = np.array([0.25 / 4] * 4 + [0.75 / 3] * 3) * n
    assert np.all(np.abs(counts - expect) < 5 * np.sqrt(expect))
    assert list(factory(100)) == list(factory(100)) != list(factory(100, epoch=1))
    r0, r1 = list(factory(50, rank=0, world_size=2)), list(factory(50, rank=1, world_size=2))
    both = torch.multinomial(factory.weights, 100, True, generator=factory(50, world_size=2).generator).tolist()
    assert r0 == both[0::2] and r1 == both[1::2]


def test_collate_batches_and_errors(data):
    root, _ = data
    ds, factory = build_dataset([{"root": root / "nf"}], n_points=128, n_model_points=32, with_rgb=True, crop_size=64)
    loader = DataLoader(ds, batch_size=4, sampler=factory(8), collate_fn=collate)
    batch = next(iter(loader))
    assert batch["points"].shape == (4, 128, 3) and batch["points"].dtype == torch.float32
    assert batch["model_points"].shape == (4, 32, 3) and batch["R"].shape == (4, 3, 3)
    assert batch["cls_id"].dtype == torch.int64 and batch["handle_visible"].dtype == torch.bool
    assert batch["rgb"].shape == (4, 3, 64, 64) and 0 <= batch["rgb"].min() and batch["rgb"].max() <= 1
    assert batch["choose"].shape == (4, 128) and int(batch["choose"].max()) < 64 * 64
    assert isinstance(batch["frame_id"], list) and batch["inst_id"].shape == (4,)
    for b in range(4):  # the chosen crop pixels lie on the instance mask
        assert batch["mask"][b].flatten()[batch["choose"][b]].float().mean() > 0.95
    s0, s1 = ds[0], dict(ds[1])
    s1["points"] = s1["points"][:10]
    with pytest.raises(ValueError, match="key 'points' is float32\\(10, 3\\) in sample 1"):
        collate([s0, s1])
    del s1["points"]
    with pytest.raises(ValueError, match="sample 1 has keys"):
        collate([s0, s1])


def test_rgb_crop_matches_the_image(data):
    root, frames = data
    ds = InstanceDataset(open_dataset(root / "nf"), n_points=512, n_model_points=0, with_rgb=True, crop_size=96)
    s = ds[0]
    y0, x0, y1, x1 = s["crop_box"]
    a = (y1 - y0) / 96  # image pixels per crop pixel
    ch = s["choose"]
    r, c = ch // 96, ch % 96
    img_r = np.clip(np.floor(y0 + (r + 0.5) * a), 0, 479).astype(int)
    img_c = np.clip(np.floor(x0 + (c + 0.5) * a), 0, 639).astype(int)
    want = frames[0].rgb[img_r, img_c].astype(np.float32) / 255
    got = s["rgb"][:, r, c].T
    assert np.median(np.abs(got - want)) < 0.02


def test_source_config_validation(data, tmp_path):
    root, _ = data
    with pytest.raises(ValidationError, match="wieght"):
        SourceConfig.model_validate({"root": root, "wieght": 2})
    with pytest.raises(ValidationError, match="greater than 0"):
        SourceConfig(root=root, weight=0)
    with pytest.raises(ValidationError, match="depth"):
        SourceConfig(root=root, depth="fused")
    empty = tmp_path / "empty"
    write_nocsforge_dataset(empty, {"train": [filter_frames()[3]]})
    with pytest.raises(ValueError, match="has no usable instances"):
        build_dataset([{"root": root / "nf"}, {"root": empty}])
    assert len(build_dataset([SourceConfig(root=root / "nf", max_frames=1)], n_model_points=0)[0]) == 3
