"""Issue 27: input budgets hold whatever the input's shape.

- ``face_budget`` also on a mesh of long thin triangles, where quadric decimation stalls
  (it refuses every collapse leaving a sliver): vertex clustering takes it under budget, or
  the mesh is skipped with its reason;
- a frame's memory, estimated from its size, is checked against what the machine has before
  the first frame;
- a YAML file's size and node count.
"""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import trimesh

from datagen.assets.mesh_clean import prepare_mesh
from datagen.assets.mesh_simplify import cluster, simplify
from nocsforge_core.skips import Skipped
from nocsforge_testing.mesh_shapes import thin_cylinder


def test_quadric_decimation_stalls_on_thin_triangles():
    """The cause: on this mesh the decimator alone stays far over budget."""
    m = thin_cylinder(6000)
    f = np.asarray(m.faces)
    _, faces, _, _ = simplify(np.asarray(m.vertices), f, np.zeros((len(m.vertices), 2)), np.zeros(len(f), bool), 300)
    assert len(faces) > 2 * 300


@pytest.mark.parametrize("budget", [100, 300])
def test_face_budget_holds_for_thin_triangles(tmp_path, caplog, budget):
    path = tmp_path / "thin.obj"
    thin_cylinder(6000).export(path)  # 12,000 faces; quadric decimation alone stops near 950
    with caplog.at_level(logging.WARNING):
        arrays = prepare_mesh(path, face_budget=budget)
    info = json.loads(bytes(arrays["info_json"]))
    assert info["source_faces"] == 12000 and 0 < len(arrays["faces"]) <= budget
    assert info["simplified"] == "clustered"
    assert any("quadric decimation stops at" in r.getMessage() and str(path) in r.getMessage() for r in caplog.records)
    ext = trimesh.Trimesh(arrays["vertices"], arrays["faces"], process=False).extents
    # still the cylinder: width / height 0.06 / 0.2 (NOCS: unit diagonal), within a grid cell or two
    assert abs(ext[0] / ext[1] - 0.3) < 0.05 and abs(ext[2] / ext[1] - 0.3) < 0.05
    assert abs(np.linalg.norm(ext) - 1) < 1e-6


def test_a_mesh_that_cannot_fit_its_budget_is_skipped(tmp_path):
    path = tmp_path / "thin.obj"
    thin_cylinder(3000).export(path)
    with pytest.raises(Skipped) as err:
        prepare_mesh(path, face_budget=1)
    assert err.value.reason == "too_many_faces" and "cannot be simplified to face_budget=1" in str(err.value)


def test_cluster_merges_by_cell_and_keeps_attributes():
    """Hand-checked: a unit square of two triangles plus a sliver whose corner 4 lies 1e-4 above
    corner 3. The finest grid (4096 cells per diagonal, 3.5e-4 m) merges 3 and 4, the sliver
    collapses and is dropped; the merged vertex is their mean with vertex 3's attribute; a face
    is labelled when two of its vertices' first source faces were."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [1, 1.0001, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2], [1, 4, 3]])
    attrs = np.arange(5)[:, None].astype(float) * 10
    nv, nf, na, nl = cluster(v, f, attrs, np.array([False, False, True]), face_budget=2)
    assert len(nv) == 4 and len(nf) == 2
    k = int(np.argmax(nv[:, 1] + nv[:, 0]))
    assert np.allclose(nv[k], [1, 1.00005, 0]) and na[k, 0] == 30.0
    assert nl.tolist() == [False, True]
    assert cluster(v, f, attrs, np.zeros(3, bool), face_budget=1)[1].shape == (0, 3)  # even 2 cells: 2 faces


# -- a frame's memory against the budget, before the first frame ------------------------------
@pytest.mark.parametrize("size, workers, budget_mb, refused", [
    ((4096, 4096), 1, 8000, True),     # ~13 GB a frame: the 12.4 GB case
    ((4096, 4096), 1, 16000, False),
    ((2048, 2048), 2, 5000, True),     # ~3.5 GB a worker process, two of them
    ((2048, 2048), 1, 5000, False),
    ((640, 480), 8, 3000, True),
    ((640, 480), 4, 3000, False),
])
def test_frame_memory_is_checked_before_the_first_frame(tmp_path, capsys, monkeypatch, size, workers, budget_mb,
                                                        refused):
    from datagen.preflight import check_frame_memory, frame_memory_estimate
    from nocsforge.cli import main

    import datagen.executors as ex

    monkeypatch.setattr(ex, "run_frames", lambda *a, **k: pytest.fail("a frame was started"))
    monkeypatch.setenv("NOCSFORGE_MAX_FRAME_MEMORY_MB", str(budget_mb))
    w, h = size
    scene = tmp_path / "big.yaml"
    scene.write_text(f"camera: {{width: {w}, height: {h}}}\n")
    need = frame_memory_estimate(w, h) * workers
    assert refused == (need > budget_mb * (1 << 20))
    if not refused:
        from datagen.config import load_scene
        check_frame_memory(load_scene(scene), workers)
        return
    rc = main(["generate", "--scene", str(scene), "--out", str(tmp_path / "o"), "--frames", "2",
               "--workers", str(workers), "--no-progress"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    per = frame_memory_estimate(w, h) / (1 << 30)
    assert lines[0].startswith(f"error: camera {w}x{h}: a frame needs about {per:.1f} GB per worker process "
                               f"({workers} x {per:.1f} = {need / (1 << 30):.1f} GB), more than the "
                               f"{budget_mb / 1024:.1f} GB of NOCSFORGE_MAX_FRAME_MEMORY_MB"), err
    assert not (tmp_path / "o").exists()


def test_the_frame_memory_budget_defaults_to_the_memory_available():
    from nocsforge_core.budgets import available_memory_bytes, frame_memory_budget

    avail = available_memory_bytes()
    budget, source = frame_memory_budget()
    assert source == "available memory" and avail is not None and abs(budget - avail) < 0.1 * avail  # it moves
    with open("/proc/meminfo") as f:
        total = int(next(ln for ln in f if ln.startswith("MemTotal:")).split()[1]) * 1024
    assert 0 < avail <= total


# -- textures trimesh would drop without a word ----------------------------------------------
def _png_bomb(path, w: int, h: int) -> None:
    """A 1-bit PNG of ``w`` x ``h`` zeros: a few tens of KB that decode to w*h pixels."""
    import struct
    import zlib

    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(9)
    row = b"\x00" * (1 + (w + 7) // 8)
    raw = b"".join(comp.compress(row) for _ in range(h)) + comp.flush()
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 1, 0, 0, 0, 0))
                     + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


def _textured_box(folder, texture_name: str):
    from PIL import Image

    box = trimesh.creation.box((0.1, 0.2, 0.15))
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["mtllib m.mtl", "usemtl m"] + [f"v {x} {y} {z}" for x, y, z in box.vertices]
    lines += [f"vt {u} {v}" for u, v in uv] + [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in box.faces]
    (folder / "m.obj").write_text("\n".join(lines) + "\n")
    (folder / "m.mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {texture_name}\n")
    Image.new("RGB", (8, 8), (200, 10, 10)).save(folder / "fine.png")
    return folder / "m.obj"


@pytest.mark.parametrize("texture, says", [
    ("bomb.png", "exceeds limit of 178956970 pixels"),      # 400M pixels in ~50 KB
    ("../../../outside.png", "lies outside the mesh folder"),  # exists, out of the sandbox
    ("fine.png", None),
])
def test_refused_textures_skip_their_mesh_with_a_reason(tmp_path, texture, says):
    from PIL import Image

    obj = _textured_box(tmp_path / "lib" / "thing" / "models", texture)
    _png_bomb(obj.parent / "bomb.png", 20000, 20000)
    Image.new("RGB", (8, 8), (0, 200, 0)).save(tmp_path / "outside.png")
    if says is None:
        arrays = prepare_mesh(obj, sandbox=tmp_path / "lib" / "thing")
        assert "uv" in arrays and json.loads(bytes(arrays["info_json"]))["texture_size"] == [[8, 8], [8, 8]]
        return
    with pytest.raises(Skipped) as err:
        prepare_mesh(obj, sandbox=tmp_path / "lib" / "thing")
    assert err.value.reason == "texture_refused" and says in str(err.value) and str(obj) in str(err.value)


def test_a_png_bomb_background_is_skipped_before_it_is_decoded(tmp_path):
    """A 30000 x 30000 PNG of ~100 KB (2.7 GB once decoded to BGR) as a background's colour: skipped as
    unreadable from its header, with the memory of a normal frame (it used to be decoded, then
    found not to match its depth; under a memory cap the decoder crashed the run)."""
    import resource

    import cv2
    from datagen.assets.background_folders import BackgroundFolderConfig, BackgroundLibrary

    bg = tmp_path / "bg"
    bg.mkdir()
    (bg / "intrinsics.yaml").write_text("fx: 60\nfy: 60\ncx: 48\ncy: 36\n")
    for k in range(2):
        cv2.imwrite(str(bg / f"{k:04d}_color.png"), np.full((72, 96, 3), 120, np.uint8))
        cv2.imwrite(str(bg / f"{k:04d}_depth.png"), np.full((72, 96), 1000, np.uint16))
    _png_bomb(bg / "0001_color.png", 30_000, 30_000)
    lib = BackgroundLibrary([BackgroundFolderConfig(path=str(bg))])
    ids = sorted(set(lib.ids("train")) | set(lib.ids("val")))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    outcomes = {}
    for i in ids:
        try:
            outcomes[i] = lib.load(i).rgb.shape
        except Skipped as err:
            outcomes[i] = (err.reason, str(err))
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    bombed = [v for v in outcomes.values() if isinstance(v[0], str)]
    assert len(bombed) == 1 and bombed[0][0] == "unreadable" and "0001_color.png" in bombed[0][1], outcomes
    assert "exceeds limit" in bombed[0][1] and (72, 96, 3) in outcomes.values()
    assert grown_mb < 200, grown_mb
