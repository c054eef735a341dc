"""``nocsforge export --format bop``: a nocsforge dataset written in the BOP format reads back through
the bop layout to the same instances (pose to 1e-6, masks, depth and colour exact), with
``scene_gt_info.json`` consistent with the masks; OUT files it did not write are never replaced;
and, when ``NOCSFORGE_BOP_TOOLKIT`` names a bop_toolkit checkout, bop_toolkit's own loaders read
the export (``load_json``, ``load_scene_gt``, ``load_scene_camera``, ``load_ply``, ``load_depth``).

``NOCSFORGE_BOP_TOOLKIT``: a folder holding ``bop_toolkit_lib`` (github.com/thodan/bop_toolkit);
``NOCSFORGE_BOP_PYTHON``: a Python with numpy, scipy, imageio and pypng (default
``$NOCSFORGE_BOP_TOOLKIT/../bop-venv/bin/python``)."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from datagen.export_bop import export_bop
from nocsforge.cli import main
from nocsforge_core.categories import CAMERA_K
from nocsforge_readers import open_dataset
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset

K_HALF = np.array([[CAMERA_K[0, 0] / 2, 0, 159.5], [0, CAMERA_K[1, 1] / 2, 119.5], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    frames = [render_frame(demo_objects(v), K=K_HALF, width=320, height=240) for v in range(3)]
    src = write_nocsforge_dataset(root / "nf", {"train": frames[:2], "test": frames[2:]})
    summary = export_bop(src, root / "bop", log=lambda *_: None)
    return src, root / "bop", summary


def test_export_reads_back_to_the_same_instances(exported):
    src, out, summary = exported
    assert summary["objects"] == 3 and summary["splits"]["train"]["instances"] == 6
    for split in ("train", "test"):
        a, b = open_dataset(src, "nocsforge", split), open_dataset(out, "auto", split)
        assert b.layout == "bop" and len(a) == len(b) > 0
        for i in range(len(a)):
            ra, rb = a.read(i), b.read(i)
            ids = [lab.inst_id for lab in ra.instances]
            np.testing.assert_array_equal(np.where(np.isin(ra.mask, ids), ra.mask, 255), rb.mask)
            np.testing.assert_array_equal(ra.depth_m, rb.depth_m)
            np.testing.assert_array_equal(ra.rgb, rb.rgb)
            np.testing.assert_array_equal(ra.K, rb.K)
            la = sorted(ra.instances, key=lambda x: x.inst_id)
            lb = sorted(rb.instances, key=lambda x: x.inst_id)
            assert [x.inst_id for x in la] == [x.inst_id for x in lb] and len(la) == 3
            for x, y in zip(la, lb):
                assert (x.cls_id, x.handle_visible) == (y.cls_id, y.handle_visible)
                np.testing.assert_allclose(y.R, x.R, atol=1e-6)
                np.testing.assert_allclose(y.t, x.t, atol=1e-6)
                assert abs(y.s - x.s) < 1e-6
                np.testing.assert_allclose(y.nocs_extents, x.nocs_extents, atol=1e-6)
                np.testing.assert_array_equal(y.bbox, x.bbox)
    va, vb = a.model_mesh("mug_a").vertices, b.model_mesh("obj_000003").vertices
    np.testing.assert_allclose(vb, va, atol=1e-6)  # the same NOCS model, vertex for vertex


def test_export_writes_bop_names_units_and_consistent_gt_info(exported):
    _, out, _ = exported
    sdir = out / "train" / "000000"
    assert sorted(p.name for p in (sdir / "rgb").iterdir()) == ["000000.png", "000001.png"]
    assert (sdir / "mask_visib" / "000001_000002.png").is_file() and (sdir / "mask" / "000001_000002.png").is_file()
    cam = json.loads((sdir / "scene_camera.json").read_text())
    assert cam["0"]["depth_scale"] == 1.0 and cam["0"]["cam_K"] == K_HALF.ravel().tolist()
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert info["1"]["symmetries_continuous"] == [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]  # the bottle
    assert "symmetries_continuous" not in info["2"] and "symmetries_continuous" not in info["3"]  # camera, mug
    assert info["1"]["size_z"] == pytest.approx(200.0 * 0.9 / np.linalg.norm([0.35, 0.9, 0.35]), rel=1e-5)  # mm, z up
    import cv2

    gt_info = json.loads((sdir / "scene_gt_info.json").read_text())
    fracs = []
    for im, rows in gt_info.items():
        for k, row in enumerate(rows):
            vis = cv2.imread(str(sdir / "mask_visib" / f"{int(im):06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
            full = cv2.imread(str(sdir / "mask" / f"{int(im):06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
            assert row["px_count_visib"] == vis.sum() > 0 and not (vis & ~full).any()
            ys, xs = np.nonzero(vis)
            assert row["bbox_visib"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
            fracs.append(row["visib_fract"])
    assert max(fracs) > 0.95 and min(fracs) > 0  # the unoccluded instance's silhouette is its visible mask
    targets = json.loads((out / "test_targets_bop19.json").read_text())
    assert {t["scene_id"] for t in targets} == {0} and sum(t["inst_count"] for t in targets) == 3


def test_export_never_replaces_a_file_it_did_not_write(tmp_path, exported):
    src, _, _ = exported
    out = tmp_path / "out"
    (out / "models").mkdir(parents=True)
    with pytest.raises(ValueError, match="not written by nocsforge export"):
        export_bop(src, out, log=lambda *_: None)
    again = export_bop(src, exported[1], splits=["test"], log=lambda *_: None)  # its own earlier export: fine
    assert again["splits"]["test"]["frames"] == 1


def test_export_command(tmp_path, exported, capsys):
    src, _, _ = exported
    assert main(["export", "--format", "bop", str(src), str(tmp_path / "o"), "--split", "train"]) == 0
    assert (tmp_path / "o" / "train" / "000000" / "scene_gt.json").is_file()
    assert main(["export", "--format", "bop", str(tmp_path / "none"), str(tmp_path / "o2"), "--split", "val"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("nocsforge export: error:") and "\n" not in err


BOP_SCRIPT = r"""
import json, sys
import numpy as np
from bop_toolkit_lib import inout
out = sys.argv[1]
info = inout.load_json(out + "/models/models_info.json", keys_to_int=True)
res = {"models": {}, "gt": {}, "cam": {}}
for k in info:
    m = inout.load_ply(out + "/models/obj_%06d.ply" % k)
    res["models"][k] = [len(m["pts"]), len(m["faces"]), float(np.ptp(m["pts"][:, 2])), "normals" in m]
gt = inout.load_scene_gt(out + "/train/000000/scene_gt.json")
cam = inout.load_scene_camera(out + "/train/000000/scene_camera.json")
for im in gt:
    res["gt"][im] = [[g["obj_id"], g["cam_R_m2c"].ravel().tolist(), g["cam_t_m2c"].ravel().tolist()] for g in gt[im]]
    res["cam"][im] = [cam[im]["cam_K"].ravel().tolist(), float(cam[im]["depth_scale"]),
                      float(inout.load_depth(out + "/train/000000/depth/%06d.png" % im).max())]
print(json.dumps(res))
"""


@pytest.mark.integration
def test_bop_toolkit_reads_the_export(exported):
    tk = os.environ.get("NOCSFORGE_BOP_TOOLKIT")
    if not tk:
        pytest.skip("NOCSFORGE_BOP_TOOLKIT is not set (a folder holding bop_toolkit_lib; see docs/bop.md)")
    py = os.environ.get("NOCSFORGE_BOP_PYTHON") or str(Path(tk).parent / "bop-venv" / "bin" / "python")
    if not (Path(tk) / "bop_toolkit_lib" / "inout.py").is_file() or not Path(py).is_file():
        pytest.skip(f"no bop_toolkit_lib under {tk} or no Python at {py}")
    src, out, _ = exported
    run = subprocess.run([py, "-c", BOP_SCRIPT, str(out)], capture_output=True, text=True, cwd=tk,
                         env={**os.environ, "PYTHONPATH": tk}, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    res = json.loads(run.stdout.strip().splitlines()[-1])
    index = open_dataset(out, "bop", "train")
    for k, (n_pts, n_faces, height, normals) in res["models"].items():
        mesh = index.model_mesh(f"obj_{int(k):06d}")
        assert (n_pts, n_faces, normals) == (len(mesh.vertices), len(mesh.faces), True)
        assert height == pytest.approx(index.model_frame(int(k)).diag_mm * index.model_frame(int(k)).nocs_extents[1], rel=1e-6)
    ours = open_dataset(src, "nocsforge", "train")
    for im, gts in res["gt"].items():
        rec = ours.read(int(im))
        labs = sorted(rec.instances, key=lambda x: x.inst_id)
        for (obj_id, R, t), lab in zip(gts, labs):
            Q = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
            np.testing.assert_allclose(np.reshape(R, (3, 3)), lab.R @ Q.T, atol=1e-9)
            np.testing.assert_allclose(t, 1000 * lab.t, atol=1e-6)
        K, scale, dmax = res["cam"][im]
        assert K == rec.K.ravel().tolist() and scale == 1.0 and dmax == pytest.approx(rec.depth_m.max() * 1000, abs=0.5)
