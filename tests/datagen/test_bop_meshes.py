"""A BOP dataset's models as a mesh folder (layout bop): categories and axes from its category map,
oriented by the same code, and to the same NOCS frame, as the bop reader gives its poses in."""
from __future__ import annotations

import numpy as np

from datagen.assets.mesh_folders import MeshFolderConfig, MeshLibrary
from datagen.assets.mesh_index import detect_mesh_layout
from nocsforge_readers import open_dataset
from nocsforge_testing.bop_data import write_bop_dataset
from nocsforge_testing.synthetic_data import demo_objects, render_frame


def test_bop_models_as_a_mesh_folder_match_the_readers_nocs_frame(tmp_path):
    fr = render_frame(demo_objects(0), width=320, height=240)
    root = tmp_path / "ycbv_like"
    write_bop_dataset(root, [fr], unit="cm")
    assert detect_mesh_layout(root) == "bop"
    lib = MeshLibrary([MeshFolderConfig(path=str(root), split="train")], None)
    got = {e.model_id: (e.category, e.up, e.front, e.how) for e in lib.entries}
    assert got == {"ycbv_like-obj_000001": ("bottle", "auto", "auto", "bop map"),
                   "ycbv_like-obj_000002": ("camera", "+z", "+y", "bop map"),
                   "ycbv_like-obj_000003": ("distractor", "auto", "auto", "bop map"),
                   "ycbv_like-obj_000004": ("mug", "auto", "auto", "bop map")}
    index = open_dataset(root, "bop", "test")
    for obj_id, cat in ((1, "bottle"), (2, "camera"), (4, "mug")):
        mesh = lib.load(f"ycbv_like-obj_{obj_id:06d}").mesh
        np.testing.assert_allclose(mesh.extents, index.model_frame(obj_id).nocs_extents, atol=1e-6)
        assert lib.entry(f"ycbv_like-obj_{obj_id:06d}").category == cat
    camera = lib.load("ycbv_like-obj_000002").mesh  # given axes: the fixture's own NOCS model
    np.testing.assert_allclose(np.sort(camera.vertices, 0), np.sort(fr.objects[1].mesh().vertices, 0), atol=1e-6)
