"""The bop layout on BOP datasets the tests write themselves (nocsforge_testing.bop_data): exact
naming and units (mm, depth_scale, 6-digit names), poses converted exactly, depth back-projected
inside mask_visib through the converted pose lands in the NOCS box with the same error as
nocsforge's own labels, symmetries carried into the NOCS frame, cm-scale and off-centre models,
and broken or partial folders refused with one line naming the file."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from nocsforge_core.categories import CAMERA_K
from nocsforge_core.errors import ConfigError
from nocsforge_readers import detect_layout, open_dataset
from nocsforge_readers.instances import extract_instances
from nocsforge_testing.bop_data import write_bop_dataset
from nocsforge_testing.synthetic_data import FixtureObject, demo_objects, render_frame, write_nocsforge_dataset

K_HALF = np.array([[CAMERA_K[0, 0] / 2, 0, 159.5], [0, CAMERA_K[1, 1] / 2, 119.5], [0, 0, 1.0]])
FLIP_X = np.diag([1.0, -1.0, -1.0])  # half turn about NOCS x: a prism's two equal ends swap


@pytest.fixture(scope="module")
def frames():
    return [render_frame(demo_objects(v), K=K_HALF, width=320, height=240) for v in range(2)]


def _write(root: Path, frames, **kw) -> Path:
    write_bop_dataset(root, frames, **kw)
    return root


def _match(lab, fr):
    """The fixture object of a read instance (annotation order = fixture order)."""
    return next(o for o in fr.objects if o.model_id == {"obj_000001": "bottle_a", "obj_000002": "camera_a",
                                                         "obj_000004": "mug_a"}[lab.model_id])


@pytest.mark.parametrize("unit", ["mm", "cm"])
def test_bop_poses_convert_exactly_to_nocs_poses(tmp_path, frames, unit):
    """An off-centre model (origin 30, -20, 15 mm from its box centre), in mm or cm file units:
    every converted pose is the fixture's (camera: exactly; the symmetric bottle / mug up to
    the half turn that swaps their equal ends), with its size, extents, K and depth."""
    root = _write(tmp_path / "ds", frames, unit=unit)
    assert detect_layout(root, "test") == "bop"
    index = open_dataset(root, "auto", "test")
    assert index.layout == "bop" and index.frame_ids == ["test/000001/000000", "test/000001/000001"]
    n = 0
    for i, fr in enumerate(frames):
        rec = index.read(i)
        np.testing.assert_array_equal(rec.K, K_HALF)
        assert np.abs(rec.depth_m - fr.depth_m).max() <= 0.05e-3 + 1e-7  # 0.1 mm steps (depth_scale 0.1)
        assert rec.nocs is None and rec.skipped == []
        assert sorted(lab.cls_id for lab in rec.instances) == [1, 3, 6]  # the distractor box has no label
        for lab in rec.instances:
            o = _match(lab, fr)
            assert lab.source == "bop"
            np.testing.assert_allclose(lab.t, o.t, atol=1e-7)
            assert abs(lab.s - o.s) < 1e-7
            np.testing.assert_allclose(lab.nocs_extents, o.extents, atol=1e-6)
            if lab.cls_id == 3:
                np.testing.assert_allclose(lab.R, o.R, atol=1e-9)
            else:
                assert min(np.abs(lab.R - o.R).max(), np.abs(lab.R - o.R @ FLIP_X).max()) < 1e-9
            assert lab.handle_visible == o.handle_visible  # the mug's from the map
            assert (rec.mask == lab.inst_id).sum() == fr.pixels[o.inst_id]
            n += 1
    assert n == 6
    card = index.model_frame(1).card
    assert card["unit"].startswith(unit) and card["orientation"] == "auto"


def _nocs_error(index, frames, rel_tol=0.0):
    """Per instance: fraction of back-projected points inside the NOCS box (+ a 2 % margin)
    and the median distance of the pose-derived NOCS coordinates from the exact ones."""
    inside, errs = [], []
    for i, fr in enumerate(frames):
        rec = index.read(i)
        got = extract_instances(rec, min_pixels=16)
        for inst in got.instances:
            lab = inst.label
            nocs = (inst.points - lab.t) @ lab.R / lab.s  # the pose defines NOCS (X = s R n + t)
            half = lab.nocs_extents / 2 * 1.02
            inside.append(float((np.abs(nocs) <= half).all(1).mean()))
            pix = inst.pix
            true = fr.nocs[pix[:, 0], pix[:, 1]]
            errs.append(min(np.median(np.linalg.norm(nocs - true, axis=1)),
                            np.median(np.linalg.norm(nocs @ FLIP_X.T - true, axis=1))))
    return np.array(inside), np.array(errs)


def test_depth_inside_mask_visib_back_projects_into_the_nocs_box_as_nocsforge_labels(tmp_path, frames):
    bop = open_dataset(_write(tmp_path / "bop", frames, unit="cm"), "bop", "test")
    ours = open_dataset(write_nocsforge_dataset(tmp_path / "nf", {"val": frames}), "nocsforge", "val")
    in_bop, err_bop = _nocs_error(bop, frames)
    in_nf, err_nf = _nocs_error(ours, frames)
    assert len(err_bop) == len(err_nf) == 6
    assert in_bop.min() > 0.99 and in_nf.min() > 0.99
    # Depth is quantised to 0.1 mm in the BOP copy and to 1 mm in nocsforge's: never worse.
    assert np.median(err_bop) <= np.median(err_nf) + 1e-6, (err_bop, err_nf)
    assert np.median(err_bop) < 5e-3


def test_bop_symmetries_are_carried_into_the_nocs_frame(tmp_path, frames):
    """The bottle's continuous axis (model z through the off-centre origin) becomes NOCS y; a
    laptop box's half turn about model z becomes the half turn about NOCS y, no translation,
    and maps the model's NOCS surface onto itself."""
    objs = demo_objects(0, distractor=False) + [
        FixtureObject(9, 5, "laptop_a", "box", [0.6, 0.3, 0.5], np.eye(3), [0.0, 0.1, 1.1], 0.2)]
    fr = render_frame(objs, K=K_HALF, width=320, height=240)
    root = _write(tmp_path / "sym", [fr])
    index = open_dataset(root, "bop", "test")
    assert index.model_symmetries("obj_000001")["continuous"][0] == pytest.approx([0, 1, 0], abs=1e-9)
    lap = index.model_symmetries("obj_000003")  # laptop_a sorts 3rd: bottle camera laptop mug
    assert lap["continuous"] == [] and len(lap["discrete"]) == 1
    np.testing.assert_allclose(lap["discrete"][0], np.diag([-1.0, 1.0, -1.0, 1.0]), atol=1e-6)  # float32 .ply
    pts = index.model_points("obj_000003", 256)
    moved = pts @ lap["discrete"][0][:3, :3].T + lap["discrete"][0][:3, 3]
    assert np.abs(np.abs(moved).max(0) - np.abs(pts).max(0)).max() < 1e-6
    assert index.model_symmetries("obj_000002") == {"continuous": [], "discrete": []}  # camera: none


def test_model_points_are_the_nocs_model(tmp_path, frames):
    index = open_dataset(_write(tmp_path / "ds", frames, unit="cm"), "bop", "test", cache_dir=tmp_path / "cache")
    pts = index.model_points("obj_000002", 512)  # the camera wedge
    ext = frames[0].objects[1].extents
    np.testing.assert_allclose(pts.max(0) - pts.min(0), ext, atol=0.02)
    assert np.abs(pts).max() <= 0.5 + 1e-6
    again = open_dataset(tmp_path / "ds", "bop", "test", cache_dir=tmp_path / "cache")  # from the model cache
    np.testing.assert_array_equal(again.model_frame(2).R_o, index.model_frame(2).R_o)
    assert any((tmp_path / "cache" / "bop_models").iterdir())


def test_test_targets_bop19_and_gray_images(tmp_path, frames):
    root = _write(tmp_path / "ds", frames, targets=[(1, 1)])
    assert open_dataset(root, "bop", "test").frame_ids == ["test/000001/000001"]
    (root / "nocsforge_bop.yaml").write_text((root / "nocsforge_bop.yaml").read_text() + "targets: all\n")
    sdir = root / "test" / "000001"
    (sdir / "rgb").rename(sdir / "gray")
    index = open_dataset(root, "bop", "test")
    assert len(index) == 2
    rgb = index.read(0).rgb
    assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8


def _one_line(err) -> str:
    """The message: one line, or a config error's (its file on the first line, one per bad key)."""
    msg = str(err.value)
    assert "Traceback" not in msg
    assert "\n" not in msg or (isinstance(err.value, ConfigError) and "nocsforge_bop.yaml" in msg.splitlines()[0])
    return msg


BROKEN = {
    "no scene_gt": (lambda r: os.remove(r / "test/000001/scene_gt.json"), "scene_gt.json: missing"),
    "bad depth_scale": (lambda r: _edit(r / "test/000001/scene_camera.json", lambda d: d["0"].update(depth_scale=-1)),
                        "depth_scale"),
    "bad rotation": (lambda r: _edit(r / "test/000001/scene_gt.json", lambda d: d["0"][0].update(cam_R_m2c=[1] * 9)),
                     "cam_R_m2c is not a rotation"),
    "no mask_visib": (lambda r: shutil.rmtree(r / "test/000001/mask_visib"), "mask_visib: missing"),
    "one mask missing": (lambda r: os.remove(r / "test/000001/mask_visib/000000_000001.png"), "000000_000001.png: missing"),
    "no model": (lambda r: os.remove(r / "models/obj_000002.ply"), "obj_000002.ply: model mesh missing"),
    "bad json": (lambda r: (r / "models/models_info.json").write_text("{"), "models_info.json: not valid JSON"),
    "unknown category": (lambda r: (r / "nocsforge_bop.yaml").write_text("objects:\n  1: {category: teapot}\n"),
                         "teapot"),
    "unknown key": (lambda r: (r / "nocsforge_bop.yaml").write_text("objcts: {}\n"), "objcts"),
    "wrong unit": (lambda r: _edit(r / "models/models_info.json", lambda d: d["1"].update(diameter=3.0)),
                   "set model_unit"),
    "no split": (lambda r: shutil.rmtree(r / "test"), "no BOP split 'test'"),
}


def _edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_bop_folders_fail_with_one_line_naming_the_file(tmp_path, frames, case):
    root = _write(tmp_path / "ds", frames[:1], unit="cm")
    (root / "nocsforge_bop.yaml").write_text((root / "nocsforge_bop.yaml").read_text().replace("auto", "auto", 1))
    breaks, expect = BROKEN[case]
    breaks(root)
    with pytest.raises((ValueError, FileNotFoundError, KeyError)) as err:
        index = open_dataset(root, "bop", "test")
        index.read(0)
    assert expect in _one_line(err)


def test_a_scene_folder_linking_out_of_the_dataset_is_refused(tmp_path, frames):
    root = _write(tmp_path / "ds", frames[:1])
    outside = tmp_path / "elsewhere"
    shutil.move(root / "test" / "000001", outside)
    (root / "test" / "000001").symlink_to(outside)
    with pytest.raises(ValueError, match="outside the dataset"):
        open_dataset(root, "bop", "test")


def test_without_a_category_map_every_object_is_a_distractor(tmp_path, frames, caplog):
    root = _write(tmp_path / "ds", frames[:1], write_map=False)
    index = open_dataset(root, "bop", "test")
    rec = index.read(0)
    assert rec.instances == [] and len(np.unique(rec.mask)) == 5  # four objects + background
    assert "nocsforge_bop.yaml" in caplog.text


def test_builtin_maps_for_ycbv_and_hope_and_a_user_map_on_a_base(tmp_path):
    from nocsforge_readers.bop_format import load_map

    (tmp_path / "ycbv").mkdir()
    m, src = load_map(tmp_path / "ycbv")
    assert src.name == "ycbv.yaml" and m.category_of(13) == "bowl" and m.category_of(14) == "mug"
    assert m.category_of(2) == "distractor" and sorted(m.objects) == [1, 4, 5, 6, 12, 13, 14]
    (tmp_path / "HOPE").mkdir()
    h, _ = load_map(tmp_path / "HOPE")
    assert {o.category for o in h.objects.values()} == {"can", "bottle"} and len(h.objects) == 14
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "nocsforge_bop.yaml").write_text("base: ycbv\nmodel_unit: mm\nobjects:\n  2: {category: can}\n")
    u, src = load_map(tmp_path / "mine")
    assert src.name == "nocsforge_bop.yaml" and u.model_unit == "mm" and u.targets == "bop19"
    assert u.category_of(2) == "can" and u.category_of(13) == "bowl"
