"""Category sets imported from Omni6DPose's obj_meta.json and HouseCat6D's scene meta files
(tiny fixtures written in their formats), and ``nocsforge categories``."""
from __future__ import annotations

import json

import pytest

from nocsforge_core.category_import import from_housecat6d, from_omni6dpose, symmetry_from_omni6dpose
from nocsforge_core.category_set import load_category_set


def _sym(any_=False, x="none", y="none", z="none"):
    return {"any": any_, "x": x, "y": y, "z": z}


def _obj(oid, label, name, sym, dims=(0.08, 0.1, 0.08)):
    return {"object_id": oid, "source": "omniobject3d", "name": oid, "obj_path": f"{oid}/Scan.obj",
            "tag": {"datatype": "train", "sceneChanger": False, "symmetry": sym, "materialOptions": [],
                    "upAxis": ["y"]},
            "class_label": label, "class_name": name, "dimensions": list(dims)}


@pytest.fixture
def obj_meta(tmp_path):
    objs = [_obj("mug_1", 0, "mug", _sym(y="any")), _obj("mug_2", 0, "mug", _sym(y="any")),
            _obj("mug_3", 0, "mug", _sym()),
            _obj("box_1", 1, "Tissue Box", _sym(x="half", y="half", z="half"), (0.2, 0.1, 0.12)),
            _obj("car_1", 2, "toy car", _sym()),
            _obj("ball_1", 3, "ball", _sym(any_=True)),
            _obj("pipe_1", 4, "pipe", _sym(x="any")),
            _obj("tin_1", 5, "tin", _sym(y="quarter"))]
    classes = [{"name": n, "label": k, "instance_ids": [o["object_id"] for o in objs if o["class_label"] == k],
                "stat": {}} for k, n in enumerate(["mug", "Tissue Box", "toy car", "ball", "pipe", "tin"])]
    path = tmp_path / "obj_meta.json"
    path.write_text(json.dumps({"class_list": classes[::-1], "instance_dict": {o["object_id"]: o for o in objs}}))
    return path


def test_omni6dpose_classes_and_symmetries(obj_meta):
    cats, notes = from_omni6dpose(obj_meta)
    assert cats.names == ("mug", "tissue_box", "toy_car", "ball", "pipe", "tin")  # label order, folder names
    assert [c.id for c in cats.categories] == [1, 2, 3, 4, 5, 6]
    kinds = {c.name: c.symmetry.kind for c in cats.categories}
    assert kinds == {"mug": "continuous_y", "tissue_box": "discrete", "toy_car": "none", "ball": "continuous_y",
                     "pipe": "none", "tin": "discrete"}
    assert len(cats.group(2)[1]) == 4 and len(cats.group(6)[1]) == 4  # box: D2; tin: quarter turns about y
    assert any("mug: 1 of 3 objects" in n for n in notes)
    assert any(n.startswith("ball: rotation-invariant") for n in notes)
    assert any(n.startswith("pipe: continuous about x") for n in notes)
    assert cats.by_name["tissue_box"].diagonal_range_m == pytest.approx((0.2538, 0.2538), abs=1e-4)
    assert "id = label + 1" in cats.description


def test_omni6dpose_symmetry_labels_map_to_groups():
    assert symmetry_from_omni6dpose(_sym(y="any", x="half"))[0] == {"kind": "continuous_y",
                                                                     "axes": [{"axis": (1, 0, 0), "order": 2}]}
    sym, note = symmetry_from_omni6dpose(_sym(y="any", z="quarter"))
    assert sym == {"kind": "continuous_y"} and "quarter turn" in note
    with pytest.raises(ValueError, match="none, any, half, quarter"):
        symmetry_from_omni6dpose(_sym(y="sometimes"))


def test_a_bad_omni6dpose_file_is_one_clear_error(tmp_path):
    p = tmp_path / "obj_meta.json"
    p.write_text(json.dumps({"class_list": [{"label": 0}], "instance_dict": {}}))
    with pytest.raises(ValueError, match=r"class_list\[0\] needs 'name'"):
        from_omni6dpose(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        from_omni6dpose(p)


def test_housecat6d_ids_from_the_scene_meta_files(tmp_path):
    for cat in ("cup", "teapot", "bottle"):
        (tmp_path / "obj_models_small_size_final" / cat).mkdir(parents=True)
    (tmp_path / "scene01").mkdir()
    (tmp_path / "scene01" / "meta.txt").write_text("1 4 cup-green_handle\n2 6 teapot-white\n3 2 bottle-beer\n")
    (tmp_path / "val_scene1").mkdir()
    (tmp_path / "val_scene1" / "meta.txt").write_text("1 4 cup-blue\n")
    cats, notes = from_housecat6d(tmp_path)
    assert cats.by_name["cup"].id == 4 and cats.by_name["teapot"].id == 6 and cats.by_name["bottle"].id == 2
    assert cats == load_category_set("housecat6d").model_copy(update={"description": cats.description})
    assert sum("in no meta.txt read" in n for n in notes) == 7
    (tmp_path / "val_scene1" / "meta.txt").write_text("1 5 cup-blue\n")
    with pytest.raises(ValueError, match="'cup' is class 5 here but class 4 in"):
        from_housecat6d(tmp_path)


def test_the_categories_command_imports_and_shows(obj_meta, tmp_path, capsys):
    from nocsforge.cli import main

    out = tmp_path / "omni.yaml"
    assert main(["categories", "import", "omni6dpose", str(obj_meta), "--out", str(out)]) == 0
    assert load_category_set(out).names[0] == "mug"
    assert main(["categories", "import", "omni6dpose", str(obj_meta), "--out", str(out)]) == 2  # not overwritten
    assert "exists" in capsys.readouterr().err
    assert main(["categories", "show", "boxes"]) == 0
    shown = capsys.readouterr().out
    assert "square_box" in shown and "(8 rotations)" in shown
