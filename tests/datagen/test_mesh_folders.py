"""Mesh folders -> ObjectModels: layouts, NOCS normalisation, cleaning, textures, cache,
splits, broken files, mug handles. Fixtures are small real-format files written here."""
from __future__ import annotations

import logging
import os

import numpy as np
import pytest
import trimesh
from PIL import Image
from pydantic import ValidationError

from datagen.assets import mesh_clean
from datagen.assets.mesh_clean import canonical_rotation, find_handle_faces, prepare_mesh
from datagen.assets.mesh_folders import (
    MeshFolderConfig,
    MeshLibrary,
    NoUsableMeshError,
    detect_mesh_layout,
    seeded_val_ids,
)
from nocsforge_core.categories import MUG_ID
from nocsforge_core.skips import Skipped

RED, BLUE = (255, 0, 0), (0, 0, 255)
BOX_LO, BOX_HI = np.array([1.0, 2.0, 3.0]), np.array([3.0, 6.0, 4.0])  # extents (2, 4, 1)
SHAPENET_IDS = {"02876657": ["b0", "b1", "b2", "b3", "b4", "b5"], "03797390": ["m0"], "04379243": ["t0"]}


# --------------------------------------------------------------------------- fixture writers


def _soup_box(lo=BOX_LO, hi=BOX_HI):
    """A closed box as a triangle soup (36 corners, no shared vertices), outward winding."""
    box = trimesh.creation.box(bounds=[lo, hi])
    return box.vertices[box.faces.ravel()], np.arange(36).reshape(-1, 3), box.face_normals


def write_textured_box(obj_path, texture_rel="tex.png", lo=BOX_LO, hi=BOX_HI, green_bottom=False):
    """OBJ + MTL + PNG: the +y faces sample the red upper half of the texture, the rest blue;
    green_bottom: the -y faces use a second, colour-only material (Kd green) instead."""
    obj_path.parent.mkdir(parents=True, exist_ok=True)
    tex_path = obj_path.parent / texture_rel
    tex_path.parent.mkdir(parents=True, exist_ok=True)
    img = np.zeros((8, 8, 3), np.uint8)
    img[:4], img[4:] = RED, BLUE
    Image.fromarray(img).save(tex_path)
    mtl = obj_path.with_suffix(".mtl")
    mtl.write_text(f"newmtl skin\nKd 1 1 1\nmap_Kd {texture_rel}\nnewmtl flat\nKd 0 1 0\n")
    v, f, n = _soup_box(lo, hi)
    uv = np.where((np.repeat(n, 3, axis=0)[:, 1] > 0.5)[:, None], [0.25, 0.75], [0.75, 0.25])
    lines = [f"mtllib {mtl.name}", "usemtl skin"]
    lines += [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += [f"vt {a} {b}" for a, b in uv]
    bottom = n[:, 1] < -0.5 if green_bottom else np.zeros(len(f), bool)
    lines += [f"f {a+1}/{a+1} {b+1}/{b+1} {c+1}/{c+1}" for a, b, c in f[~bottom]]
    if bottom.any():
        lines += ["usemtl flat"] + [f"f {a+1} {b+1} {c+1}" for a, b, c in f[bottom]]
    obj_path.write_text("\n".join(lines) + "\n")


def make_mug(fused=False, handle_axis=(1.0, 0.0)):
    """A cylinder body (r 0.3, h 0.8, axis y) plus a torus handle; (mesh, handle face mask).

    fused: join handle and body into one connected component with two bridge triangles (as
    a modelled mug whose handle is stitched on) instead of two separate shells.
    """
    body = trimesh.creation.cylinder(radius=0.3, height=0.8, sections=64)
    body.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    ring = trimesh.creation.torus(0.15, 0.04, major_sections=48, minor_sections=16)
    ring.apply_translation([0.44 if fused else 0.42, 0.0, 0.0])
    angle = np.arctan2(-handle_axis[1], handle_axis[0])
    ring.apply_transform(trimesh.transformations.rotation_matrix(angle, [0, 1, 0]))
    v = np.vstack([body.vertices, ring.vertices])
    f = np.vstack([body.faces, ring.faces + len(body.vertices)])
    handle = np.r_[np.zeros(len(body.faces), bool), np.ones(len(ring.faces), bool)]
    if fused:
        c1, c2 = body.faces[0][:2]
        t1, t2 = ring.faces[0][:2] + len(body.vertices)
        f = np.vstack([f, [[c2, c1, t1], [t1, t2, c2]]])
        handle = np.r_[handle, False, False]
    return trimesh.Trimesh(v, f, process=False), handle


def write_shapenet(root):
    for synset, ids in SHAPENET_IDS.items():
        for i, mid in enumerate(ids):
            d = root / synset / mid
            write_textured_box(d / "models" / "model_normalized.obj", "../images/texture0.png",
                               lo=BOX_LO, hi=BOX_HI + [0.1 * i, 0, 0])
    (root / "02876657" / "no_model_here").mkdir()


def write_plain(root):
    (root / "bowl").mkdir(parents=True)
    bowl = trimesh.creation.icosphere(subdivisions=1)
    bowl.visual.vertex_colors = np.tile([10, 200, 30, 255], (len(bowl.vertices), 1))
    bowl.export(root / "bowl" / "green.ply")
    (root / "can" / "sub dir").mkdir(parents=True)
    trimesh.creation.cylinder(radius=1.0, height=3.0).export(root / "can" / "sub dir" / "tin.stl")
    (root / "camera").mkdir()
    trimesh.creation.box(extents=[3, 2, 1]).export(root / "camera" / "cam.off")
    (root / "laptop").mkdir()
    scene = trimesh.Scene()
    for name, ext, at, rgba in (("base", [2, 0.1, 1.5], [0, 0, 0], [250, 0, 0, 255]),
                                ("lid", [2, 1.5, 0.1], [0, 0.75, -0.75], [0, 0, 250, 255])):
        part = trimesh.creation.box(extents=ext)
        part.visual.vertex_colors = np.tile(rgba, (8, 1))
        scene.add_geometry(part, node_name=name, geom_name=name,
                           transform=trimesh.transformations.translation_matrix(at))
    scene.export(root / "laptop" / "book.glb")
    write_textured_box(root / "distractor" / "crate.obj")
    (root / "notes").mkdir()  # not a category: ignored
    mug, _ = make_mug()
    (root / "mug").mkdir()
    mug.export(root / "mug" / "cup.ply")
    (root / "mug" / "empty.obj").write_text("")
    (root / "mug" / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n")
    (root / "mug" / "garbage.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n" + bytes(range(256)) * 4)
    (root / "mug" / "garbage.obj").write_bytes(bytes(range(128, 256)) * 16)
    (root / "mug" / "line.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    base = tmp_path_factory.mktemp("meshes")
    write_shapenet(base / "shapenet")
    write_plain(base / "plain")
    nocs = base / "nocs" / "obj_models"
    for split, ids in (("train", ["n0", "n1"]), ("val", ["n2"])):
        for mid in ids:
            write_textured_box(nocs / split / "02946921" / mid / "model.obj")
    return base


def shapenet_lib(trees, **kw):
    # The fixtures are boxes in every category (about textures, layouts and caches, not about
    # orientation): the canonical-frame check is off for them (tested in test_mesh_orient.py).
    return MeshLibrary([MeshFolderConfig(check_frame=False, path=str(trees / "shapenet"), **kw)], cache_dir=None)


# --------------------------------------------------------------------------- layouts, frames


def test_layouts_are_detected(trees):
    assert detect_mesh_layout(trees / "shapenet") == "shapenet"
    assert detect_mesh_layout(trees / "nocs") == "nocs"
    assert detect_mesh_layout(trees / "nocs" / "obj_models") == "nocs"
    assert detect_mesh_layout(trees / "plain") == "plain"


def test_folders_and_builtin_meshes_are_mesh_sources(trees):
    from datagen.assets.sources import BuiltinMeshes, MeshSource

    assert isinstance(MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"))], None), MeshSource)
    assert isinstance(BuiltinMeshes(), MeshSource)
    assert BuiltinMeshes().load("nf-mug-val-0003").model_id == "nf-mug-val-0003"


def test_shapenet_mesh_is_nocs_normalised_and_keeps_its_texture(trees):
    lib = shapenet_lib(trees)
    assert lib.model_ids("mug", "train") + lib.model_ids("mug", "val") == ["m0"]
    obj = lib.load("m0")
    assert (obj.category, obj.cls_id, obj.synset) == ("mug", MUG_ID, "03797390")
    assert obj.source.endswith("03797390/m0/models/model_normalized.obj")
    v = obj.mesh.vertices
    np.testing.assert_allclose(v.min(0) + v.max(0), 0.0, atol=1e-12)  # tight box centred
    np.testing.assert_allclose(np.linalg.norm(v.max(0) - v.min(0)), 1.0, atol=1e-12)  # unit diagonal
    np.testing.assert_allclose(obj.extents, np.array([2.0, 4.0, 1.0]) / np.sqrt(21.0), atol=1e-9)
    # Texture kept (8x8, via ../images/texture0.png), not baked to colours.
    assert obj.mesh.visual.kind == "texture"
    assert obj.mesh.visual.material.baseColorTexture.size == (8, 8)
    colours = obj.mesh.visual.to_color().vertex_colors[obj.mesh.faces[:, 0], :3]
    up = obj.mesh.face_normals[:, 1] > 0.99
    assert up.sum() == 2 and (colours[up] == RED).all() and (colours[~up] == BLUE).all()
    assert obj.mesh.metadata["double_sided"] is False  # a closed box
    assert obj.handle_faces is not None and obj.handle_faces.shape == (len(obj.mesh.faces),)
    assert not obj.handle_faces.any()  # a box is not round: no hull to stick out of


def test_canonical_axes_map_to_nocs(trees, tmp_path):
    R = canonical_rotation("+z", "+x")
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 1, 0])  # up -> +y
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 0, -1])  # front -> -z
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(canonical_rotation("+y", "-z"), np.eye(3))
    write_textured_box(tmp_path / "bottle" / "box.obj")
    lib = MeshLibrary([MeshFolderConfig(check_frame=False, path=str(tmp_path), up="+z", front="+x")], None)
    obj = lib.load(lib.model_ids("bottle", "train")[0])
    # Source extents (2, 4, 1): NOCS x = -src y, y = src z, z = -src x.
    np.testing.assert_allclose(obj.extents, np.array([4.0, 1.0, 2.0]) / np.sqrt(21.0), atol=1e-9)
    colours = obj.mesh.visual.to_color().vertex_colors[obj.mesh.faces[:, 0], :3]
    red = (colours == RED).all(1)
    np.testing.assert_allclose(obj.mesh.face_normals[red], [[-1, 0, 0]] * 2, atol=1e-9)  # src +y face


def test_plain_folder_reads_every_format_with_colours(trees):
    lib = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"), split="train")], None)
    ids = {c: lib.model_ids(c, "train") for c in ("bowl", "can", "camera", "laptop", "distractor")}
    assert ids == {"bowl": ["bowl-green"], "can": ["can-sub_dir-tin"], "camera": ["camera-cam"],
                   "laptop": ["laptop-book"], "distractor": ["distractor-crate"]}
    assert lib.model_ids("bowl", "val") == []  # split: train puts everything in train
    bowl = lib.load("bowl-green")
    assert bowl.mesh.visual.kind == "vertex" and (bowl.mesh.visual.vertex_colors == [10, 200, 30, 255]).all()
    assert bowl.handle_faces is None
    can = lib.load("can-sub_dir-tin")  # STL: no colour -> a uniform default colour
    assert can.mesh.visual.kind == "vertex" and len(np.unique(can.mesh.visual.vertex_colors, axis=0)) == 1
    np.testing.assert_allclose(np.sort(can.extents), np.sort([2, 2, 3] / np.sqrt(17.0)), atol=1e-6)
    laptop = lib.load("laptop-book")  # GLB scene: two parts, node transforms baked, colours per part
    vc, lv = laptop.mesh.visual.vertex_colors, laptop.mesh.vertices
    assert (vc[lv[:, 1] > 0.2] == [0, 0, 250, 255]).all()  # only the lid reaches up there
    assert (vc[lv[:, 2] > lv[:, 2].max() - 1e-9] == [250, 0, 0, 255]).all()  # the base's front edge
    crate = lib.load("distractor-crate")
    assert (crate.cls_id, crate.synset, crate.category) == (0, "00000000", "distractor")
    for obj in (bowl, can, laptop, crate, lib.load("camera-cam")):
        v = obj.mesh.vertices
        np.testing.assert_allclose(np.linalg.norm(v.max(0) - v.min(0)), 1.0, atol=1e-12)
        np.testing.assert_allclose(v.max(0) + v.min(0), 0.0, atol=1e-12)
        assert obj.model_id.replace("-", "").replace("_", "").replace(".", "").isalnum()


def test_nocs_layout_takes_train_and_val_from_its_folders(trees):
    lib = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "nocs"))], None)
    assert lib.model_ids("can", "train") == ["n0", "n1"] and lib.model_ids("can", "val") == ["n2"]
    assert lib.load("n2").synset == "02946921"


# --------------------------------------------------------------------------- cleaning


def test_cleaning_merges_soup_drops_degenerate_and_fixes_winding(tmp_path):
    v, f, _ = _soup_box()
    f = f.copy()
    f[[1, 4, 7]] = f[[1, 4, 7]][:, ::-1]  # three inverted faces
    v = np.vstack([v, [[9, 2, 3], [9, 2, 3], [9, 4, 3]]])  # plus a zero-area face far out
    f = np.vstack([f, [[36, 37, 38]], f[:1]])  # and a duplicate face
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "box.ply")
    arrays = prepare_mesh(tmp_path / "box.ply")
    mesh, handle, info = mesh_clean.mesh_from_arrays(arrays)
    assert handle is None and info["source_faces"] == 14
    assert len(mesh.vertices) == 8 and len(mesh.faces) == 12  # corners merged, extras dropped
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0  # outward
    assert mesh.metadata["double_sided"] is False
    np.testing.assert_allclose(mesh.extents, np.array([2.0, 4.0, 1.0]) / np.sqrt(21.0), atol=1e-12)
    np.testing.assert_allclose(mesh.bounds.sum(0), 0.0, atol=1e-12)  # tight after the drop


def test_open_shell_is_marked_double_sided(tmp_path):
    v, f, n = _soup_box()
    keep = np.repeat(n, 3, axis=0)[::3, 1] < 0.5  # drop the two top faces: an open box
    trimesh.Trimesh(v, f[keep], process=False).export(tmp_path / "open.ply")
    mesh, _, _ = mesh_clean.mesh_from_arrays(prepare_mesh(tmp_path / "open.ply"))
    assert mesh.metadata["double_sided"] is True
    write_textured_box(tmp_path / "t" / "open.obj")
    text = (tmp_path / "t" / "open.obj").read_text().splitlines()
    (tmp_path / "t" / "open.obj").write_text("\n".join(text[:-2]) + "\n")  # drop two faces
    mesh, _, _ = mesh_clean.mesh_from_arrays(prepare_mesh(tmp_path / "t" / "open.obj"))
    assert mesh.metadata["double_sided"] is True and mesh.visual.material.doubleSided is True


def test_multi_material_obj_is_packed_into_one_atlas(tmp_path):
    write_textured_box(tmp_path / "two.obj", green_bottom=True)
    mesh, _, info = mesh_clean.mesh_from_arrays(prepare_mesh(tmp_path / "two.obj"))
    assert info["parts"] == 2 and mesh.visual.kind == "texture"
    colours = mesh.visual.to_color().vertex_colors[mesh.faces[:, 0], :3]
    ny = mesh.face_normals[:, 1]
    assert (colours[ny > 0.99] == RED).all() and (colours[ny < -0.99] == (0, 255, 0)).all()
    assert (colours[np.abs(ny) < 0.01] == BLUE).all() and (np.abs(ny) < 0.01).sum() == 8


def _texel(image, uv):
    """Nearest texel (RGB) of a PIL image at UV (v up, as OBJ and glTF loaders give it)."""
    a = np.asarray(image.convert("RGB"))
    h, w = a.shape[:2]
    return tuple(a[int((1 - uv[1]) * h) % h, int(uv[0] * w) % w])


def test_repeating_uvs_survive_atlas_packing(tmp_path):
    """A face whose UVs cross a tile border (u 0.6 -> 1.4) keeps its texture when the mesh's
    two materials are packed into one atlas (trimesh alone wraps each vertex, which would
    run the face backwards through the texture)."""
    stripes = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)]  # u quarters
    img = np.zeros((4, 16, 3), np.uint8)
    for k, c in enumerate(stripes):
        img[:, 4 * k:4 * k + 4] = c
    Image.fromarray(img).save(tmp_path / "stripes.png")
    (tmp_path / "m.mtl").write_text("newmtl tex\nmap_Kd stripes.png\nnewmtl flat\nKd 1 0 1\n")
    (tmp_path / "m.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\n"
        "vt 0.6 0.5\nvt 1.4 0.5\nvt 1.0 0.6\n"
        "usemtl tex\nf 1/1 2/2 3/3\nusemtl flat\nf 4 5 6\n")
    mesh, _, info = mesh_clean.mesh_from_arrays(prepare_mesh(tmp_path / "m.obj"))
    assert info["parts"] == 2 and mesh.visual.kind == "texture"
    atlas, uv = mesh.visual.material.baseColorTexture, mesh.visual.uv
    z_face = int(np.argmin(mesh.triangles_center[:, 2]))  # the textured face lies at z = -0.5
    a, b = mesh.faces[z_face][np.argsort(mesh.vertices[mesh.faces[z_face], 0])][:2]  # x = 0 -> 1 edge
    for t, expect in ((0.1, 2), (0.3, 3), (0.6, 0), (0.9, 1)):  # u = 0.68, 0.84, 1.08, 1.32
        assert _texel(atlas, (1 - t) * uv[a] + t * uv[b]) == stripes[expect], t
    other = mesh.faces[int(np.argmax(mesh.triangles_center[:, 2]))]
    assert _texel(atlas, uv[other].mean(0)) == (255, 0, 255)


def test_textured_glb_keeps_its_texture(tmp_path):
    img = np.zeros((8, 8, 3), np.uint8)
    img[:, :4], img[:, 4:] = RED, BLUE
    box = trimesh.creation.box(extents=[1, 2, 3])
    uv = np.where(box.vertices[:, :1] > 0, 0.75, 0.25) * [1, 0] + [0, 0.5]
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img),
                                                   baseColorFactor=[255, 255, 255, 255])
    box.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    (tmp_path / "can").mkdir()
    box.export(tmp_path / "can" / "tex.glb")
    obj = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(tmp_path), split="train")], None).load("can-tex")
    assert obj.mesh.visual.kind == "texture"
    colours = obj.mesh.visual.to_color().vertex_colors[:, :3]
    x = obj.mesh.vertices[:, 0]
    assert (colours[x > 0] == BLUE).all() and (colours[x < 0] == RED).all()


# --------------------------------------------------------------------------- broken files


def test_broken_meshes_are_skipped_counted_and_named(trees, caplog):
    lib = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"), split="train")], None)
    assert len(lib.model_ids("mug", "train")) == 6
    with caplog.at_level(logging.WARNING):
        report = lib.validate(["mug"], ["train"])
    assert dict(report.skipped) == {"empty": 1, "non_finite": 1, "unreadable": 2, "degenerate": 1}
    assert report.loaded == 1 and report.usable == {"mug": {"train": 1}}
    for name in ("empty.obj", "nan.obj", "garbage.ply", "garbage.obj", "line.obj"):
        assert any(name in r.getMessage() for r in caplog.records if r.levelno == logging.WARNING)
    assert sorted(lib.model_ids("mug", "train") + lib.model_ids("mug", "val")) == ["mug-cup"]
    assert "5 skipped" in lib.report.summary() and "non_finite: 1" in lib.report.summary()
    with pytest.raises(Skipped) as e:
        lib.load("mug-nan")
    assert e.value.kind == "mesh" and e.value.reason == "non_finite" and e.value.path.endswith("nan.obj")


def test_huge_mesh_is_skipped_by_face_limit(tmp_path):
    (tmp_path / "can").mkdir()
    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "can" / "ball.stl")  # 320 faces
    lib = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(tmp_path), max_faces=100, split="train")], None)
    with pytest.raises(Skipped) as e:
        lib.load("can-ball")
    assert e.value.reason == "too_many_faces" and "320" in str(e.value)
    assert lib.model_ids("can", "train") == ["can-ball"]  # only a validation edits the lists


def test_category_without_usable_mesh_is_a_clear_error(tmp_path):
    (tmp_path / "can").mkdir()
    (tmp_path / "can" / "broken.obj").write_text("")
    write_textured_box(tmp_path / "bowl" / "ok.obj")
    lib = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(tmp_path), split="train")], None)
    with pytest.raises(NoUsableMeshError) as e:
        lib.validate(["bowl", "can", "mug"], ["train"])
    msg = str(e.value)
    assert "'can' (train: 1 indexed, all skipped (empty: 1))" in msg
    assert "'mug' (train: none indexed)" in msg and "'bowl'" not in msg and str(tmp_path) in msg


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ValidationError, match="layuot"):
        MeshFolderConfig(path="x", layuot="plain")
    # names are those of the category set, checked where the set is known (scene, library)
    with pytest.raises(ValueError, match="teapot.*category set 'nocs'"):
        MeshLibrary([MeshFolderConfig(path=str(tmp_path), categories={"03797390": "teapot"})], None)
    with pytest.raises(ValidationError, match="perpendicular"):
        MeshFolderConfig(path="x", up="+y", front="-y")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        MeshLibrary([MeshFolderConfig(path=str(tmp_path / "missing"))], None)
    (tmp_path / "cups").mkdir()
    with pytest.raises(ValueError, match=r"\['mugs'\].*cups"):
        MeshLibrary([MeshFolderConfig(path=str(tmp_path), categories={"mugs": "mug"})], None)
    with pytest.raises(KeyError, match="teapot"):
        lib = MeshLibrary([MeshFolderConfig(path=str(tmp_path), categories={"cups": "mug"})], None)
        lib.model_ids("teapot", "train")


# --------------------------------------------------------------------------- splits


def test_seeded_split_rule():
    ids = [f"id{i:03d}" for i in range(200)]
    val = seeded_val_ids(ids, 0.15, seed=3)
    assert len(val) == 30 and val <= set(ids)
    assert val == seeded_val_ids(list(reversed(ids)), 0.15, seed=3)  # listing order is irrelevant
    assert val != seeded_val_ids(ids, 0.15, seed=4)
    grown = seeded_val_ids(ids + ["new"], 0.15, seed=3)
    assert len(val ^ (grown - {"new"})) <= 1  # adding a model moves at most one other
    assert len(seeded_val_ids(ids[:2], 0.15, 0)) == 1 and seeded_val_ids(ids[:1], 0.15, 0) == set()


def test_shapenet_split_is_seeded_disjoint_and_mapped(trees):
    lib = shapenet_lib(trees, split_seed=7, val_fraction=0.3)
    train, val = lib.model_ids("bottle", "train"), lib.model_ids("bottle", "val")
    assert not set(train) & set(val) and sorted(train + val) == SHAPENET_IDS["02876657"]
    assert len(val) == 2 and set(val) == seeded_val_ids(SHAPENET_IDS["02876657"], 0.3, 7)
    assert lib.model_ids("distractor", "train") == []  # unmapped synsets are not read
    mapped = shapenet_lib(trees, categories={"04379243": "distractor", "02876657": "bottle"}, split="train")
    assert mapped.model_ids("distractor", "train") == ["t0"] and mapped.load("t0").synset == "04379243"
    assert mapped.model_ids("mug", "train") == []


# --------------------------------------------------------------------------- cache, determinism


def test_second_load_comes_from_the_cache(trees, tmp_path, monkeypatch):
    src = trees / "shapenet" / "03797390" / "m0" / "models" / "model_normalized.obj"
    before = os.stat(src).st_mtime_ns
    first = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "shapenet"))], cache_dir=tmp_path)
    a = first.load("m0")
    assert (first.cache_hits, first.cache_misses) == (0, 1)

    def no_processing(*args, **kw):
        raise AssertionError("mesh processed again instead of read from the cache")

    monkeypatch.setattr(mesh_clean, "prepare_mesh", no_processing)
    second = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "shapenet"))], cache_dir=tmp_path)
    b = second.load("m0")
    assert (second.cache_hits, second.cache_misses) == (1, 0)
    assert os.stat(src).st_mtime_ns == before  # the source was read, never written
    assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
    assert a.mesh.faces.tobytes() == b.mesh.faces.tobytes()
    assert a.mesh.visual.uv.tobytes() == b.mesh.visual.uv.tobytes()
    assert np.array_equal(np.asarray(a.mesh.visual.material.baseColorTexture),
                          np.asarray(b.mesh.visual.material.baseColorTexture))
    assert np.array_equal(a.handle_faces, b.handle_faces)
    # Other axes are another key, so a miss (and processing, which is patched out here).
    rotated = MeshLibrary([MeshFolderConfig(check_frame=False, path=str(trees / "shapenet"), up="+z", front="+x")], cache_dir=tmp_path)
    with pytest.raises(AssertionError, match="processed again"):
        rotated.load("m0")


def test_cache_key_follows_the_texture_bytes_and_remembers_skips(tmp_path, monkeypatch):
    root = tmp_path / "src"
    write_textured_box(root / "bowl" / "b.obj")
    (root / "bowl" / "empty.obj").write_text("")
    cfg = MeshFolderConfig(check_frame=False, up="+y", path=str(root), split="train")
    lib = MeshLibrary([cfg], cache_dir=tmp_path / "cache")
    lib.load("bowl-b")
    with pytest.raises(Skipped):
        lib.load("bowl-empty")
    img = np.full((8, 8, 3), 77, np.uint8)
    Image.fromarray(img).save(root / "bowl" / "tex.png")  # edit the texture only
    calls = []
    real = mesh_clean.prepare_mesh
    monkeypatch.setattr(mesh_clean, "prepare_mesh", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    again = MeshLibrary([cfg], cache_dir=tmp_path / "cache")
    obj = again.load("bowl-b")
    assert calls == [root / "bowl" / "b.obj"]  # reprocessed: the texture is part of the key
    assert (obj.mesh.visual.to_color().vertex_colors[:, :3] == 77).all()
    with pytest.raises(Skipped) as e:
        again.load("bowl-empty")
    assert e.value.reason == "empty" and len(calls) == 1  # the verdict came from the cache


def test_validation_is_remembered_by_later_libraries(trees, tmp_path, monkeypatch):
    cfg = MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"), split="train")
    first = MeshLibrary([cfg], cache_dir=tmp_path)
    first.validate(["mug", "bowl"], ["train"])
    assert first.model_ids("mug", "train") == ["mug-cup"]

    def no_processing(*args, **kw):
        raise AssertionError("mesh processed again")

    monkeypatch.setattr(mesh_clean, "prepare_mesh", no_processing)
    worker = MeshLibrary([cfg], cache_dir=tmp_path)  # as a worker process would, no loading
    assert worker.model_ids("mug", "train") == ["mug-cup"] and worker.report.total_skipped == 5
    assert len(worker.load("mug-cup").mesh.faces) > 0  # from the cache
    # A file that changes is tried again.
    nan = trees / "plain" / "mug" / "nan.obj"
    os.utime(nan, ns=(os.stat(nan).st_atime_ns, os.stat(nan).st_mtime_ns + 10**9))
    assert "mug-nan" in MeshLibrary([cfg], cache_dir=tmp_path).model_ids("mug", "train")


def test_loading_is_deterministic(trees):
    a = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"))], None, rng_seed=5).load("mug-cup")
    b = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"))], None, rng_seed=5).load("mug-cup")
    assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
    assert a.handle_faces.tobytes() == b.handle_faces.tobytes()


# --------------------------------------------------------------------------- mug handles


def _area_agreement(mesh, found, truth):
    area = mesh.area_faces
    inter = area[found & truth].sum()
    return inter / area[truth].sum(), inter / max(area[found].sum(), 1e-30)  # recall, precision


def test_handle_of_a_separate_shell_is_found_whole(trees):
    obj = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(trees / "plain"))], None).load("mug-cup")
    _, truth = make_mug()
    # Cleaning reorders vertices but keeps the order of the faces it keeps (all, here).
    assert obj.mesh.metadata["handle_source"] == "geometry" and len(obj.mesh.faces) == len(truth)
    assert np.array_equal(obj.handle_faces, truth)


@pytest.mark.parametrize("fused,axis", [(False, (0.0, -1.0)), (True, (1.0, 0.0)), (True, (-0.6, 0.8))])
def test_handle_faces_match_the_handle(fused, axis):
    mesh, truth = make_mug(fused=fused, handle_axis=axis)
    v = mesh.vertices - mesh.bounds.mean(0)  # as NOCS: box centred (off the body axis), unit diagonal
    v /= np.linalg.norm(mesh.extents)
    found = find_handle_faces(v, mesh.faces, None, np.random.default_rng(0))
    t = trimesh.Trimesh(v, mesh.faces, process=False)
    part = np.r_[np.ones(len(truth) - 2 * fused, bool), np.zeros(2 * fused, bool)]  # not the bridges
    recall, precision = _area_agreement(t, found & part, truth & part)
    assert precision > 0.99 and recall > (0.99 if not fused else 0.95), (recall, precision)


def test_no_handle_on_a_body_of_revolution():
    profile = np.array([[0.0, 0.0], [0.25, 0.0], [0.3, 0.3], [0.45, 0.6], [0.42, 0.6], [0.27, 0.3], [0.0, 0.05]])
    bowl = trimesh.creation.revolve(profile, sections=48)
    bowl.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z axis -> y
    v = (bowl.vertices - bowl.bounds.mean(0)) / np.linalg.norm(bowl.extents)
    assert not find_handle_faces(v, bowl.faces, None, np.random.default_rng(1)).any()


def test_labelled_handle_parts_are_used(tmp_path):
    mesh, truth = make_mug()
    n_body = int((~truth).sum())
    body = trimesh.Trimesh(mesh.vertices, mesh.faces[:n_body])
    handle = trimesh.Trimesh(mesh.vertices, mesh.faces[n_body:])
    handle.remove_unreferenced_vertices()
    body.remove_unreferenced_vertices()
    scene = trimesh.Scene()
    scene.add_geometry(body, node_name="cup_body", geom_name="cup_body")
    scene.add_geometry(handle, node_name="Handle_01", geom_name="Handle_01")
    (tmp_path / "mug").mkdir()
    scene.export(tmp_path / "mug" / "labelled.glb")
    obj = MeshLibrary([MeshFolderConfig(check_frame=False, up="+y", path=str(tmp_path), split="train")], None).load("mug-labelled")
    assert obj.mesh.metadata["handle_source"] == "label"
    assert obj.handle_faces.sum() == len(handle.faces)
    assert (obj.mesh.triangles_center[obj.handle_faces][:, 0] > 0).all()  # the handle side
