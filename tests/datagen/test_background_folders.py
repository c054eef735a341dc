"""RGB-D background folders -> Backgrounds: layouts, depth units and formats, intrinsics
files, stable ids, broken frames. Fixtures image a known plane through a known K."""
from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import OpenEXR
import pytest
import yaml
from pydantic import ValidationError

from datagen.assets.background_folders import (
    INTRINSICS_NAMES,
    BackgroundFolderConfig,
    BackgroundLibrary,
    IntrinsicsError,
    detect_background_layout,
    read_depth,
)
from nocsforge_core.geometry import back_project
from nocsforge_core.skips import Skipped

W, H = 80, 60
K = np.array([[100.0, 0.0, 39.5], [0.0, 98.0, 29.5], [0.0, 0.0, 1.0]])
NORMAL = np.array([0.0, -1.0, -0.5]) / np.linalg.norm([0.0, -1.0, -0.5])  # a table seen from above


def plane_depth(offset_m):
    """(H, W) metres of the plane ``NORMAL . X = -offset_m`` (camera frame), z in ~0.6..1.4 m."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    return -offset_m / (rays @ NORMAL)


def plane_residual(depth, offset_m):
    pts, _ = back_project(depth, K)
    return np.abs(pts @ NORMAL + offset_m)


def offset(i):
    return 0.5 + 0.05 * i  # frame i images the plane at this distance


def colour(i):
    """(H, W, 3) RGB: frame index in red, a gradient in green, blue = 7 (BGR order trap)."""
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 10 * i + 5, np.arange(W)[None, :] * 3, 7
    return img


def write_color(path, i):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), colour(i)[:, :, ::-1])  # OpenCV writes BGR


def write_depth_png(path, i, unit=0.001):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.round(plane_depth(offset(i)) / unit).astype(np.uint16))


def write_depth_exr(path, i):
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"Z": plane_depth(offset(i)).astype(np.float32)}).write(str(path))


def intr_dict():
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("rgbd")
    # REAL275-like: scenes of %04d frames, intrinsics.yaml (fx fy cx cy) at the root.
    real = base / "real_train"
    for s, frames in ((1, [0, 1]), (2, [0])):
        for f in frames:
            i = 10 * s + f
            write_color(real / f"scene_{s}" / f"{f:04d}_color.png", i)
            write_depth_png(real / f"scene_{s}" / f"{f:04d}_depth.png", i)
    cv2.imwrite(str(real / "scene_1" / "0000_mask.png"), np.zeros((H, W), np.uint8))  # ignored
    (real / "intrinsics.yaml").write_text(yaml.safe_dump({**intr_dict(), "width": W, "height": H}))
    # paired: *_color / *_depth, EXR depth in metres, intrinsics.json with a nested K.
    paired = base / "paired rec"
    write_color(paired / "a" / "one_color.png", 1)
    write_depth_exr(paired / "a" / "one_depth.exr", 1)
    write_color(paired / "b" / "two_color.png", 2)
    write_depth_png(paired / "b" / "two_depth.png", 2, unit=0.0001)  # 0.1 mm units
    (paired / "intrinsics.json").write_text(json.dumps({"K": K.tolist()}))
    # rgb/ + depth/: camera.yaml with a flat K under "camera"; one frame without depth.
    dirs = base / "dirs"
    for i, stem in enumerate(["000", "001"]):
        write_color(dirs / "rgb" / f"{stem}.png", i)
        write_depth_png(dirs / "depth" / f"{stem}.png", i)
    write_color(dirs / "rgb" / "002.png", 2)
    (dirs / "camera.yaml").write_text(yaml.safe_dump({"camera": {"K": K.ravel().tolist()}}))
    return base


def lib_of(path, **kw):
    return BackgroundLibrary([BackgroundFolderConfig(path=str(path), **kw)])


def test_layouts_are_detected(folders):
    assert detect_background_layout(folders / "real_train") == "real275"
    assert detect_background_layout(folders / "real_train" / "scene_1") == "real275"
    assert detect_background_layout(folders / "paired rec") == "paired"
    assert detect_background_layout(folders / "dirs") == "rgb_depth_dirs"


def test_folders_and_builtin_backgrounds_are_background_sources(folders):
    from datagen.assets.sources import BackgroundSource, BuiltinBackgrounds

    assert isinstance(lib_of(folders / "paired rec"), BackgroundSource)
    builtin = BuiltinBackgrounds(64, 48, K)
    assert isinstance(builtin, BackgroundSource) and builtin.ids("val")[0] == "nf-bg-val-0000"
    assert builtin.content_key("nf-bg-val-0000") != BuiltinBackgrounds(64, 48, 2 * K).content_key("nf-bg-val-0000")


def test_real275_frames_pair_colour_depth_and_intrinsics(folders):
    lib = lib_of(folders / "real_train")
    assert lib.ids("train") == lib.ids("val") == [
        "real_train-scene_1-0000", "real_train-scene_1-0001", "real_train-scene_2-0000"]
    for bg_id, i in zip(lib.ids("train"), (10, 11, 20)):
        bg = lib.load(bg_id)
        assert bg.rgb.dtype == np.uint8 and bg.rgb.shape == (H, W, 3) and bg.size == (W, H)
        np.testing.assert_array_equal(bg.rgb, colour(i))  # RGB order, the right frame
        assert bg.depth.dtype == np.float32 and bg.depth.shape == (H, W)
        np.testing.assert_allclose(bg.K, K)
        assert plane_residual(bg.depth, offset(i)).max() < 1e-3  # mm quantisation, nothing worse
        assert bg.info["intrinsics_file"].endswith("intrinsics.yaml")


def test_exr_and_unit_scaled_png_depth_are_metres(folders):
    lib = lib_of(folders / "paired rec", depth_unit_m=0.0001)
    assert lib.ids("train") == ["paired_rec-a-one", "paired_rec-b-two"]  # sanitised, stable
    exr = lib.load("paired_rec-a-one")
    np.testing.assert_array_equal(exr.depth, plane_depth(offset(1)).astype(np.float32))  # exact
    png = lib.load("paired_rec-b-two")
    assert plane_residual(png.depth, offset(2)).max() < 1e-4  # 0.1 mm units
    np.testing.assert_array_equal(png.rgb, colour(2))
    np.testing.assert_allclose(png.K, K)  # from the nested K of intrinsics.json
    wrong_unit = lib_of(folders / "paired rec").load("paired_rec-b-two")  # default: mm
    np.testing.assert_allclose(wrong_unit.depth, png.depth * 10, rtol=1e-6)


def test_rgb_depth_dirs_match_by_stem_and_count_missing_depth(folders, caplog):
    with caplog.at_level(logging.WARNING):
        lib = lib_of(folders / "dirs", split="val")
    assert any("002.png" in r.getMessage() for r in caplog.records)  # no depth partner: left out
    assert lib.ids("train") == [] and lib.ids("val") == ["dirs-000", "dirs-001"]
    assert dict(lib.report.skipped) == {"unreadable": 1}
    report = lib.validate(["val"])
    assert report.loaded == 2 and dict(report.skipped) == {"unreadable": 1} and report.usable == {"val": 2}
    bg = lib.load("dirs-001")
    np.testing.assert_allclose(bg.K, K)  # flat K under "camera:" in camera.yaml
    assert plane_residual(bg.depth, offset(1)).max() < 1e-3


def test_ids_and_content_keys_are_stable(folders, tmp_path):
    a, b = lib_of(folders / "real_train"), lib_of(folders / "real_train")
    assert a.ids("train") == b.ids("train")
    bg_id = a.ids("train")[0]
    assert a.content_key(bg_id) == b.content_key(bg_id) == a.load(bg_id).info["content_key"]
    assert len({a.content_key(i) for i in a.ids("train")}) == 3
    # Same ids for a copy elsewhere (ids come from the folder name and relative paths) ...
    import shutil
    copy = tmp_path / "real_train"
    shutil.copytree(folders / "real_train", copy)
    c = lib_of(copy)
    assert c.ids("train") == a.ids("train") and c.content_key(bg_id) == a.content_key(bg_id)
    # ... but an edited depth gives a new content key.
    write_depth_png(copy / "scene_1" / "0000_depth.png", 3)
    assert lib_of(copy).content_key(bg_id) != a.content_key(bg_id)


def test_missing_and_malformed_intrinsics_are_clear_errors(tmp_path):
    write_color(tmp_path / "rec" / "rgb" / "0.png", 0)
    write_depth_png(tmp_path / "rec" / "depth" / "0.png", 0)
    with pytest.raises(IntrinsicsError) as e:
        lib_of(tmp_path / "rec")
    msg = str(e.value)
    assert str(tmp_path / "rec" / "rgb") in msg and all(n in msg for n in INTRINSICS_NAMES)
    (tmp_path / "rec" / "intrinsics.yml").write_text("fx: 100\nfy: 98\ncx: 39.5\n")
    with pytest.raises(IntrinsicsError, match=r"intrinsics.yml.*fx, fy, cx, cy or K.*\['cx', 'fx', 'fy'\]"):
        lib_of(tmp_path / "rec")
    (tmp_path / "rec" / "intrinsics.yml").write_text("K: [1, 2, 3]\n")
    with pytest.raises(IntrinsicsError, match="3x3"):
        lib_of(tmp_path / "rec")
    (tmp_path / "rec" / "intrinsics.yml").unlink()
    with pytest.raises(IntrinsicsError, match="does not exist"):
        lib_of(tmp_path / "rec", intrinsics="calib/k.json")
    (tmp_path / "camera.json").write_text(json.dumps(intr_dict()))  # the folder's parent counts
    assert lib_of(tmp_path / "rec").ids("train") == ["rec-0"]
    with pytest.raises(FileNotFoundError, match="no RGB-D frames"):
        lib_of(tmp_path / "rec" / "depth", layout="real275")
    with pytest.raises(ValidationError, match="depth_unit"):
        BackgroundFolderConfig(path="x", depth_unit=0.001)


def test_broken_frames_are_skipped_with_reasons(tmp_path):
    root = tmp_path / "bad"
    write_color(root / "ok_color.png", 0)
    write_depth_png(root / "ok_depth.png", 0)
    (root / "junk_color.png").write_bytes(b"\x89PNG not really")
    write_depth_png(root / "junk_depth.png", 0)
    write_color(root / "small_color.png", 0)
    cv2.imwrite(str(root / "small_depth.png"), np.ones((H // 2, W // 2), np.uint16))
    write_color(root / "eight_color.png", 0)
    cv2.imwrite(str(root / "eight_depth.png"), np.ones((H, W), np.uint8))
    write_color(root / "void_color.png", 0)
    cv2.imwrite(str(root / "void_depth.png"), np.zeros((H, W), np.uint16))
    (root / "camera.json").write_text(json.dumps(intr_dict()))
    lib = BackgroundLibrary([BackgroundFolderConfig(path=str(root))], cache_dir=tmp_path / "cache")
    all_ids = ["bad-eight", "bad-junk", "bad-ok", "bad-small", "bad-void"]
    with pytest.raises(Skipped) as e:
        lib.load("bad-small")
    assert e.value.kind == "background" and e.value.reason == "size_mismatch"
    assert "40x30" in str(e.value) and "80x60" in str(e.value)
    assert lib.ids("train") == all_ids  # a failed load alone does not change the lists
    report = lib.validate(["train"])
    assert report.loaded == 1 and dict(report.skipped) == {
        "unreadable": 1, "size_mismatch": 1, "bad_depth_format": 1, "no_valid_depth": 1}
    assert lib.ids("train") == ["bad-ok"]
    # A later library on the same cache (a worker process) starts from the validated lists.
    later = BackgroundLibrary([BackgroundFolderConfig(path=str(root))], cache_dir=tmp_path / "cache")
    assert later.ids("train") == ["bad-ok"] and later.report.total_skipped == 4
    write_depth_png(root / "small_depth.png", 0)  # fixed: tried again
    fixed = BackgroundLibrary([BackgroundFolderConfig(path=str(root))], cache_dir=tmp_path / "cache")
    assert fixed.ids("train") == ["bad-ok", "bad-small"]
    assert plane_residual(fixed.load("bad-small").depth, offset(0)).max() < 1e-3
    (root / "camera.json").write_text(json.dumps({**intr_dict(), "width": 640, "height": 480}))
    with pytest.raises(Skipped, match="intrinsics file .* says 640x480"):
        lib_of(root).load("bad-ok")
    (root / "ok_color.png").unlink()
    (root / "void_color.png").unlink()
    for name in ("junk", "small", "eight"):
        (root / f"{name}_color.png").unlink()
    (root / "camera.json").write_text(json.dumps(intr_dict()))
    with pytest.raises(FileNotFoundError):
        lib_of(root)


def test_depth_readers(tmp_path):
    d = plane_depth(offset(0))
    mm = np.round(d * 1000).astype(np.uint16)
    legacy = np.zeros((H, W, 3), np.uint8)  # NOCS loaders' 3-channel form: G * 256 + B (BGR)
    legacy[..., 1], legacy[..., 2] = mm >> 8, mm & 255
    cv2.imwrite(str(tmp_path / "legacy.png"), legacy)
    np.testing.assert_allclose(read_depth(tmp_path / "legacy.png", 0.001), mm * 0.001, rtol=1e-6)
    z = d.astype(np.float32)
    z[0, 0], z[0, 1], z[0, 2] = np.nan, np.inf, -1.0
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"depth.Z": z, "R": np.zeros_like(z)}).write(str(tmp_path / "layer.exr"))
    got = read_depth(tmp_path / "layer.exr", 0.001)
    assert (got[0, :3] == 0).all() and np.array_equal(got[1:], z[1:])  # depth.Z before R
    OpenEXR.File(header, {"RGB": np.zeros((H, W, 3), np.float32)}).write(str(tmp_path / "rgb.exr"))
    np.testing.assert_array_equal(read_depth(tmp_path / "rgb.exr", 0.001), 0)  # R channel
    OpenEXR.File(header, {"G": z}).write(str(tmp_path / "g.exr"))
    with pytest.raises(Skipped, match="no depth channel"):
        read_depth(tmp_path / "g.exr", 0.001)
    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    with pytest.raises(Skipped) as e:
        read_depth(tmp_path / "junk.exr", 0.001)
    assert e.value.reason == "unreadable"
