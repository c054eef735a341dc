"""Issue 27, round two: asset libraries that are linked, oddly named, damaged or misspelt, and
an asset cache that cannot be written.

One table per concern; each row names the input and what must happen. Nothing here renders
more than a frame.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from datagen.config import scene_from_dict
from datagen.preflight import assets_digest

OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


def _mesh_scene(folder: Path):
    return scene_from_dict({"objects": {"source": "folders", "folders": [{"path": str(folder)}]}})


# -- 1. the assets digest walks the files the mesh index reads ---------------------------------------
def _linked_category(tmp: Path) -> Path:
    """bottle/ is a symlink to a folder elsewhere; returns the mesh to edit."""
    (tmp / "elsewhere").mkdir()
    (tmp / "elsewhere" / "a.obj").write_text(OBJ)
    (tmp / "meshes").mkdir()
    os.symlink(tmp / "elsewhere", tmp / "meshes" / "bottle")
    return tmp / "elsewhere" / "a.obj"


def _linked_subfolder(tmp: Path) -> Path:
    """bottle/ is real, bottle/set1 a symlink to a folder elsewhere."""
    (tmp / "elsewhere").mkdir()
    (tmp / "elsewhere" / "b.obj").write_text(OBJ)
    (tmp / "meshes" / "bottle").mkdir(parents=True)
    os.symlink(tmp / "elsewhere", tmp / "meshes" / "bottle" / "set1")
    return tmp / "elsewhere" / "b.obj"


def _linked_texture_folder(tmp: Path) -> Path:
    """The mesh is real; its texture sits in a linked folder."""
    (tmp / "tex").mkdir()
    (tmp / "tex" / "t.png").write_bytes(b"png one")
    (tmp / "meshes" / "bottle").mkdir(parents=True)
    (tmp / "meshes" / "bottle" / "a.obj").write_text(OBJ)
    os.symlink(tmp / "tex", tmp / "meshes" / "bottle" / "textures")
    return tmp / "tex" / "t.png"


@pytest.mark.parametrize("setup", [_linked_category, _linked_subfolder, _linked_texture_folder])
def test_an_edit_behind_a_directory_symlink_changes_the_assets_digest(tmp_path, setup):
    edited = setup(tmp_path)
    cfg = _mesh_scene(tmp_path / "meshes")
    d0 = assets_digest(cfg, tmp_path / "cache")
    edited.write_bytes(edited.read_bytes() + b"\n# edited\n")
    assert assets_digest(cfg, tmp_path / "cache") != d0


def test_the_digest_covers_every_mesh_the_index_reads(tmp_path):
    from datagen.assets.mesh_index import walk_files
    from datagen.preflight import _folder_files

    _linked_subfolder(tmp_path)
    mesh_files = {p for p in walk_files(tmp_path / "meshes") if p.suffix == ".obj"}
    assert mesh_files and mesh_files <= set(_folder_files(tmp_path / "meshes"))


# -- 2. a texture statement names the rest of its line, options first ---------------------------------
@pytest.mark.parametrize("statement, name", [
    ("map_Kd my texture.png", "my texture.png"),
    ("map_Kd  two  spaces.png ", "two  spaces.png"),
    ("map_Kd -o 0.5 0.5 -clamp on my texture.png", "my texture.png"),
    ("map_Kd -s 1 1 1 -o 0 0 0 wood grain.jpg", "wood grain.jpg"),
    ("map_Kd -o 1 plain.png", "plain.png"),
    ("bump -bm 0.3 normal map.png", "normal map.png"),
    ("map_Kd -mm 0 1 sub/a b.png", "sub/a b.png"),
    ("map_Kd plain.png", "plain.png"),
])
def test_a_texture_name_with_spaces_is_found_and_keys_the_cache(tmp_path, statement, name):
    from datagen.assets.mesh_load import referenced_files

    (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / name).write_bytes(b"texture")
    (tmp_path / "m.mtl").write_text(f"newmtl a\n{statement}\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + OBJ)
    found, missing = referenced_files(tmp_path / "m.obj")
    assert missing == [] and tmp_path / name in found


# -- 3. a texture that does not decode skips its mesh (reason unreadable, the texture named) -----------
TEXTURED_OBJ = ("mtllib m.mtl\nusemtl a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
                "f 1/1 2/2 3/3\nf 1/1 2/2 4/4\nf 1/1 3/3 4/4\nf 2/2 3/3 4/4\n")


def _encoded(fmt: str) -> bytes:
    import io

    import numpy as np
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(buf, fmt)
    return buf.getvalue()


BAD_TEXTURES = {  # file name -> bytes that PIL opens but cannot decode
    "half.png": lambda: _encoded("PNG")[: len(_encoded("PNG")) // 2],
    "three quarters.png": lambda: _encoded("PNG")[: 3 * len(_encoded("PNG")) // 4],
    "half.jpg": lambda: _encoded("JPEG")[: len(_encoded("JPEG")) // 2],
}


def _textured_library(tmp: Path, texture: str) -> Path:
    folder = tmp / "lib" / "bottle"
    folder.mkdir(parents=True)
    (folder / texture).write_bytes(BAD_TEXTURES[texture]())
    (folder / "m.mtl").write_text(f"newmtl a\nKd 1 1 1\nmap_Kd {texture}\n")
    (folder / "m.obj").write_text(TEXTURED_OBJ)
    return tmp / "lib"


@pytest.mark.parametrize("texture", sorted(BAD_TEXTURES))
def test_generate_skips_a_mesh_whose_texture_does_not_decode(tmp_path, texture):
    from datagen.assets.mesh_folders import MeshFolderConfig, MeshLibrary
    from nocsforge_core.skips import Skipped

    lib = MeshLibrary([MeshFolderConfig(path=str(_textured_library(tmp_path, texture)))], cache_dir=tmp_path / "c")
    with pytest.raises(Skipped) as err:
        lib.load(lib.entries[0].model_id)
    assert err.value.kind == "mesh" and err.value.reason == "unreadable"
    assert texture in err.value.detail and err.value.path.endswith("m.obj")
    assert "unreadable" in lib.report.summary()


@pytest.mark.parametrize("texture", sorted(BAD_TEXTURES))
def test_assets_counts_a_mesh_whose_texture_does_not_decode(tmp_path, capsys, texture):
    import json

    from nocsforge.cli import main

    root = _textured_library(tmp_path, texture)
    out = tmp_path / "audit"
    assert main(["assets", str(root), "--out", str(out), "--cache", str(tmp_path / "c")]) == 0
    (rec,) = json.loads((out / "assets.json").read_text())["meshes"]
    assert rec["skipped"] == "unreadable" and texture in rec["detail"]


# -- 4. assets warns about misspelt category folders, naming the closest category ---------------------
@pytest.mark.parametrize("folder, closest", [
    ("Bottles", "bottle"), ("mugs", "mug"), ("botle", "bottle"), ("Laptop", "laptop"), ("cameras", "camera"),
    ("notes", None),
])
def test_assets_warns_about_a_misspelt_category_folder(tmp_path, capsys, folder, closest):
    from nocsforge.cli import main

    (tmp_path / "lib" / folder).mkdir(parents=True)
    (tmp_path / "lib" / folder / "a.obj").write_text(OBJ)
    main(["assets", str(tmp_path / "lib"), "--out", str(tmp_path / "audit"), "--cache", str(tmp_path / "c")])
    out = capsys.readouterr().out
    (line,) = [x for x in out.splitlines() if "named after no category" in x]
    assert line.startswith("warning: 1 mesh sub-folders") and folder in line
    assert (f"{folder} -> {closest}" in line) if closest else "did you mean" not in line


def test_generate_names_the_closest_category_of_an_unused_folder(tmp_path):
    from datagen.preflight import ignored_mesh_folders, unused_mesh_folders_warning

    for name in ("Bottles", "mugs", "bowl"):
        (tmp_path / "m" / name).mkdir(parents=True)
    ignored = ignored_mesh_folders(_mesh_scene(tmp_path / "m"))
    assert ignored == [str(tmp_path / "m" / "Bottles"), str(tmp_path / "m" / "mugs")]
    assert unused_mesh_folders_warning(ignored).endswith("did you mean: Bottles -> bottle, mugs -> mug")
    assert unused_mesh_folders_warning([]) is None


# -- 7. an asset cache that cannot be written ends the run with one line, not a "complete" of skips ----
@pytest.mark.parametrize("code", ["ENOSPC", "EROFS", "EDQUOT"])
def test_a_cache_write_error_ends_the_run_with_one_line(tmp_path, capsys, monkeypatch, code):
    import errno
    import json

    import datagen.assets.cache as cache
    from nocsforge.cli import main

    def full(path, data, *a, **k):
        raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)))

    monkeypatch.setattr(cache, "atomic_write_bytes", full)
    scene = tmp_path / "small.yaml"
    scene.write_text("camera: {width: 96, height: 72}\n")
    out = tmp_path / "o"
    rc = main(["generate", "--scene", str(scene), "--out", str(out), "--frames", "2", "--no-progress",
               "--no-preview", "--cache", str(tmp_path / "c")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0, err
    assert err.startswith(f"error: {tmp_path / 'c'}") and "cannot write the asset cache" in err
    assert os.strerror(getattr(errno, code)) in err and "error:OSError" not in err
    # the first frame's background fills the cache: the run stops there, its manifest not complete
    assert json.loads((out / "manifest.json").read_text())["status"] == "partial"
