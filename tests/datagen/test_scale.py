"""Scale features of `generate`: kill -9 and resume, shards, the Ray executor, and real-format
asset folders. Every variant must give the bytes of one uninterrupted local run."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
import yaml

from datagen.config import load_scene, scene_from_dict
from datagen.generate import generate
from datagen.inspect import inspect_dataset
from nocsforge_testing.compare import assert_same_bytes

# Every test here runs `generate` (several times, or in subprocesses, or on Ray).
pytestmark = [pytest.mark.slow, pytest.mark.integration]

FRAMES, VAL = 8, 2
QUIET = dict(progress=False, log=lambda s: None)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref"
    generate(load_scene(), out, frames=FRAMES, val_frames=VAL, seed=3, **QUIET)
    return out


def _metas(out: Path) -> int:
    return sum(1 for _ in out.rglob("*_meta.txt"))


def test_kill_minus_9_then_rerun_gives_the_uninterrupted_bytes(reference, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "nocsforge.cli", "generate", "--out", str(out), "--frames", str(FRAMES),
           "--val-frames", str(VAL), "--seed", "3", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240
    while _metas(out) < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 0 < _metas(out) < FRAMES, "the run should have been killed mid-way"
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert_same_bytes(reference, out)
    assert not list(out.rglob(".*.tmp"))


def test_shards_then_a_final_pass_give_the_same_bytes(reference, tmp_path):
    out = tmp_path / "sharded"
    cfg = load_scene()
    generate(cfg, out, frames=FRAMES, val_frames=VAL, seed=3, shard="0/2", preview=False, **QUIET)
    import json

    assert json.loads((out / "manifest.json").read_text())["status"] == "partial"
    generate(cfg, out, frames=FRAMES, val_frames=VAL, seed=3, shard="1/2", preview=False, **QUIET)
    summary = generate(cfg, out, frames=FRAMES, val_frames=VAL, seed=3, **QUIET)  # writes manifest + preview
    assert summary.written == 0
    assert_same_bytes(reference, out)
    with pytest.raises(ValueError, match="shard"):
        generate(cfg, out, frames=FRAMES, val_frames=VAL, seed=3, shard="2/2", **QUIET)


def test_ray_executor_gives_the_same_bytes(reference, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    generate(load_scene(), out, frames=FRAMES, val_frames=VAL, seed=3, workers=2, executor="ray", **QUIET)
    assert_same_bytes(reference, out)


# -- real-format asset folders --------------------------------------------------------------

def _write_mesh_folder(root: Path) -> None:
    """A plain <category>/**/*.ply|obj layout of a z-up source (trimesh cylinders stand along
    z): bottles and mugs, one broken file."""
    rng = np.random.default_rng(0)
    for i in range(3):
        body = trimesh.creation.cylinder(radius=0.03 + 0.01 * i, height=0.2, sections=32)
        neck = trimesh.creation.cylinder(radius=0.012, height=0.06, sections=24)
        neck.apply_translation([0, 0, 0.13])
        b = trimesh.util.concatenate([body, neck])
        b.visual.vertex_colors = np.tile([*rng.integers(40, 255, 3), 255], (len(b.vertices), 1)).astype(np.uint8)
        (root / "bottle" / f"b{i}").mkdir(parents=True)
        b.export(root / "bottle" / f"b{i}" / "model.ply")
        cup = trimesh.creation.cylinder(radius=0.04, height=0.09 + 0.01 * i, sections=32)
        handle = trimesh.creation.torus(major_radius=0.025, minor_radius=0.006)
        handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # ring in x-z
        handle.apply_translation([0.05, 0, 0])
        m = trimesh.util.concatenate([cup, handle])
        m.visual.vertex_colors = np.tile([200, 60 + 40 * i, 60, 255], (len(m.vertices), 1)).astype(np.uint8)
        (root / "mug").mkdir(parents=True, exist_ok=True)
        m.export(root / "mug" / f"m{i}.ply")
    (root / "mug" / "broken.obj").write_text("v nan nan nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")


def _write_rgbd_folder(root: Path) -> None:
    """Paired *_color.png / *_depth.png of a tilted table plane, with intrinsics.yaml."""
    K = np.array([[577.5, 0, 319.5], [0, 577.5, 239.5], [0, 0, 1.0]])
    root.mkdir(parents=True)
    (root / "intrinsics.yaml").write_text(yaml.safe_dump({"fx": 577.5, "fy": 577.5, "cx": 319.5, "cy": 239.5}))
    rng = np.random.default_rng(1)
    for i in range(3):
        tilt = np.deg2rad(45 + 10 * i)
        n = np.array([0.0, -np.cos(tilt), -np.sin(tilt)])  # plane normal toward the camera, "up" ~ -y
        d = 0.7 + 0.1 * i
        rows, cols = np.mgrid[0:480, 0:640]
        rays = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones_like(cols, float)], -1)
        z = -d / (rays @ n)
        z = np.where((z > 0) & (z < 3), z, 0)
        depth = np.round(z * 1000 + rng.normal(0, 1.0, z.shape)).astype(np.uint16)
        depth[rng.random(z.shape) < 0.02] = 0
        color = (rng.integers(90, 140, (480, 640, 3))).astype(np.uint8)
        cv2.imwrite(str(root / f"view{i}_color.png"), color)
        cv2.imwrite(str(root / f"view{i}_depth.png"), depth)


def test_generate_from_mesh_and_rgbd_folders(tmp_path):
    meshes, rgbd = tmp_path / "meshes", tmp_path / "rgbd"
    _write_mesh_folder(meshes)
    _write_rgbd_folder(rgbd)
    scene = {
        "name": "folders",
        "objects": {"source": "folders", "count": [2, 3], "distractors": [0, 0],
                    "categories": {"bottle": 1, "mug": 1, "bowl": 0, "camera": 0, "can": 0, "laptop": 0},
                    "folders": [{"path": str(meshes), "layout": "plain", "up": "+z", "front": "-y",
                                 "split": "seeded", "val_fraction": 0.34}]},
        "backgrounds": {"source": "folders", "folders": [{"path": str(rgbd), "layout": "paired"}]},
    }
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(scene))
    cfg = scene_from_dict(scene)
    out = tmp_path / "out"
    logs = []
    summary = generate(cfg, out, frames=4, val_frames=1, seed=0, cache_dir=tmp_path / "cache", progress=False,
                       log=logs.append)
    assert summary.written >= 3, summary.text()
    assert any("skipped" in line and "non_finite" in line for line in logs), logs
    report = inspect_dataset(out)
    assert report.ok, report.text()
    assert set(report.instances) <= {1, 6} and report.instances
    # The z-up source was turned y-up: bottles are tall along NOCS y.
    bottles = sorted(out.glob("obj_models/*/02876657/*/bbox.txt"))
    assert bottles, "no bottle model written"
    for p in bottles:
        hi, lo = np.loadtxt(p)
        ext = hi - lo
        assert ext[1] > 1.5 * max(ext[0], ext[2])
    # A category without usable meshes is an error before rendering.
    bad = dict(scene, objects=dict(scene["objects"], categories={"bottle": 1, "can": 1}))
    with pytest.raises(ValueError, match="can"):
        generate(scene_from_dict(bad), tmp_path / "out2", frames=2, cache_dir=tmp_path / "cache", **QUIET)


def test_rate_after_leaves_the_first_frames_out():
    """The steady rate of a run: frames after the first k over the time since the k-th result."""
    from datagen.generate import RunSummary

    summary = RunSummary(done_s=[5.0, 5.5, 6.0, 6.25, 6.5, 6.75])  # 5.5 s to the 2nd result, then 4 in 1.25 s
    assert summary.rate_after(2) == 4 / 1.25
    assert summary.rate_after(0) == 6 / 6.75
    assert summary.rate_after(5) is None  # one result after the 5th: no span to time
