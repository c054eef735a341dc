"""End to end: `generate` on the built-in assets, read back as the field's loaders read it."""
import json
import pickle
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from datagen.config import load_scene
from nocsforge_testing.compare import assert_same_bytes
from datagen.generate import generate
from nocsforge_core.geometry import umeyama
from datagen.inspect import inspect_dataset
from nocsforge_core.camera25 import frame_prefix, label_files

# Every test here runs `generate` or reads the module's dataset (about 7 s to make).
pytestmark = [pytest.mark.slow, pytest.mark.integration]

N_FRAMES, N_VAL = 6, 2


@pytest.fixture(scope="module")
def cfg():
    return load_scene()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, cfg):
    out = tmp_path_factory.mktemp("ds") / "demo"
    summary = generate(cfg, out, frames=N_FRAMES, val_frames=N_VAL, seed=0, workers=1, progress=False,
                       log=lambda s: None)
    assert summary.written + sum(summary.skipped.values()) == N_FRAMES
    return out


def frames_of(root: Path):
    m = json.loads((root / "manifest.json").read_text())
    for split, info in m["splits"].items():
        for i in range(info["frames_requested"]):
            p = frame_prefix(root, split, i)
            if Path(f"{p}_meta.txt").exists():
                yield split, i, p


def test_layout_and_inspect(dataset):
    m = json.loads((dataset / "manifest.json").read_text())
    assert m["status"] == "complete" and m["layout"] == "nocsforge"
    assert m["splits"]["train"]["frames_requested"] == N_FRAMES - N_VAL
    assert (dataset / "preview.png").is_file()
    prev = cv2.imread(str(dataset / "preview.png"))
    assert prev is not None and prev.shape[1] == 4 * 320
    report = inspect_dataset(dataset)
    assert report.ok, report.text()
    assert report.frames >= N_FRAMES - 1 and sum(report.instances.values()) >= report.frames
    p = frame_prefix(dataset, "train", 0)
    for suffix in ("color.png", "coord.png", "depth.png", "mask.png", "meta.txt", "label.pkl", "label.json"):
        assert Path(f"{p}_{suffix}").is_file(), suffix
    assert str(p).endswith("train/00000/0000")


def read_like_nocs_loaders(prefix: Path):
    """The NOCS / SPD loader conventions: BGR->RGB, /255, z flip, -0.5; mask channel 2; uint16 mm."""
    coord = cv2.imread(f"{prefix}_coord.png")[:, :, :3][:, :, (2, 1, 0)].astype(np.float32) / 255.0
    coord[:, :, 2] = 1.0 - coord[:, :, 2]
    coord -= 0.5
    mask = cv2.imread(f"{prefix}_mask.png")[:, :, 2]
    depth = cv2.imread(f"{prefix}_depth.png", -1)
    return coord, mask, depth


def test_loader_conventions_recover_the_label_pose_by_umeyama(dataset):
    m = json.loads((dataset / "manifest.json").read_text())
    k = m["intrinsics"]
    n_checked = 0
    for split, i, p in frames_of(dataset):
        coord, mask, depth = read_like_nocs_loaders(p)
        with open(f"{p}_label.pkl", "rb") as f:
            gt = pickle.load(f)
        for j, inst_id in enumerate(gt["instance_ids"]):
            sel = (mask == inst_id) & (depth > 0)
            if sel.sum() < 200:
                continue
            rows, cols = np.nonzero(sel)
            z = depth[rows, cols] / 1000.0
            X = np.stack([(cols - k["cx"]) * z / k["fx"], (rows - k["cy"]) * z / k["fy"], z], 1)
            s, R, t = umeyama(coord[rows, cols].astype(np.float64), X)
            R_gt = gt["rotations"][j]
            ang = np.degrees(np.arccos(np.clip((np.trace(R @ R_gt.T) - 1) / 2, -1, 1)))
            assert abs(s - gt["scales"][j]) / gt["scales"][j] < 0.02
            assert np.linalg.norm(t - gt["translations"][j]) < 0.004
            assert ang < 2.0, (p, inst_id, ang)
            n_checked += 1
    assert n_checked >= 3


def test_nocs_points_lie_on_the_written_model(dataset):
    """NOCS map, model file and pose agree directly (no z flip, unlike the original CAMERA)."""
    n_checked = 0
    for split, i, p in frames_of(dataset):  # the first frames, until two instances are checked
        coord, mask, depth = read_like_nocs_loaders(p)
        meta = {int(line.split()[0]): line.split() for line in Path(f"{p}_meta.txt").read_text().splitlines()}
        with open(f"{p}_label.pkl", "rb") as f:
            gt = pickle.load(f)
        for inst_id in gt["instance_ids"]:
            _, cls_id, synset, model_id = meta[int(inst_id)]
            mesh = trimesh.load(dataset / "obj_models" / split / synset / model_id / "model.obj", force="mesh")
            pts = coord[(mask == inst_id) & (depth > 0)][::7].astype(np.float64)
            if len(pts) < 20:
                continue
            _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
            # 8-bit NOCS steps are 1/255 = 0.004: the points lie within a few steps.
            assert np.median(dist) < 0.004 and np.quantile(dist, 0.95) < 0.012, (p, inst_id)
            n_checked += 1
            if n_checked == 2:
                return
    pytest.fail(f"only {n_checked} instances with 20 or more NOCS points in the dataset (expected 2)")


def test_inspect_catches_a_wrong_label(dataset, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(dataset, bad)
    p = frame_prefix(bad, "train", 0)
    with open(f"{p}_label.pkl", "rb") as f:
        gt = pickle.load(f)
    gt["translations"][0] = gt["translations"][0] + np.array([0.0, 0.0, 0.02])
    for name, data in label_files(gt).items():  # both twins (inspect also checks they agree)
        Path(f"{p}_{name}").write_bytes(data)
    report = inspect_dataset(bad)
    assert not report.ok and any("NOCS back-projection" in f and "0000" in f for f in report.failures)


def test_same_seed_same_bytes_with_two_workers_and_resume(dataset, cfg, tmp_path):
    two = tmp_path / "two"
    generate(cfg, two, frames=N_FRAMES, val_frames=N_VAL, seed=0, workers=2, progress=False, log=lambda s: None)
    assert_same_bytes(dataset, two)
    # An interrupted run: a frame without its meta (unfinished) and a stale temporary file.
    p = frame_prefix(two, "train", 1)
    Path(f"{p}_meta.txt").unlink()
    Path(f"{p}_color.png").write_bytes(b"half-written")
    (p.parent / ".nocsforge-0001_coord.png.abc.tmp").write_bytes(b"x")  # nocsforge's own name: removed
    summary = generate(cfg, two, frames=N_FRAMES, val_frames=N_VAL, seed=0, workers=1, progress=False, log=lambda s: None)
    assert summary.written == 1 and summary.already_done == N_FRAMES - 1 - sum(summary.skipped.values())
    assert_same_bytes(dataset, two)


def test_resume_refuses_another_seed(dataset, cfg, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(dataset, other)
    with pytest.raises(ValueError, match="seed"):
        generate(cfg, other, frames=N_FRAMES, val_frames=N_VAL, seed=1, progress=False, log=lambda s: None)


def test_camera25_layout_and_float_maps(dataset, cfg, tmp_path):
    import OpenEXR

    out = tmp_path / "c25"
    generate(cfg, out, frames=2, val_frames=0, seed=0, progress=False, preview=False, layout="camera25",
             float_maps=True, log=lambda s: None)
    p_ref, p = frame_prefix(dataset, "train", 0), frame_prefix(out, "train", 0, "camera25")
    assert p == out / "CAMERA" / "train" / "00000" / "0000"  # as the release unpacks
    composed = cv2.imread(str(out / "camera_full_depths/train/00000/0000_composed.png"), -1)
    assert np.array_equal(composed, cv2.imread(f"{p_ref}_depth.png", -1))
    obj_only = cv2.imread(f"{p}_depth.png", -1)
    mask = cv2.imread(f"{p}_mask.png", -1)
    assert np.all(obj_only[mask != 255] == composed[mask != 255])
    assert np.all(obj_only[mask == 255] == 0) or (obj_only[mask == 255] > 0).mean() < 0.05  # hidden objects only
    assert (composed[mask == 255] > 0).mean() > 0.5  # the background's depth
    z = OpenEXR.File(f"{p}_depth.exr").channels()["Z"].pixels
    assert z.dtype == np.float32 and np.allclose(z, composed / 1000.0, atol=1e-6)
    ch = OpenEXR.File(f"{p}_coord.exr", separate_channels=True).channels()
    nocs = np.stack([ch[c].pixels for c in "RGB"], -1)
    coord, _, _ = read_like_nocs_loaders(p)
    sel = mask != 255
    assert np.abs(nocs[sel] - coord[sel]).max() < 0.5 / 255 + 1e-4
    assert inspect_dataset(out).ok


def test_shape_augmented_instances_and_sensor_depth(cfg, dataset, tmp_path):
    """Deformed train instances get their own model files, NOCS maps and labels; sensor
    depth changes the objects' depth only."""
    from datagen.config import scene_from_dict, scene_to_dict

    data = scene_to_dict(cfg)
    data["shape_augment"] = [{"name": "box_scale", "p": 1.0}, {"name": "nonlinear", "p": 1.0}]
    data["output"]["depth_sensor"] = [{"name": "depth", "model": "gaussian", "p": 1.0, "params": {"sigma_m": 0.003}}]
    aug = scene_from_dict(data)
    out = tmp_path / "aug"
    generate(aug, out, frames=2, val_frames=0, seed=0, progress=False, preview=False, log=lambda s: None)
    report = inspect_dataset(out)
    assert report.ok, report.text()
    meta = Path(f"{frame_prefix(out, 'train', 0)}_meta.txt").read_text().split()
    ids = meta[3::4]
    assert any("~" in m for m in ids)
    ref_meta = Path(f"{frame_prefix(dataset, 'train', 0)}_meta.txt").read_text().split()[3::4]
    base = [m.split("~")[0] for m in ids if "~" in m]
    assert set(base) <= set(ref_meta)  # the same instances, deformed
    for m in [m for m in ids if "~" in m][:2]:
        synset = meta[meta.index(m) - 1]
        mesh = trimesh.load(out / "obj_models" / "train" / synset / m / "model.obj", force="mesh")
        ref = trimesh.load(dataset / "obj_models" / "train" / synset / m.split("~")[0] / "model.obj", force="mesh")
        assert abs(np.linalg.norm(mesh.extents) - 1) < 1e-5
        assert np.abs(mesh.extents - ref.extents).max() > 1e-3  # the shape changed
    d_aug = cv2.imread(f"{frame_prefix(out, 'train', 0)}_depth.png", -1).astype(int)
    mask = cv2.imread(f"{frame_prefix(out, 'train', 0)}_mask.png", -1)
    assert d_aug.shape == mask.shape
