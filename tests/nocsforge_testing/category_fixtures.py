"""A user's own categories: a plain mesh folder of teapots, shoes and boxes (trimesh
primitives, upright along +z, front -y) and the category set file that names them."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

SET_YAML = """\
name: kitchen
description: teapots, shoes and boxes of a lab
categories:
  - {name: teapot, id: 1, symmetry: {kind: none}, diagonal_range_m: [0.12, 0.18]}
  - {name: shoe, id: 2, symmetry: {kind: none}, diagonal_range_m: [0.14, 0.20]}
  - name: box
    id: 3
    symmetry: {kind: discrete, axes: [{axis: [1, 0, 0], order: 2}, {axis: [0, 1, 0], order: 2}]}
    diagonal_range_m: [0.10, 0.16]
"""


def teapot(k: int = 0) -> trimesh.Trimesh:
    body = trimesh.creation.icosphere(subdivisions=2, radius=0.07 + 0.005 * k).apply_translation([0, 0, 0.07])
    spout = trimesh.creation.cylinder(radius=0.012, height=0.08, sections=16)
    spout.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 3, [0, 1, 0]))
    spout.apply_translation([0.09, 0, 0.09])
    handle = trimesh.creation.torus(major_radius=0.035, minor_radius=0.008, major_sections=24, minor_sections=8)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([-0.08, 0, 0.08])
    return trimesh.util.concatenate([body, spout, handle])


def shoe(k: int = 0) -> trimesh.Trimesh:
    sole = trimesh.creation.box(extents=[0.10, 0.27 + 0.01 * k, 0.03]).apply_translation([0, 0, 0.015])
    heel = trimesh.creation.box(extents=[0.09, 0.10, 0.08]).apply_translation([0, 0.08, 0.07])
    return trimesh.util.concatenate([sole, heel])


def box(k: int = 0) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=[0.16 + 0.01 * k, 0.10, 0.07]).apply_translation([0, 0, 0.035])


def write_kitchen(root: Path, per_category: int = 1) -> tuple[Path, Path]:
    """``root/meshes/{teapot,shoe,box}/*.obj`` and ``root/kitchen.yaml``; returns both paths."""
    meshes = Path(root) / "meshes"
    for name, make in (("teapot", teapot), ("shoe", shoe), ("box", box)):
        (meshes / name).mkdir(parents=True, exist_ok=True)
        for k in range(per_category):
            make(k).export(meshes / name / f"{name}{k}.obj")
    set_file = Path(root) / "kitchen.yaml"
    set_file.write_text(SET_YAML)
    return meshes, set_file


def kitchen_scene(meshes: Path, set_file: Path) -> dict:
    """A scene dict over the kitchen folder: built-in backgrounds, no distractors."""
    return {"category_set": str(set_file), "camera": {"width": 320, "height": 240},
            "objects": {"source": "folders", "count": [3, 4], "distractors": [0, 0],
                        "folders": [{"path": str(meshes), "up": "+z", "front": "-y", "split": "train"}]}}
