"""Readers of the nocsforge, CAMERA25 and REAL275 layouts against analytic fixture frames
whose depth, NOCS and poses are known exactly (synthetic_data)."""
from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nocsforge_core.categories import CAMERA_K, REAL_K
from nocsforge_core.geometry import umeyama
import nocsforge_readers.pose_recovery as pose_recovery
from nocsforge_readers.instances import extract_instances
from nocsforge_readers import open_dataset, ransac_umeyama
from nocsforge_testing.synthetic_data import (demo_objects, render_frame, to_mm, write_camera25_dataset, write_nocsforge_dataset,
                              write_real275_dataset)


@pytest.fixture(scope="module")
def frames():
    return [render_frame(demo_objects(v)) for v in range(2)]


@pytest.fixture(scope="module")
def real_frames():
    out = []
    for v in range(2):
        objs = demo_objects(v)
        for o in objs:
            o.model_id = f"{o.model_id}_norm"  # REAL meta names carry the _norm suffix
        out.append(render_frame(objs, K=REAL_K))
    return out


def truth(frame, inst_id):
    return next(o for o in frame.objects if o.inst_id == inst_id)


def rot_deg(R1, R2):
    return float(np.degrees(Rotation.from_matrix(np.asarray(R1) @ np.asarray(R2).T).magnitude()))


def test_nocsforge_reads_exact_images_and_labels(tmp_path, frames):
    write_nocsforge_dataset(tmp_path, {"train": frames, "val": frames[:1]})
    ix = open_dataset(tmp_path, split="train")
    assert ix.layout == "nocsforge" and len(ix) == 2
    assert ix.frame_ids == ["train/00000/0000", "train/00000/0001"]
    rec = ix.read(1)
    fr = frames[1]
    np.testing.assert_array_equal(rec.rgb, fr.rgb)
    np.testing.assert_array_equal(rec.mask, fr.mask)
    np.testing.assert_array_equal(rec.depth_m, to_mm(fr.depth_m).astype(np.float32) / 1000)
    obj = fr.mask != 255
    assert np.abs(rec.nocs[obj] - fr.nocs[obj]).max() <= 0.5 / 255 + 1e-6  # 8-bit rounding only
    np.testing.assert_allclose(rec.K, CAMERA_K)
    assert sorted(lab.inst_id for lab in rec.instances) == [1, 2, 3]  # distractor 7 is no instance
    for lab in rec.instances:
        o = truth(fr, lab.inst_id)
        assert (lab.cls_id, lab.model_id, lab.source) == (o.cls_id, o.model_id, "label")
        np.testing.assert_allclose(lab.R, o.R, atol=1e-12)
        np.testing.assert_allclose(lab.t, o.t, atol=1e-12)
        assert lab.s == pytest.approx(o.s, abs=1e-12)
        np.testing.assert_allclose(lab.nocs_extents, o.extents, atol=1e-12)
        assert lab.handle_visible == o.handle_visible
        rows, cols = np.nonzero(fr.mask == lab.inst_id)
        assert lab.bbox.tolist() == [rows.min(), cols.min(), rows.max() + 1, cols.max() + 1]
    assert len(open_dataset(tmp_path, "nocsforge", "val")) == 1


def test_nocsforge_depth_conventions(tmp_path, frames):
    fr = frames[0]
    bg, obj = fr.mask == 255, fr.mask != 255
    composed = to_mm(fr.depth_m).astype(np.float32) / 1000
    write_nocsforge_dataset(tmp_path / "n", {"train": frames[:1]})  # composed _depth.png
    write_nocsforge_dataset(tmp_path / "c", {"train": frames[:1]}, layout="camera25")  # CAMERA's two files
    for root in (tmp_path / "n", tmp_path / "c"):
        np.testing.assert_array_equal(open_dataset(root).read(0).depth_m, composed)
        only = open_dataset(root, depth="object_only").read(0).depth_m
        np.testing.assert_array_equal(only[obj], composed[obj])
        assert np.all(only[bg & (fr.object_depth_m == 0)] == 0)
    assert open_dataset(tmp_path / "c").frame_files(0)[3].name == "0000_composed.png"
    (tmp_path / "c" / "camera_full_depths" / "train" / "00000" / "0000_composed.png").unlink()
    assert open_dataset(tmp_path / "c").missing == ["train/00000/0000"]


def test_json_and_pickle_labels_agree(tmp_path, frames):
    write_nocsforge_dataset(tmp_path / "p", {"train": frames[:1]}, labels=("pkl",))
    write_nocsforge_dataset(tmp_path / "j", {"train": frames[:1]}, labels=("json",))
    a, b = open_dataset(tmp_path / "p").read(0), open_dataset(tmp_path / "j").read(0)
    assert len(a.instances) == len(b.instances) == 3  # the frame's three instances, in both
    for la, lb in zip(a.instances, b.instances, strict=True):
        for key in ("inst_id", "cls_id", "model_id", "handle_visible", "s"):
            assert getattr(la, key) == getattr(lb, key)
        np.testing.assert_array_equal(la.R, lb.R)
        np.testing.assert_array_equal(la.t, lb.t)


def test_backprojected_points_map_to_stored_nocs(tmp_path, frames):
    write_nocsforge_dataset(tmp_path, {"train": frames})
    rec = open_dataset(tmp_path).read(0)
    fi = extract_instances(rec)
    assert len(fi.instances) == 3
    for inst in fi.instances:
        lab = inst.label
        p = inst.points.astype(np.float64)
        nocs_from_pose = (p - lab.t) @ lab.R / lab.s
        # Bound: 8-bit NOCS rounding + 0.5 mm depth rounding along the pixel ray.
        ray = np.linalg.norm(p / p[:, 2:3], axis=1)
        bound = 0.5 / 255 + 0.5e-3 * ray / lab.s + 1e-6
        err = np.abs(nocs_from_pose - inst.nocs).max(axis=1)
        assert np.all(err <= bound), f"instance {lab.inst_id}: max excess {np.max(err - bound)}"
        assert len(p) == frames[0].pixels[lab.inst_id]  # every visible pixel has depth


def test_camera25_labels_mug_relabel_and_depth_conventions(tmp_path, frames):
    write_camera25_dataset(tmp_path, frames, depth=("composed", "object_only"), label=True)
    comp = open_dataset(tmp_path, split="train", depth="auto")
    assert comp.layout == "camera25" and comp.depth == "composed" and len(comp) == 2
    assert len(comp.missing) == 8  # a CAMERA folder holds 10 frame slots; absent ones are skipped
    obj_only = open_dataset(tmp_path, "camera25", "train", depth="object_only")
    rc, ro = comp.read(0), obj_only.read(0)
    bg = frames[0].mask == 255
    np.testing.assert_allclose(rc.depth_m[bg], 1.5)  # the composed background plane
    assert np.all(ro.depth_m[bg & (frames[0].object_depth_m == 0)] == 0)  # objects only
    np.testing.assert_array_equal(rc.depth_m[~bg], ro.depth_m[~bg])
    assert comp.frame_files(0)[3].name == "0000_composed.png"
    assert sorted(lab.inst_id for lab in rc.instances) == [1, 2, 3]
    for lab in rc.instances:
        o = truth(frames[0], lab.inst_id)
        if o.cls_id == 6:  # SPD re-centred mug label -> re-derived from the NOCS map
            assert lab.source == "recovered"
        else:
            assert lab.source == "label"
        assert np.linalg.norm(lab.t - o.t) < 1e-3 and rot_deg(lab.R, o.R) < 0.5
        assert abs(lab.s - o.s) < 1e-3 * o.s
        np.testing.assert_allclose(lab.nocs_extents, o.extents, atol=1e-5)  # from bbox.txt


def test_camera25_depth_auto_without_full_depths(tmp_path, frames):
    write_camera25_dataset(tmp_path, frames[:1], depth=("object_only",), label=True)
    assert open_dataset(tmp_path, split="train").depth == "object_only"
    with pytest.raises(FileNotFoundError, match="camera_full_depths"):
        open_dataset(tmp_path, "camera25", "train", depth="composed")
    assert len(open_dataset(tmp_path / "CAMERA", "camera25", "train")) == 1  # root may be CAMERA/ itself


def _corrupt_coord(prefix: Path, mask: np.ndarray, fraction: float, seed: int) -> None:
    """Overwrite a fraction of the object pixels' NOCS codes with random values."""
    path = Path(f"{prefix}_coord.png")
    img = cv2.imread(str(path))
    rows, cols = np.nonzero(mask != 255)
    rng = np.random.default_rng(seed)
    pick = rng.random(len(rows)) < fraction
    img[rows[pick], cols[pick]] = rng.integers(0, 256, (pick.sum(), 3), dtype=np.uint8)
    cv2.imwrite(str(path), img)


@pytest.mark.parametrize("outliers", [0.0, 0.25])
def test_camera25_poses_recovered_by_ransac_umeyama(tmp_path, frames, outliers):
    write_camera25_dataset(tmp_path, frames, label=False)
    if outliers:
        for i, fr in enumerate(frames):
            _corrupt_coord(tmp_path / "CAMERA" / "train" / "00000" / f"{i:04d}", fr.mask, outliers, i)
    ix = open_dataset(tmp_path, "camera25", "train")
    for i, fr in enumerate(frames):
        rec = ix.read(i)
        assert sorted(lab.inst_id for lab in rec.instances) == [1, 2, 3]
        for lab in rec.instances:
            o = truth(fr, lab.inst_id)
            assert lab.source == "recovered"
            assert np.linalg.norm(lab.t - o.t) < 1e-3, f"frame {i} inst {lab.inst_id}"
            assert rot_deg(lab.R, o.R) < 0.5
            assert abs(lab.s - o.s) < 1e-3  # the box diagonal, metres
    again = open_dataset(tmp_path, "camera25", "train").read(0)  # deterministic: same bits
    assert len(again.instances) == 3
    for a, b in zip(ix.read(0).instances, again.instances, strict=True):
        assert a.R.tobytes() == b.R.tobytes() and a.t.tobytes() == b.t.tobytes()


def test_recovered_poses_are_cached_and_invalidated(tmp_path, frames, monkeypatch):
    write_camera25_dataset(tmp_path / "d", frames[:1], label=False)
    cache = tmp_path / "cache"
    first = open_dataset(tmp_path / "d", cache_dir=cache).read(0)
    files = list((cache / "poses").glob("*.json"))
    assert len(files) == 1 and not list((cache / "poses").glob("*.tmp"))
    fits = json.loads(files[0].read_text())
    assert set(fits) == {"1", "2", "3"} and all(f["status"] == "ok" for f in fits.values())

    def boom(*a, **k):
        raise AssertionError("RANSAC ran although the poses are cached")

    monkeypatch.setattr(pose_recovery, "ransac_umeyama", boom)
    cached = open_dataset(tmp_path / "d", cache_dir=cache).read(0)  # a new index: disk cache
    assert len(first.instances) == len(cached.instances) == 3
    for a, b in zip(first.instances, cached.instances, strict=True):
        np.testing.assert_array_equal(a.R, b.R)
    coord = tmp_path / "d" / "CAMERA" / "train" / "00000" / "0000_coord.png"
    st = coord.stat()
    os.utime(coord, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the file changed: refit
    with pytest.raises(AssertionError, match="RANSAC ran"):
        open_dataset(tmp_path / "d", cache_dir=cache).read(0)


def test_ransac_umeyama_rejects_outliers():
    rng = np.random.default_rng(0)
    src = rng.uniform(-0.5, 0.5, (400, 3))
    R, t, s = Rotation.random(random_state=1).as_matrix(), np.array([0.1, -0.2, 0.9]), 0.23
    dst = s * src @ R.T + t
    bad = rng.random(400) < 0.3
    dst[bad] += rng.uniform(-0.3, 0.3, (bad.sum(), 3))
    s1, R1, t1, inl = ransac_umeyama(src, dst, np.random.default_rng(5))
    assert abs(s1 - s) < 1e-9 and np.allclose(R1, R, atol=1e-9) and np.allclose(t1, t, atol=1e-9)
    assert np.all(inl == ~bad)  # corrupted points are > 0.1 x diameter x s off here
    s0, _, _ = umeyama(src, dst)
    assert abs(s0 - s) > 1e-3  # plain Umeyama is pulled by the outliers
    s2, R2, t2, _ = ransac_umeyama(src, dst, np.random.default_rng(5))
    assert s2 == s1 and R2.tobytes() == R1.tobytes()
    noise = rng.uniform(-1, 1, (400, 3))
    assert ransac_umeyama(src, noise, np.random.default_rng(0), threshold_ratio=1e-4) is None


def test_real275_gts_legacy_depth_and_models(tmp_path, real_frames):
    write_real275_dataset(tmp_path, real_frames, split="test", gts=True, legacy_depth=True)
    ix = open_dataset(tmp_path, split="test")
    assert ix.layout == "real275" and ix.frame_ids == ["Real/test/scene_1/0000", "Real/test/scene_1/0001"]
    rec = ix.read(1)
    fr = real_frames[1]
    np.testing.assert_array_equal(rec.depth_m, to_mm(fr.depth_m).astype(np.float32) / 1000)
    np.testing.assert_allclose(rec.K, REAL_K)
    assert sorted(lab.inst_id for lab in rec.instances) == [1, 2, 3]
    for lab in rec.instances:
        o = truth(fr, lab.inst_id)
        assert lab.source == "gts" and lab.model_id == o.model_id
        np.testing.assert_allclose(lab.R, o.R, atol=1e-9)
        np.testing.assert_allclose(lab.t, o.t, atol=1e-12)
        assert lab.s == pytest.approx(o.s, rel=1e-9)
        assert lab.handle_visible == o.handle_visible
        pts = ix.model_points(o.model_id, 2048)  # metric _norm.obj -> unit-diagonal NOCS
        assert np.all(np.abs(pts) <= o.extents / 2 + 1e-6)
        np.testing.assert_allclose(pts.max(0) - pts.min(0), o.extents, rtol=0.05)


def test_real275_recovery_uses_the_scanned_scale(tmp_path, real_frames):
    write_real275_dataset(tmp_path, real_frames[:1], split="train", gts=False)
    rec = open_dataset(tmp_path, "real275", "train").read(0)
    assert sorted(lab.inst_id for lab in rec.instances) == [1, 2, 3]
    for lab in rec.instances:
        o = truth(real_frames[0], lab.inst_id)
        assert lab.source == "recovered"
        assert lab.s == pytest.approx(np.linalg.norm(o.s * o.extents), rel=1e-6)  # from _norm.txt
        assert np.linalg.norm(lab.t - o.t) < 1e-3 and rot_deg(lab.R, o.R) < 0.5


def test_camera25_val_gts(tmp_path, frames):
    write_camera25_dataset(tmp_path, frames[:1], split="val", label=False, gts=True)
    rec = open_dataset(tmp_path, split="val").read(0)
    assert {lab.source for lab in rec.instances} == {"gts"}
    mug = next(lab for lab in rec.instances if lab.cls_id == 6)
    assert mug.handle_visible is False


def test_model_points_undo_camera_zflip_seeded_and_cached(tmp_path, frames):
    write_camera25_dataset(tmp_path / "d", frames[:1], label=True)
    cache = tmp_path / "cache"
    ix = open_dataset(tmp_path / "d", cache_dir=cache)
    wedge = truth(frames[0], 2)  # asymmetric in z: a missing flip puts points outside
    pts = ix.model_points("camera_a", 512)
    assert pts.shape == (512, 3) and pts.dtype == np.float32
    side = pts @ wedge.planes[:, :3].T + wedge.planes[:, 3]
    assert side.max() < 1e-6  # inside every face plane of the NOCS-frame wedge
    assert np.abs(side).min(axis=1).max() < 1e-6  # and on the surface
    np.testing.assert_array_equal(pts, ix.model_points("camera_a", 512))
    assert len(list((cache / "models").glob("*.npy"))) == 1
    fresh = open_dataset(tmp_path / "d", cache_dir=tmp_path / "other_cache")
    np.testing.assert_array_equal(pts, fresh.model_points("camera_a", 512))  # seeded, not cached


def test_missing_frames_are_skipped(tmp_path, frames):
    write_nocsforge_dataset(tmp_path, {"train": frames})
    (tmp_path / "train" / "00000" / "0000_color.png").unlink()
    ix = open_dataset(tmp_path)
    assert ix.frame_ids == ["train/00000/0001"] and ix.missing == ["train/00000/0000"]


def test_clear_errors(tmp_path, frames):
    with pytest.raises(ValueError, match="cannot tell the layout"):
        open_dataset(tmp_path)
    (tmp_path / "CAMERA" / "train").mkdir(parents=True)
    (tmp_path / "Real" / "train").mkdir(parents=True)
    with pytest.raises(ValueError, match="both CAMERA/train and Real/train"):
        open_dataset(tmp_path, split="train")
    with pytest.raises(FileNotFoundError, match="no CAMERA split 'val'"):
        open_dataset(tmp_path, "camera25", "val")
    with pytest.raises(ValueError, match="object_only"):
        open_dataset(tmp_path, "real275", "train", depth="object_only")
    with pytest.raises(ValueError, match="unknown layout"):
        open_dataset(tmp_path, "kitti", "train")

    nf = tmp_path / "nf"
    write_nocsforge_dataset(nf, {"train": frames[:1]}, labels=("pkl",))
    with pytest.raises(ValueError, match="no split 'test'"):
        open_dataset(nf, split="test")
    man = json.loads((nf / "manifest.json").read_text())
    del man["intrinsics"]["fy"]
    (nf / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match=r"manifest.json: key 'intrinsics'"):
        open_dataset(nf)
    shutil.rmtree(nf)

    write_nocsforge_dataset(nf, {"train": frames[:1]}, labels=("pkl",))
    label = nf / "train" / "00000" / "0000_label.pkl"
    lab = pickle.loads(label.read_bytes())
    lab["rotations"] = lab["rotations"][:, :2]
    label.write_bytes(pickle.dumps(lab))
    ix = open_dataset(nf)
    msg = r"0000_label.pkl: key 'rotations' has shape \(3, 2, 3\), expected \(3, 3, 3\)"
    with pytest.raises(ValueError, match=msg):
        ix.read(0)
    cv2.imwrite(str(nf / "train" / "00000" / "0000_depth.png"), np.zeros((480, 640), np.uint8))
    with pytest.raises(ValueError, match="0000_depth.png: depth must be a uint16"):
        ix.read(0)
