"""Mesh folders as users have them (issue 12): orientation found from geometry in every axis
convention, the canonical-frame check, per-file overrides, decimation, flat meshes, the
seeded split after validation, symlinked folders and train-only runs."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
import yaml

from datagen.assets.mesh_folders import MeshFolderConfig, MeshLibrary, NoUsableMeshError
from nocsforge_testing.mesh_shapes import SHAPES, UPS, in_convention, rotation_z_to
from nocsforge_core.errors import ConfigError
from nocsforge_core.skips import Skipped

SYMMETRIC = ("bottle", "bowl", "can", "mug")


def _write(root, category, name, mesh):
    d = root / category
    d.mkdir(parents=True, exist_ok=True)
    mesh.export(d / name)
    return d / name


def _axis_angle_deg(v: np.ndarray) -> float:
    """Angle between NOCS y and the principal axis of the mesh's (rotationally symmetric) body."""
    c = v - v.mean(0)
    w, vecs = np.linalg.eigh(c.T @ c)
    gaps = [abs(w[i] - np.mean(np.delete(w, i))) for i in range(3)]  # the odd eigenvalue out
    a = vecs[:, int(np.argmax(gaps))]
    return float(np.degrees(np.arccos(min(abs(a[1]), 1.0))))


def _open_end_is_up(v: np.ndarray) -> bool:
    """The floor (many samples near the axis) lies at the bottom."""
    r = np.hypot(v[:, 0] - np.median(v[:, 0]), v[:, 2] - np.median(v[:, 2]))
    near = r < 0.5 * np.percentile(r, 90)
    return np.mean(v[near, 1]) < 0


@pytest.mark.slow
@pytest.mark.parametrize("category", SYMMETRIC)
def test_up_auto_finds_the_symmetry_axis_in_every_convention(tmp_path, category):
    rng = np.random.default_rng(7)
    names = {}
    for up in UPS:
        for unit, scale in (("m", 1.0), ("cm", 100.0)):
            name = f"{up[0] == '+' and 'p' or 'n'}{up[1]}-{unit}.ply"
            _write(tmp_path, category, name, in_convention(SHAPES[category](), up, rng.uniform(0, 2 * np.pi), scale))
            names[name] = (up, unit)
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), split="train")], None)
    assert lib.folders[0].resolved_up("plain") == "auto"  # the plain layout's default
    mids = lib.model_ids(category, "train")
    assert len(mids) == len(names), (mids, sorted(names))  # every convention written is read
    for mid in mids:
        obj = lib.load(mid)
        v = np.asarray(obj.mesh.vertices)
        body = v if obj.handle_faces is None else v[np.unique(obj.mesh.faces[~obj.handle_faces])]
        up, unit = names[obj.source.split("/")[-1]]
        info = obj.mesh.metadata
        assert _axis_angle_deg(body) < 2.0, (mid, up)
        assert info["orientation"] == "auto" and info["unit_guess"] == unit
        assert np.allclose(np.linalg.norm(np.ptp(v, 0)), 1.0)
        if category in ("bowl", "mug"):
            assert _open_end_is_up(body), (mid, up)
        if category == "bottle":  # the neck (narrow end) up
            top, bottom = body[body[:, 1] > 0.35], body[body[:, 1] < -0.35]
            assert np.ptp(top[:, 0]) < 0.6 * np.ptp(bottom[:, 0])
        if category == "mug":
            assert info["handle_found"] and obj.handle_faces.any()
            hx = v[np.unique(obj.mesh.faces[obj.handle_faces])][:, 0].mean()
            assert hx > 0.1 and hx > body[:, 0].mean() + 0.1, (mid, up)  # handle on +x, as the built-ins


def test_up_auto_turns_a_mug_handle_to_plus_x_like_the_builtin_mugs(tmp_path):
    from datagen.assets.procedural_meshes import builtin_model

    ref = builtin_model("mug", "train", 0)
    rv = np.asarray(ref.mesh.vertices)
    assert rv[np.unique(ref.mesh.faces[ref.handle_faces])][:, 0].mean() > 0  # the built-in side: +x
    _write(tmp_path, "mug", "m.ply", in_convention(SHAPES["mug"](handle_side=-1.0), "+y", 1.0, 1.0))
    obj = MeshLibrary([MeshFolderConfig(path=str(tmp_path), split="train")], None).load("mug-m")
    v = np.asarray(obj.mesh.vertices)
    assert v[np.unique(obj.mesh.faces[obj.handle_faces])][:, 0].mean() > 0.1


@pytest.mark.parametrize("up", ["+x", "-z"])
def test_up_auto_camera_rests_on_its_bottom(tmp_path, up):
    _write(tmp_path, "camera", "c.ply", in_convention(SHAPES["camera"](), up, 0.0, 1.0))
    obj = MeshLibrary([MeshFolderConfig(path=str(tmp_path), split="train")], None).load("camera-c")
    assert np.allclose(obj.mesh.metadata["up"], rotation_z_to(up) @ [0, 0, 1.0], atol=1e-6)
    assert obj.mesh.metadata["orientation"].startswith("stable_pose")


def test_lying_bottle_with_a_wrong_up_is_caught_by_the_canonical_frame_check(tmp_path):
    """A y-up bottle in a folder declared z-up: normalised lying down, skipped "orientation"."""
    _write(tmp_path, "bottle", "lying.ply", in_convention(SHAPES["bottle"](), "+y", 0.3, 1.0))
    _write(tmp_path, "bottle", "fine.ply", in_convention(SHAPES["bottle"](), "+z", 0.3, 1.0))
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None)
    report = lib.validate(["bottle"], ["train"])
    assert report.skipped == {"orientation": 1} and "orientation: 1" in report.summary()
    assert lib.model_ids("bottle", "train") == ["bottle-fine"]
    with pytest.raises(Skipped) as e:
        lib.load("bottle-lying")
    assert e.value.reason == "orientation" and "not round about NOCS y" in e.value.detail
    # the same file under up: auto is fixed
    auto = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="auto", split="train")], None)
    assert _axis_angle_deg(np.asarray(auto.load("bottle-lying").mesh.vertices)) < 2.0


def test_overrides_win_over_the_folder_and_are_validated(tmp_path):
    _write(tmp_path, "bottle", "a.ply", in_convention(SHAPES["bottle"](), "+y", 0.0, 1.0))
    _write(tmp_path, "bottle", "b.ply", in_convention(SHAPES["bottle"](), "-x", 0.0, 1.0))
    _write(tmp_path, "bottle", "c.ply", in_convention(SHAPES["can"](), "+z", 0.0, 1.0))
    (tmp_path / "bottle" / "a.nocs.yaml").write_text(yaml.safe_dump({"up": "+y", "unit": "mm"}))
    (tmp_path / "bottle" / "orientation.yaml").write_text(yaml.safe_dump(
        {"b.ply": {"up": "-x", "front": "-z"}, "c.ply": {"category": "can"}, "a.ply": {"up": "-x", "skip": False}}))
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None)
    a, b = lib.load("bottle-a"), lib.load("bottle-b")  # the sidecar's up beats orientation.yaml's
    assert lib.entry("bottle-a").how == "override" and a.mesh.metadata["up"] == [0.0, 1.0, 0.0]
    assert b.mesh.metadata["up"] == [-1.0, 0.0, 0.0] and _axis_angle_deg(np.asarray(b.mesh.vertices)) < 1e-6
    assert lib.model_ids("can", "train") == ["bottle-c"] and lib.entry("bottle-c").category == "can"
    (tmp_path / "bottle" / "a.nocs.yaml").write_text(yaml.safe_dump({"skip": "a broken scan"}))
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None)
    with pytest.raises(Skipped) as e:
        lib.load("bottle-a")
    assert e.value.reason == "override" and "a broken scan" in e.value.detail
    (tmp_path / "bottle" / "a.nocs.yaml").write_text(yaml.safe_dump({"up": "+w"}))
    with pytest.raises(ConfigError, match=r"(?s)a\.nocs\.yaml.*up"):
        MeshLibrary([MeshFolderConfig(path=str(tmp_path))], None)
    (tmp_path / "bottle" / "a.nocs.yaml").write_text(yaml.safe_dump({"colour": "red"}))
    with pytest.raises(ConfigError, match="colour"):
        MeshLibrary([MeshFolderConfig(path=str(tmp_path))], None)


def test_heavy_mesh_is_decimated_and_keeps_its_nocs_box(tmp_path):
    rings = np.linspace(0.0, 0.2, 60)  # a scan-like dense can: 24k faces
    heavy = trimesh.creation.revolve(np.c_[np.r_[0, np.full(60, 0.04), 0], np.r_[0, rings, 0.2]], sections=200)
    _write(tmp_path, "can", "heavy.ply", heavy)
    full = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None).load("can-heavy")
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train", face_budget=2000)], None)
    light = lib.load("can-heavy")
    info = light.mesh.metadata
    assert info["source_faces"] == len(heavy.faces) > 20000 and len(light.mesh.faces) <= 2000
    assert info["faces"] == len(light.mesh.faces)
    # the NOCS box (extents) within 1 % of the undecimated one
    assert np.allclose(np.ptp(light.mesh.vertices, 0), np.ptp(full.mesh.vertices, 0), rtol=0.01, atol=0.005)


def test_large_texture_is_downscaled(tmp_path):
    from PIL import Image
    from trimesh.visual.material import SimpleMaterial
    from trimesh.visual.texture import TextureVisuals

    m = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=32)
    uv = np.stack([np.arctan2(m.vertices[:, 1], m.vertices[:, 0]) / (2 * np.pi) + 0.5,
                   m.vertices[:, 2] / 0.1 + 0.5], 1)
    img = Image.fromarray(np.random.default_rng(0).integers(0, 255, (300, 600, 3), dtype=np.uint8))
    m.visual = TextureVisuals(uv=uv, material=SimpleMaterial(image=img))
    (tmp_path / "can").mkdir()
    m.export(tmp_path / "can" / "t.obj")
    obj = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train", max_texture_px=128)],
                      None).load("can-t")
    assert obj.mesh.metadata["texture_size"] == [[600, 300], [128, 64]]
    assert obj.mesh.visual.material.baseColorTexture.size == (128, 64)


@pytest.mark.parametrize("mesh", [
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]),  # one triangle
    trimesh.creation.box(extents=[1.0, 1.0, 0.001]),  # a flat box
    trimesh.creation.box(extents=[1.0, 1.0, 0.001]).apply_transform(
        trimesh.transformations.rotation_matrix(0.7, [1, 1, 0])),  # tilted: its bounding box is not flat
], ids=["triangle", "flat_box", "tilted_sheet"])
def test_zero_thickness_mesh_is_rejected(tmp_path, mesh):
    _write(tmp_path, "bottle", "thin.ply", mesh)
    _write(tmp_path, "bottle", "ok.ply", SHAPES["bottle"]())
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="train")], None)
    report = lib.validate(["bottle"], ["train"])
    assert report.skipped == {"flat": 1}
    assert lib.model_ids("bottle", "train") == ["bottle-ok"]


def test_seeded_split_is_drawn_after_validation(tmp_path):
    """With two good and three broken bottles, val gets a good one (not a broken one)."""
    for i in range(2):
        _write(tmp_path, "bottle", f"good{i}.ply", SHAPES["bottle"]())
    for i in range(3):
        (tmp_path / "bottle" / f"bad{i}.obj").write_text("")
    cfg = MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="seeded", val_fraction=0.5)
    for seed in range(4):
        cfg = cfg.model_copy(update={"split_seed": seed})
        lib = MeshLibrary([cfg], tmp_path / f"cache{seed}")
        lib.validate(["bottle"])
        train, val = lib.model_ids("bottle", "train"), lib.model_ids("bottle", "val")
        assert len(train) == len(val) == 1 and not (set(train) | set(val)) & {f"bottle-bad{i}" for i in range(3)}
        worker = MeshLibrary([cfg], tmp_path / f"cache{seed}")  # a worker: same lists, nothing loaded
        assert worker.model_ids("bottle", "val") == val and worker.model_ids("bottle", "train") == train


def test_directory_symlinks_are_followed_once(tmp_path):
    scans = tmp_path / "scans" / "set1"
    _write(scans, "b", "x.ply", SHAPES["bottle"]())
    (scans / "b" / "loop").symlink_to(scans, target_is_directory=True)  # a loop
    root = tmp_path / "lib"
    (root / "bottle").mkdir(parents=True)
    (root / "bottle" / "set1").symlink_to(scans / "b", target_is_directory=True)
    lib = MeshLibrary([MeshFolderConfig(path=str(root), up="+z", front="-y", split="train")], None)
    assert lib.model_ids("bottle", "train") == ["bottle-set1-x"]


def test_train_only_needs_no_val_mesh(tmp_path):
    _write(tmp_path, "bottle", "only.ply", SHAPES["bottle"]())
    lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), up="+z", front="-y", split="seeded", val_fraction=0.0)], None)
    report = lib.validate(["bottle"], ["train"])
    assert report.usable == {"bottle": {"train": 1}}
    with pytest.raises(NoUsableMeshError, match="val: none indexed"):
        lib.validate(["bottle"], ["train", "val"])


def test_default_cache_is_the_users(monkeypatch, tmp_path):
    from datagen.assets.cache import default_cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "nocsforge"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "nocsforge"
