"""A scene with its own category set: folders named after the set's categories, the set's ids
in the files, the set written into the dataset and read back; the clear errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from datagen.config import load_scene, scene_from_dict, scene_to_dict
from datagen.generate import generate
from datagen.inspect import inspect_dataset
from nocsforge_core.camera25 import read_meta
from nocsforge_core.category_set import load_category_set
from nocsforge_core.errors import ConfigError
from nocsforge_readers import open_dataset
from nocsforge_testing.category_fixtures import kitchen_scene, write_kitchen


@pytest.fixture(scope="module")
def kitchen(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitchen")
    meshes, set_file = write_kitchen(root, per_category=2)
    cfg = scene_from_dict(kitchen_scene(meshes, set_file))
    out = root / "data"
    generate(cfg, out, frames=3, val_frames=0, seed=1, progress=False, preview=False, log=lambda *a: None)
    return cfg, out, load_category_set(set_file)


def test_the_scene_reads_the_set_and_weights_all_its_categories(kitchen):
    cfg, _, cats = kitchen
    assert cfg.category_set == cats and cfg.category_set.names == ("teapot", "shoe", "box")
    assert cfg.objects.categories == {"teapot": 1.0, "shoe": 1.0, "box": 1.0}
    again = scene_from_dict(scene_to_dict(cfg))  # the manifest's form reads back
    assert again == cfg


def test_the_dataset_holds_the_set_and_its_ids(kitchen):
    _, out, cats = kitchen
    assert load_category_set(out / "categories.yaml") == cats
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["categories"] == {"file": "categories.yaml", "name": "kitchen", "digest": cats.digest,
                                      "names": ["teapot", "shoe", "box"]}
    seen = set()
    for meta in sorted(out.glob("train/*/*_meta.txt")):
        for m in read_meta(meta):
            c = cats.by_id[m.cls_id]
            assert m.synset == c.file_synset and m.model_id.startswith(c.name)
            seen.add(c.name)
    assert len(seen) >= 2
    report = inspect_dataset(out)
    assert report.ok, report.failures
    assert report.categories == cats and all(name in report.text() for name in seen)


def test_readers_know_what_the_ids_mean(kitchen):
    _, out, cats = kitchen
    index = open_dataset(out, split="train")
    assert index.categories == cats
    frame = index.read(0)
    assert frame.instances and {i.cls_id for i in frame.instances} <= {1, 2, 3}


def test_a_changed_set_file_is_refused_by_the_reader(kitchen, tmp_path):
    import shutil

    _, out, _ = kitchen
    copy = tmp_path / "d"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns(".cache"))
    text = (copy / "categories.yaml").read_text().replace("teapot", "kettle")
    (copy / "categories.yaml").write_text(text)
    with pytest.raises(ValueError, match="not the category set"):
        open_dataset(copy, split="train")


def test_a_category_without_builtin_meshes_or_folder_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"\['box', 'cup', 'remote'.*no built-in meshes"):
        scene_from_dict({"category_set": "housecat6d"})
    cfg = scene_from_dict({"category_set": "housecat6d", "objects": {"categories": {"bottle": 1, "can": 2}}})
    assert cfg.category_set.by_name["can"].id == 3
    with pytest.raises(ConfigError, match="objects.categories: unknown categories \\['mug'\\]"):
        scene_from_dict({"category_set": "housecat6d", "objects": {"categories": {"mug": 1}}})
    with pytest.raises(ConfigError, match="category_set.*not a built-in set"):
        scene_from_dict({"category_set": str(tmp_path / "missing.yaml")})


def test_builtin_meshes_take_the_sets_ids(tmp_path):
    cfg = scene_from_dict({"category_set": "housecat6d", "objects": {"categories": {"can": 1}, "distractors": [0, 0]},
                           "camera": {"width": 160, "height": 120}})
    from datagen.assets.library import AssetLibrary

    lib = AssetLibrary(cfg)
    model = lib.model(lib.model_ids("can", "train")[0])
    assert (model.cls_id, model.synset) == (3, "02946921")  # HouseCat6D's can, NOCS's synset
    assert lib.model_ids("cup", "train") == ()


def test_the_camera25_layout_is_refused_for_another_set(tmp_path):
    meshes, set_file = write_kitchen(tmp_path)
    cfg = scene_from_dict(kitchen_scene(meshes, set_file))
    with pytest.raises(ValueError, match="camera25.*category set 'kitchen'"):
        generate(cfg, tmp_path / "o", frames=1, layout="camera25", progress=False, log=lambda *a: None)
    assert not (tmp_path / "o").exists()


def test_the_default_scene_is_the_nocs_set():
    cfg = load_scene()
    assert cfg.category_set.name == "nocs" and "category_set" not in scene_to_dict(cfg)
    assert np.array_equal(cfg.category_set.symmetry_table[0, :8], [0, 1, 1, 0, 1, 0, 1, 0])


def test_assets_cards_of_a_folder_under_a_set(tmp_path):
    from datagen.assets_audit import audit

    meshes, set_file = write_kitchen(tmp_path)
    logged = []
    records = audit(str(meshes), tmp_path / "audit", cache_dir=tmp_path / "cache", log=logged.append,
                    categories=str(set_file))
    assert sorted((r["category"], r["cls_id"]) for r in records) == [("box", 3), ("shoe", 2), ("teapot", 1)]
    assert all(r["skipped"] is None and r["category_set"] == "kitchen" for r in records)
    assert not any("not used" in line for line in logged)
    # without the set the same folder's sub-folders are no category: named in one warning
    audit(str(meshes), tmp_path / "audit2", cache_dir=tmp_path / "cache", log=logged.append)
    assert any("named after no category" in line and "category_set" in line for line in logged)
