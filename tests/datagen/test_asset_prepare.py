"""Asset preparation ahead of frames (datagen.assets.prepare), the mesh cache of the built-in
pools, the sparse coord encoder and the benchmark's profile option."""
from __future__ import annotations

import importlib.util
import pstats
from pathlib import Path

import numpy as np
import pytest

from datagen.assets import procedural_backgrounds as pb
from datagen.assets import procedural_meshes as pm
from datagen.assets.cache import DiskCache
from datagen.assets.library import AssetLibrary
from datagen.assets.prepare import pending_jobs, prepare_assets
from datagen.assets.sources import BuiltinMeshes
from datagen.config import load_scene
from datagen.write import coord_image, write_model
from nocsforge_core.camera25 import encode_coord, model_dir


@pytest.fixture
def tiny_pools(monkeypatch):
    """Built-in pools of 2 train + 1 val meshes per category and 2 + 1 backgrounds."""
    monkeypatch.setattr(pm, "POOL_SIZES", {c: {"train": 2, "val": 1} for c in pm.POOL_SIZES})
    monkeypatch.setattr(pb, "POOL_SIZES", {"train": 2, "val": 1})


def _same_model(a, b) -> None:
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.mesh.visual.vertex_colors, b.mesh.visual.vertex_colors)
    assert np.array_equal(a.mesh.vertex_normals, b.mesh.vertex_normals)
    assert (a.handle_faces is None) == (b.handle_faces is None)
    if a.handle_faces is not None:
        assert np.array_equal(a.handle_faces, b.handle_faces)
    assert (a.model_id, a.category, a.cls_id, a.synset, a.source) == (b.model_id, b.category, b.cls_id, b.synset, b.source)


@pytest.mark.parametrize("model_id", ["nf-mug-train-0003", "nf-distractor-val-0001", "nf-laptop-train-0000"])
def test_cached_builtin_mesh_is_the_fresh_one(tmp_path, model_id):
    src = BuiltinMeshes(DiskCache(tmp_path, "meshes"))
    made = src.load(model_id)  # a miss: built and stored
    again = src.load(model_id)  # a hit
    assert (src.cache.misses, src.cache.hits) == (1, 1)
    fresh = BuiltinMeshes().load(model_id)
    _same_model(made, fresh)
    _same_model(again, fresh)
    obj = fresh.mesh.export(file_type="obj", include_normals=False, include_texture=False)
    assert src.obj_text(model_id) == (obj.decode() if isinstance(obj, bytes) else obj)
    assert BuiltinMeshes().obj_text(model_id) is None
    assert src.obj_text(model_id + "~0000000001") is None  # deformed instances are never cached


def test_write_model_uses_the_prepared_obj_text(tmp_path):
    model = BuiltinMeshes().load("nf-can-train-0001")
    write_model(tmp_path / "a", "train", model)
    write_model(tmp_path / "b", "train", model, obj_text="o prepared\n")
    d = model_dir(tmp_path / "b", "train", model.synset, model.model_id)
    assert (d / "model.obj").read_text() == "o prepared\n"
    assert (d / "bbox.txt").read_text() == (model_dir(tmp_path / "a", "train", model.synset, model.model_id) / "bbox.txt").read_text()


def test_coord_image_is_encode_coord():
    rng = np.random.default_rng(0)
    nocs = rng.uniform(-0.6, 0.6, (48, 64, 3)).astype(np.float32)
    nocs[3, 4] = (0.5 - 0.5 / 255, -0.5 + 0.5 / 255, 0.0)  # on rounding boundaries
    valid = rng.uniform(size=(48, 64)) < 0.2
    assert np.array_equal(coord_image(nocs, valid), encode_coord(nocs, valid))
    assert np.array_equal(coord_image(nocs, np.zeros_like(valid)), np.zeros((48, 64, 3), np.uint8))


@pytest.mark.slow
def test_preparation_happens_once_and_is_reused(tmp_path, tiny_pools, monkeypatch):
    cfg = load_scene()
    lib = AssetLibrary(cfg, cache_dir=tmp_path / "cache")
    jobs, present = pending_jobs(lib)
    n_meshes = 3 * (len(pm.POOL_SIZES) if cfg.objects.distractors[1] > 0 else len(pm.POOL_SIZES) - 1)
    assert present == 0 and len(jobs) == 3 + n_meshes
    first = prepare_assets(lib, workers=1, progress=False, log=lambda s: None)
    assert first.made + first.unusable == len(jobs) and first.present == 0
    # A new library (another process, a later run) finds everything ready ...
    later = AssetLibrary(cfg, cache_dir=tmp_path / "cache")
    second = prepare_assets(later, workers=1, progress=False, log=lambda s: None)
    assert (second.made, second.present) == (0, len(jobs))

    # ... and frames build nothing: meshes and backgrounds come from the cache.
    def no_building(*args, **kwargs):
        raise AssertionError("built during a frame although prepared")

    monkeypatch.setattr(pm, "builtin_model", no_building)
    monkeypatch.setattr(pb, "builtin_background", no_building)
    mugs, backgrounds = later.model_ids("mug", "train"), later.background_ids("train")
    assert mugs and backgrounds
    for mid in mugs:
        assert later.model(mid).category == "mug"
    for bg in backgrounds:
        later.background(bg)
    assert later.meshes.cache.hits == 2


def test_no_cache_means_nothing_to_prepare():
    lib = AssetLibrary(load_scene(), cache_dir=None)
    rep = prepare_assets(lib, workers=2, progress=False, log=lambda s: None)
    assert (rep.made, rep.present, rep.unusable) == (0, 0, 0)


@pytest.mark.slow
def test_benchmark_profile_writes_a_readable_file(tmp_path, tiny_pools, capsys):
    spec = importlib.util.spec_from_file_location("bench_generate", Path(__file__).parents[2] / "benchmarks" / "generate.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    path = tmp_path / "prof" / "worker.pstats"
    bench.profile_worker(load_scene(), tmp_path / "cache", 1, tmp_path / "out", path, top=5)
    stats = pstats.Stats(str(path))
    assert any(fn[2] == "sample_frame" for fn in stats.stats)  # (file, line, name) keys
    assert "profile of one worker" in capsys.readouterr().out


@pytest.mark.parametrize("level", [0, 1, 3, 9])
def test_png_settings_decode_to_the_same_arrays(level):
    import cv2

    from datagen.write import png_params

    rng = np.random.default_rng(level)
    images = [rng.integers(0, 256, (40, 56, 3), dtype=np.uint8),
              np.where(rng.uniform(size=(40, 56)) < 0.3, rng.integers(300, 5000, (40, 56)), 0).astype(np.uint16),
              np.full((40, 56), 255, np.uint8)]
    for img in images:
        ok, buf = cv2.imencode(".png", img, png_params(level))
        assert ok and np.array_equal(cv2.imdecode(buf, cv2.IMREAD_UNCHANGED), img)
