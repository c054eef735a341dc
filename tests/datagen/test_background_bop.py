"""BOP scenes as backgrounds (datagen.assets.background_bop): each frame's own cam_K and depth
scale, the scene's objects kept as clutter (masks and poses known, composed into the frame as
distractors) or masked out (inpainted away)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from datagen.assets.background_folders import BackgroundFolderConfig, BackgroundLibrary, detect_background_layout
from datagen.compose import compose
from datagen.config import SceneConfig
from datagen.render import RenderOut
from datagen.sample import FrameSpec, LightSpec, ObjectSpec
from nocsforge_core.categories import CAMERA_K
from nocsforge_core.geometry import back_project
from nocsforge_testing.bop_data import tilt_table, write_bop_dataset
from nocsforge_testing.synthetic_data import demo_objects, render_frame

K_HALF = np.array([[CAMERA_K[0, 0] / 2, 0, 159.5], [0, CAMERA_K[1, 1] / 2, 119.5], [0, 0, 1.0]])
EXACT = SceneConfig(harmonize={"enabled": False})


@pytest.fixture(scope="module")
def bop(tmp_path_factory):
    frames = [render_frame(demo_objects(v), K=K_HALF, width=320, height=240) for v in range(2)]
    root = tmp_path_factory.mktemp("bopbg") / "ycbv_like"
    write_bop_dataset(root, frames, write_map=False)  # a background needs no category map
    return root, frames


def test_bop_frames_load_with_their_camera_depth_scale_and_clutter(bop):
    root, frames = bop
    assert detect_background_layout(root) == "bop"
    lib = BackgroundLibrary([BackgroundFolderConfig(path=str(root))])
    ids = lib.ids("train")
    assert ids == ["ycbv_like-test-000001-000000", "ycbv_like-test-000001-000001"] == lib.ids("val")
    for bg_id, fr in zip(ids, frames):
        bg = lib.load(bg_id)
        np.testing.assert_array_equal(bg.K, K_HALF)
        assert np.abs(bg.depth - fr.depth_m).max() <= 0.05e-3 + 1e-7  # depth PNG x 0.1 mm
        np.testing.assert_array_equal(bg.rgb, fr.rgb)
        clutter = bg.info["clutter"]
        assert len(clutter) == 4 and bg.info["depth_unit_m"] == pytest.approx(1e-4)
        for c in clutter:
            o = next(o for o in fr.objects if (fr.mask == o.inst_id).sum() == c["mask"].sum())
            np.testing.assert_array_equal(c["mask"], fr.mask == o.inst_id)
            # the pose in the model's own box frame: back-projected pixels land inside its box
            pts, _ = back_project(bg.depth, bg.K, c["mask"])
            X = (pts - c["t"]) @ c["R"] / c["s"]
            assert (np.abs(X) <= c["nocs_extents"] / 2 * 1.02 + 1e-3).all(1).mean() > 0.99
            assert c["s"] == pytest.approx(o.s, rel=1e-6)


def test_mask_out_inpaints_the_objects_away(bop):
    root, frames = bop
    lib = BackgroundLibrary([BackgroundFolderConfig(path=str(root), layout="bop", bop_objects="mask_out")])
    bg = lib.load(lib.ids("train")[0])
    objects = frames[0].mask != 255
    assert "clutter" not in bg.info
    # the objects stood 0.7-1.1 m away in front of the 1.5 m plane: their pixels now read the plane
    assert np.median(np.abs(bg.depth[objects] - 1.5)) < 0.02
    assert lib.content_key(lib.ids("train")[0]) != BackgroundLibrary(
        [BackgroundFolderConfig(path=str(root))]).content_key(lib.ids("train")[0])
    grown = cv2.dilate(objects.astype(np.uint8), np.ones((21, 21), np.uint8)).astype(bool)
    np.testing.assert_array_equal(bg.rgb[~grown], frames[0].rgb[~grown])  # only the objects change
    assert not np.array_equal(bg.rgb[objects], frames[0].rgb[objects])


def test_compose_keeps_bop_clutter_as_distractors_where_visible(bop):
    root, frames = bop
    lib = BackgroundLibrary([BackgroundFolderConfig(path=str(root))])
    bg = lib.load(lib.ids("train")[0])
    H, W = bg.depth.shape
    # one rendered object: a square patch at 0.5 m over the left half of the image
    inst = np.zeros((H, W), np.uint8)
    inst[:, : W // 2] = 1
    depth = np.where(inst > 0, 0.5, 0.0).astype(np.float32)
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[inst > 0] = [200, 10, 10, 255]
    out = RenderOut(rgba, depth, inst, np.zeros((H, W), bool))
    obj = ObjectSpec(1, "box", "can", 4, "02946921", np.eye(3), np.array([0.0, 0.0, 0.5]), 0.2,
                     np.ones(3) / np.sqrt(3))
    spec = FrameSpec("train", 0, 0, 0, bg.bg_id, [obj], [LightSpec("directional", np.ones(3), 3.0, np.zeros(3),
                                                                    np.array([0.0, 0.6, 0.8]))], 0.3)
    frame = compose(bg, out, spec, EXACT)
    assert (frame.mask[:, : W // 2] == 1).all()
    clutter = [i for i in frame.instances if i.cls_id == 0]
    assert clutter and all(i.inst_id >= 250 and i.model_id.startswith("bop-ycbv_like-obj_") for i in clutter)
    right = frames[0].mask[:, W // 2:]
    for c in clutter:
        m = frame.mask == c.inst_id
        assert m.sum() == c.visible_pixels and not m[:, : W // 2].any()
    # every real object pixel to the right of the patch is a known distractor now
    assert ((frame.mask[:, W // 2:] != 255) == (right != 255)).all()
    assert sorted(set(np.unique(frame.mask)) - {255}) == sorted([1] + [c.inst_id for c in clutter])


@pytest.mark.slow
@pytest.mark.integration
def test_generate_over_bop_backgrounds_passes_inspect(tmp_path):
    """A run over a BOP scene (a table seen from above): its objects become distractors with
    meta lines and models, so every mask id has its meta line (nocsforge inspect)."""
    from datagen.config import scene_from_dict
    from datagen.generate import generate
    from datagen.inspect import inspect_dataset

    frames = [tilt_table(render_frame(demo_objects(v))) for v in range(2)]
    write_bop_dataset(tmp_path / "bop", frames, write_map=False)
    cfg = scene_from_dict({"objects": {"count": [1, 2], "distractors": [0, 0]},
                           "backgrounds": {"source": "folders", "folders": [{"path": str(tmp_path / "bop")}]}}, "bop")
    summary = generate(cfg, tmp_path / "out", frames=2, val_frames=0, progress=False, preview=False, log=lambda *_: None)
    assert summary.written == 2
    report = inspect_dataset(tmp_path / "out")
    assert report.ok, report.text()
    metas = [p.read_text() for p in sorted((tmp_path / "out" / "train").rglob("*_meta.txt"))]
    assert any(" 00000000 bop-bop-obj_" in m for m in metas)
    assert any((tmp_path / "out" / "obj_models" / "train" / "00000000").glob("bop-bop-obj_*/model.obj"))
