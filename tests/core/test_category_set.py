"""Category sets as data (nocsforge_core.category_set) and the rotation error under a symmetry
group (nocsforge_core.symmetry), against hand-computed cases."""
from __future__ import annotations

import numpy as np
import pytest

from nocsforge_core import categories
from nocsforge_core.category_set import BUILTIN_SETS, CategorySet, category_set_from_dict, load_category_set
from nocsforge_core.errors import ConfigError
from nocsforge_core.symmetry import Symmetry, axis_angle, rotation_error_deg


def rot(axis, deg):
    return axis_angle(axis, np.radians(deg))


def err(sym: Symmetry, R1, R2, visible=True) -> float:
    continuous, elements = sym.group(visible)
    return float(rotation_error_deg(R1[None], R2[None], continuous, elements)[0])


def test_the_nocs_set_is_the_six_categories_of_before():
    s = load_category_set("nocs")
    assert s.names == ("bottle", "bowl", "camera", "can", "laptop", "mug") == categories.CATEGORY_NAMES
    old = {1: ("02876657", True, (0.16, 0.32)), 2: ("02880940", True, (0.13, 0.24)),
           3: ("02942699", False, (0.12, 0.20)), 4: ("02946921", True, (0.12, 0.20)),
           5: ("03642806", False, (0.30, 0.48)), 6: ("03797390", False, (0.12, 0.18))}
    for c in categories.CATEGORIES:
        assert (c.synset, c.symmetric, c.diagonal_range_m) == old[c.cls_id]
    assert categories.MUG_ID == 6 and categories.SYMMETRIC_IDS == {1, 2, 4}
    assert s.part_ids == {6: "handle"}


@pytest.mark.parametrize("name", BUILTIN_SETS)
def test_builtin_sets_load_and_round_trip(name, tmp_path):
    s = load_category_set(name)
    p = tmp_path / "set.yaml"
    p.write_text(s.to_yaml())
    again = load_category_set(p)
    assert again == s and again.digest == s.digest


def test_housecat6d_has_its_ten_categories_in_order():
    s = load_category_set("housecat6d")
    assert s.names == ("box", "bottle", "can", "cup", "remote", "teapot", "cutlery", "glass", "shoe", "tube")
    assert [c.id for c in s.categories] == list(range(1, 11))
    assert s.is_symmetric(s.by_name["glass"].id) and not s.is_symmetric(s.by_name["shoe"].id)
    assert s.is_symmetric(s.by_name["cup"].id, False) and not s.is_symmetric(s.by_name["cup"].id, True)
    assert len(s.group(s.by_name["box"].id)[1]) == 4  # half turns about x, y and z


def test_group_sizes_of_the_boxes_set():
    s = load_category_set("boxes")
    assert [len(s.group(c.id)[1]) for c in s.categories] == [4, 8, 2]
    assert [s.group(c.id)[0] for c in s.categories] == [False, False, True]


@pytest.mark.parametrize("sym, R1, R2, want", [
    (Symmetry(kind="none"), rot((0, 1, 0), 30), np.eye(3), 30.0),
    (Symmetry(kind="continuous_y"), rot((0, 1, 0), 130), np.eye(3), 0.0),
    (Symmetry(kind="continuous_y"), rot((1, 0, 0), 20) @ rot((0, 1, 0), 77), np.eye(3), 20.0),
    (Symmetry(kind="nfold_y", n=4), rot((0, 1, 0), 100), np.eye(3), 10.0),   # |100 - 90|
    (Symmetry(kind="nfold_y", n=3), rot((0, 1, 0), -100), np.eye(3), 20.0),  # |-100 + 120|
    (Symmetry(kind="discrete", axes=[{"axis": (1, 0, 0), "order": 2}, {"axis": (0, 1, 0), "order": 2}]),
     rot((0, 0, 1), 178), np.eye(3), 2.0),                                   # half turn about z is in D2
    (Symmetry(kind="discrete", axes=[{"axis": (1, 0, 0), "order": 2}]), rot((0, 0, 1), 178), np.eye(3), 178.0),
    (Symmetry(kind="continuous_y", axes=[{"axis": (1, 0, 0), "order": 2}]), rot((1, 0, 0), 179), np.eye(3), 1.0),
    (Symmetry(kind="continuous_y"), rot((1, 0, 0), 179), np.eye(3), 179.0),
    # ground truth not the identity: the group acts in the object's (NOCS) frame
    (Symmetry(kind="nfold_y", n=2), rot((0, 0, 1), 40) @ rot((0, 1, 0), 183), rot((0, 0, 1), 40), 3.0),
])
def test_rotation_error_is_the_minimum_over_the_group(sym, R1, R2, want):
    assert err(sym, R1, R2) == pytest.approx(want, abs=1e-6)


def test_the_mug_rule_is_continuous_only_with_the_part_hidden():
    sym = Symmetry(kind="mug_rule", part="handle")
    R1 = rot((0, 1, 0), 60)
    assert err(sym, R1, np.eye(3), visible=True) == pytest.approx(60.0)
    assert err(sym, R1, np.eye(3), visible=False) == pytest.approx(0.0, abs=1e-6)


def test_bop_style_rotation_matrices_generate_their_group():
    # BOP symmetries_discrete list the non-identity elements (here: a box's three half turns,
    # printed to 6 digits as the toolkit writes them)
    half = [np.round(rot(a, 180), 6).tolist() for a in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
    sym = Symmetry(kind="discrete", rotations=half)
    assert len(sym.group()[1]) == 4
    assert err(sym, rot((0, 1, 0), 181), np.eye(3)) == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("data, needle", [
    ({"kind": "nfold_y"}, "needs n"),
    ({"kind": "discrete"}, "needs rotations"),
    ({"kind": "discrete", "rotations": [np.diag([1, 1, -1]).tolist()]}, "not a rotation"),
    ({"kind": "discrete", "rotations": [rot((0, 1, 0), 57.29578).tolist()]}, "more than 120"),
    ({"kind": "continuous_y", "axes": [{"axis": (0, 0, 1), "order": 4}]}, "keep the y axis"),
    ({"kind": "spiral"}, "kind"),
])
def test_bad_symmetries_are_refused_naming_the_problem(data, needle):
    with pytest.raises(ConfigError, match=needle):
        category_set_from_dict({"categories": [{"name": "thing", "id": 1, "symmetry": data}]}, "set.yaml")


@pytest.mark.parametrize("cats, needle", [
    ([{"name": "a", "id": 2}], "1..N"),
    ([{"name": "a", "id": 1}, {"name": "a", "id": 2}], "repeated"),
    ([{"name": "distractor", "id": 1}], "distractor"),
    ([{"name": "Big Box", "id": 1}], "folder name"),
    ([{"name": "a", "id": 1, "colour": "red"}], "colour"),
    ([{"name": "a", "id": 1, "synset": "123"}], "8 digits"),
])
def test_bad_sets_are_refused_naming_the_key(cats, needle):
    with pytest.raises(ConfigError, match=needle) as e:
        category_set_from_dict({"categories": cats}, "myset.yaml")
    assert "myset.yaml" in str(e.value)


def test_a_missing_set_file_is_one_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="not a built-in set"):
        load_category_set(tmp_path / "nope.yaml")


def test_a_category_without_synset_gets_a_stable_file_synset():
    s = CategorySet(categories=[{"name": "teapot", "id": 1}, {"name": "shoe", "id": 2}])
    assert [c.file_synset for c in s.categories] == ["90000001", "90000002"]
    assert s.by_synset["90000002"].name == "shoe"
    assert [c.orientation_rule for c in s.categories] == ["resting", "resting"]
