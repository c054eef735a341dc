"""Real bottles that are not round (issue 28): elliptical cross-sections at random orientations
come out upright under ``up: auto`` (long axis up, neck up, widest face to the front, the same
frame from every orientation), the roundness is measured and recorded, not a gate, when the
axis is settled, and a lying mesh under a wrong folder up is still caught."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from datagen.assets.mesh_folders import MeshFolderConfig, MeshLibrary
from nocsforge_core.skips import Skipped


def squeeze_bottle(squash: float = 0.6) -> trimesh.Trimesh:
    """A bottle along +z, neck up, its section an ellipse with axes 1 : ``squash`` (x : y)."""
    profile = np.array([[0, 0], [0.045, 0], [0.047, 0.03], [0.045, 0.16], [0.016, 0.21], [0.013, 0.25]])
    m = trimesh.creation.revolve(profile, sections=64)
    m.apply_scale([1.0, squash, 1.0])
    return m


def _write(root, name, mesh):
    (root / "bottle").mkdir(parents=True, exist_ok=True)
    mesh.export(root / "bottle" / name)


def _match_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Largest nearest-neighbour distance between two normalised vertex sets, the better of
    b and b turned half a turn about y (the ellipse's own symmetry)."""
    flip = b * [-1.0, 1.0, -1.0]
    return min(float(cKDTree(x).query(a)[0].max()) for x in (b, flip))


def test_non_round_bottles_at_random_orientations_come_out_upright_and_alike(tmp_path):
    rng = np.random.default_rng(5)
    base = squeeze_bottle()
    for k in range(3):
        m = base.copy()
        m.apply_transform(np.block([[Rotation.random(random_state=rng).as_matrix(), np.zeros((3, 1))],
                                    [np.zeros((1, 3)), np.ones((1, 1))]]))
        m.apply_scale(100.0 if k == 1 else 1.0)  # one in centimetres
        _write(tmp_path, f"b{k}.ply", m)
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="auto", split="train")], None)
    report = lib.validate(["bottle"], ["train"])
    assert report.skipped == {}, report.summary()
    verts = []
    for k in range(3):
        obj = lib.load(f"bottle-b{k}")
        v = np.asarray(obj.mesh.vertices)
        ext = np.ptp(v, axis=0)
        assert ext[1] == ext.max()                                   # long axis on NOCS y
        top, bottom = v[v[:, 1] > v[:, 1].max() - 0.05], v[v[:, 1] < v[:, 1].min() + 0.05]
        assert np.abs(top[:, [0, 2]]).max() < np.abs(bottom[:, [0, 2]]).max()  # the neck is up
        assert ext[0] > 1.4 * ext[2]                                 # widest face to the front: x wide, z thin
        info = obj.mesh.metadata
        assert info["orientation"] == "auto (long axis)" and info["roundness"] > 0.04
        assert info["frame_check"].startswith("auto (measured: not round")
        verts.append(v)
    assert _match_deg(verts[0], verts[1]) < 0.02 and _match_deg(verts[0], verts[2]) < 0.02  # one frame


def test_a_stated_up_settles_a_non_round_bottle_and_a_lying_one_is_still_caught(tmp_path):
    _write(tmp_path, "upright.ply", squeeze_bottle())                       # +z up, as the folder says
    lying = squeeze_bottle()
    lying.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    _write(tmp_path, "lying.ply", lying)                                    # its axis along -y
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None)
    obj = lib.load("bottle-upright")
    assert obj.mesh.metadata["frame_check"].startswith("long axis on y")
    assert obj.mesh.metadata["long_axis_from_y_deg"] < 1.0 and obj.mesh.metadata["xz_ratio"] < 0.7
    with pytest.raises(Skipped) as e:
        lib.load("bottle-lying")
    assert e.value.reason == "orientation"
    # a per-file override wins whatever the geometry says, and the record says it decided
    (tmp_path / "bottle" / "lying.nocs.yaml").write_text("up: '-y'\nfront: '+z'\n")
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None)
    obj = lib.load("bottle-lying")
    assert obj.mesh.metadata["frame_check"].startswith("override (measured: not round")
    assert np.ptp(np.asarray(obj.mesh.vertices), axis=0).argmax() == 1


def test_the_card_and_assets_json_report_the_measures_and_what_decided(tmp_path):
    from datagen.assets_audit import _lines, audit

    m = squeeze_bottle()
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # lying in the file
    _write(tmp_path / "scans", "squeeze.ply", m)
    records = audit(str(tmp_path / "scans"), tmp_path / "audit", cache_dir=tmp_path / "cache", log=lambda *a: None)
    (rec,) = records
    assert rec["skipped"] is None and rec["orientation"] == "auto (long axis)"
    assert rec["roundness"] > 0.04 and rec["xz_ratio"] < 0.7 and rec["axis_from_y_deg"] < 1.0
    assert rec["frame_check"].startswith("auto (measured: not round")
    assert "frame: auto" in _lines(rec)[-1]
    assert '"frame_check"' in (tmp_path / "audit" / "assets.json").read_text()
