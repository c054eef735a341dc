"""Small test meshes of each category, made upright along +z (trimesh primitives), and
the axis conventions real scans come in (for the orientation tests)."""
from __future__ import annotations

import numpy as np
import trimesh

_TURN = {"+z": np.eye(3)}


def _revolve(profile) -> trimesh.Trimesh:
    return trimesh.creation.revolve(np.asarray(profile, float), sections=48)


def bottle() -> trimesh.Trimesh:
    """Open neck at +z."""
    return _revolve([[0, 0], [0.04, 0], [0.04, 0.17], [0.014, 0.22], [0.012, 0.26]])


def can() -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=0.033, height=0.12, sections=48).apply_translation([0, 0, 0.06])


def bowl() -> trimesh.Trimesh:
    """A hollow bowl opening at +z: outer wall up to the rim, inner wall back down."""
    return _revolve([[0, 0], [0.03, 0], [0.08, 0.07], [0.075, 0.07], [0.027, 0.006], [0, 0.006]])


def mug(handle_side: float = 1.0) -> trimesh.Trimesh:
    """An open cup along +z with a torus handle on the ``handle_side`` (+1: +x) of x."""
    cup = _revolve([[0, 0], [0.045, 0], [0.045, 0.1], [0.04, 0.1], [0.04, 0.006], [0, 0.006]])
    handle = trimesh.creation.torus(major_radius=0.03, minor_radius=0.007, major_sections=32, minor_sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # ring in x-z
    handle.apply_translation([handle_side * 0.05, 0, 0.05])
    return trimesh.util.concatenate([cup, handle])


def camera() -> trimesh.Trimesh:
    """A body on a flat bottom with a viewfinder hump on top and a lens along -y (front)."""
    body = trimesh.creation.box(extents=[0.12, 0.08, 0.07]).apply_translation([0, 0, 0.035])
    hump = trimesh.creation.box(extents=[0.04, 0.04, 0.02]).apply_translation([0, 0, 0.08])
    lens = trimesh.creation.cylinder(radius=0.025, height=0.05, sections=32)
    lens.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    lens.apply_translation([0, -0.06, 0.035])
    return trimesh.util.concatenate([body, hump, lens])


def laptop() -> trimesh.Trimesh:
    """A base on the table and a lid opened 100 degrees, hinged at the back (+y)."""
    base = trimesh.creation.box(extents=[0.32, 0.22, 0.015]).apply_translation([0, 0, 0.0075])
    lid = trimesh.creation.box(extents=[0.32, 0.008, 0.22]).apply_translation([0, 0, 0.11])
    lid.apply_transform(trimesh.transformations.rotation_matrix(np.radians(10), [1, 0, 0]))
    lid.apply_translation([0, 0.11, 0.015])
    return trimesh.util.concatenate([base, lid])


SHAPES = {"bottle": bottle, "bowl": bowl, "can": can, "mug": mug, "camera": camera, "laptop": laptop}
UPS = ("+x", "-x", "+y", "-y", "+z", "-z")


def rotation_z_to(up: str) -> np.ndarray:
    """A rotation taking +z to the axis ``up``."""
    target = np.zeros(3)
    target["xyz".index(up[1])] = 1.0 if up[0] == "+" else -1.0
    z = np.array([0.0, 0.0, 1.0])
    if np.allclose(target, z):
        return np.eye(3)
    if np.allclose(target, -z):
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross(z, target)
    return trimesh.transformations.rotation_matrix(np.pi / 2, axis)[:3, :3]


def in_convention(mesh: trimesh.Trimesh, up: str, yaw: float, scale: float) -> trimesh.Trimesh:
    """``mesh`` (upright along +z) yawed about its axis by ``yaw``, turned so that its up is
    ``up`` and scaled by ``scale`` (100: centimetres)."""
    m = mesh.copy()
    m.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    T = np.eye(4)
    T[:3, :3] = rotation_z_to(up)
    m.apply_transform(T)
    m.apply_scale(scale)
    return m


def thin_cylinder(n: int) -> trimesh.Trimesh:
    """An open cylinder (radius 3 cm, height 20 cm) of one ring of ``2 n`` long thin triangles:
    the mesh quadric decimation stalls on (slivers), for the face-budget tests and stress runs."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    top = np.stack([np.cos(a) * 0.03, np.full(n, 0.1), np.sin(a) * 0.03], 1)
    bot = np.stack([np.cos(a) * 0.03, np.full(n, -0.1), np.sin(a) * 0.03], 1)
    i = np.arange(n)
    j = (i + 1) % n
    faces = np.concatenate([np.stack([i, n + i, j], 1), np.stack([j, n + i, n + j], 1)])
    return trimesh.Trimesh(np.concatenate([top, bot]), faces, process=False)
