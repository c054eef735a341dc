"""Rendering: a FrameSpec's objects with pyrender, headless (EGL on Mesa llvmpipe).

This is the only module that touches OpenGL. Two passes per frame:

- a lit colour pass with 4x MSAA and an alpha channel: anti-aliased object colour and
  coverage, used only for the RGB composite;
- a SEG pass (no MSAA): exact per-pixel instance ids and a handle flag, and the depth of
  the very same pixels. Label maps and depth come from this pass only, so mask, depth and
  NOCS agree pixel for pixel (multisampled depth and ids would blend at object edges into
  values that belong to no surface).

Frames: the scene's world frame is the OpenCV camera frame (metres); pyrender's camera
looks down -z, so its node pose is ``diag(1, -1, -1, 1)``.
"""
from __future__ import annotations

import os
import time
from collections import OrderedDict
from dataclasses import dataclass, field

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

if not hasattr(np, "infty"):  # pyrender 0.1.45 still uses np.infty, removed in NumPy 2
    np.infty = np.inf  # type: ignore[attr-defined]

import pyrender  # noqa: E402

from datagen.assets.base import ObjectModel  # noqa: E402
from nocsforge_core.geometry import CV_TO_GL, make_RT  # noqa: E402
from datagen.sample import FrameSpec, LightSpec, ObjectSpec  # noqa: E402

# SEG colours: R = instance id (1..254), G = 255 on a mug's handle faces, else 0.
_HANDLE_G = 255


@dataclass
class RenderOut:
    """Per-frame arrays of the objects alone (no background).

    rgba: (H, W, 4) uint8 lit colour, alpha = MSAA coverage (anti-aliased edges).
    depth: (H, W) float32 metres along the optical axis, 0 where no object (SEG pass).
    inst: (H, W) uint8 instance id of the nearest object, 0 where none (SEG pass).
    handle: (H, W) bool, pixels of mug handles (SEG pass).
    """

    rgba: np.ndarray
    depth: np.ndarray
    inst: np.ndarray
    handle: np.ndarray
    timings_ms: dict = field(default_factory=dict)


def _split_handle(model: ObjectModel) -> list[tuple[trimesh.Trimesh, bool]]:
    """The model as (mesh, is_handle) parts; mugs render their handle as its own node."""
    hf = model.handle_faces
    if hf is None or not np.any(hf):
        return [(model.mesh, False)]
    hf = np.asarray(hf, dtype=bool)
    body = model.mesh.submesh([np.nonzero(~hf)[0]], append=True)
    handle = model.mesh.submesh([np.nonzero(hf)[0]], append=True)
    return [(body, False), (handle, True)]


def _to_pyrender(mesh: trimesh.Trimesh) -> pyrender.Mesh:
    """pyrender mesh keeping vertex colours or textures. pyrender reads vertex colours only
    when it makes the material itself, so the material is adjusted afterwards: opaque
    (pyrender's BLEND would make the colours' alpha matter), mostly dielectric, and
    double-sided for open shells (``mesh.metadata['double_sided']``)."""
    double = bool(mesh.metadata.get("double_sided", False))
    smooth = getattr(mesh.visual, "kind", None) != "face"  # pyrender: face colours need flat shading
    pm = pyrender.Mesh.from_trimesh(mesh, smooth=smooth)
    for p in pm.primitives:
        m = p.material
        m.alphaMode = "OPAQUE"
        m.doubleSided = double or bool(m.doubleSided)
        if isinstance(m, pyrender.MetallicRoughnessMaterial) and getattr(mesh.visual, "kind", None) in ("vertex", "face"):
            m.metallicFactor, m.roughnessFactor = 0.05, 0.7
    return pm


def _pyrender_parts(model: ObjectModel) -> list[tuple[pyrender.Mesh, bool]]:
    return [(_to_pyrender(m), is_handle) for m, is_handle in _split_handle(model)]


def _gpu_bytes(parts: list[tuple[pyrender.Mesh, bool]]) -> int:
    """What a model's parts hold in GL buffers and textures (an estimate for the budget)."""
    n = 0
    for pm, _ in parts:
        for p in pm.primitives:
            n += sum(a.nbytes for a in (p.positions, p.normals, p.texcoord_0, p.color_0, p.indices)
                     if a is not None)
            for tex in p.material.textures:
                src = tex.source
                n += int(getattr(src, "nbytes", 0)) * 4 // 3  # + mipmaps
    return n


class _ResidentMeshes:
    """Converted meshes of the models seen last, by model identity, bounded by their GL size.

    Models are keyed by ``id()`` with the model kept alive by the entry, so an id is never
    reused while cached (the asset library hands out one object per model id).
    """

    def __init__(self, max_bytes: int, max_items: int):
        self.max_bytes, self.max_items = int(max_bytes), int(max_items)
        self._entries: OrderedDict[int, tuple[ObjectModel, list, int]] = OrderedDict()
        self.bytes = 0
        self.builds = 0

    def get(self, model: ObjectModel) -> list[tuple[pyrender.Mesh, bool]]:
        key = id(model)
        hit = self._entries.get(key)
        if hit is not None:
            self._entries.move_to_end(key)
            return hit[1]
        parts = _pyrender_parts(model)
        size = _gpu_bytes(parts)
        self.builds += 1
        self._entries[key] = (model, parts, size)
        self.bytes += size
        # Evict the least recent, never the entry just added (one model over budget still renders).
        while len(self._entries) > 1 and (self.bytes > self.max_bytes or len(self._entries) > self.max_items):
            _, (_, _, old) = self._entries.popitem(last=False)
            self.bytes -= old
        return parts

    def meshes(self) -> set:
        return {pm for _, parts, _ in self._entries.values() for pm, _ in parts}


class _SceneWithResident:
    """What pyrender's ``Renderer._update_context`` reads of a scene (its meshes and lights),
    with the resident meshes added: pyrender deletes the GL buffers and textures of every mesh
    missing from the scene it renders, so without this each frame would upload again every
    mesh and texture the previous frame did not show."""

    def __init__(self, scene: pyrender.Scene, resident: set):
        self.meshes = scene.meshes | resident
        self.lights = scene.lights


def draw_order(scene: pyrender.Scene, added: dict) -> list:
    """The mesh nodes of ``scene`` in the order they are drawn: pyrender's own rule (opaque
    before transparent, each far to near by the distance of the node's origin to the camera),
    with ties in the order the nodes were added (``added``: node -> index of its ``scene.add``).

    pyrender breaks ties by iterating its *set* of nodes, whose order follows memory addresses:
    a mug's body and handle share one pose, so which was drawn first (and so a few pixels at
    their joint, where both pass the depth test) changed from run to run and with the import
    order. Same seed, same bytes needs a fixed order."""
    cam = scene.get_pose(scene.main_camera_node)[:3, 3]
    return sorted(scene.mesh_nodes, key=lambda n: (bool(n.mesh.is_transparent),
                                                   -float(np.linalg.norm(scene.get_pose(n)[:3, 3] - cam)),
                                                   added.get(n, -1)))


class Renderer:
    """One OpenGL context and the converted meshes of the models seen last, kept resident in
    it: vertex buffers and textures are built and uploaded once per process, and a frame only
    makes nodes and sets poses. Bounded by ``mesh_cache_bytes`` (estimated GL memory) and
    ``mesh_cache_size`` models; by identity (the asset library hands out one object per model
    id). Create one per worker process, and never fork a process that holds one (EGL contexts
    do not survive a fork: the child hangs in its first GL call)."""

    def __init__(self, width: int, height: int, mesh_cache_size: int = 256,
                 mesh_cache_bytes: int = 1 << 30):
        self.width, self.height = int(width), int(height)
        self._gl = pyrender.OffscreenRenderer(self.width, self.height)
        self._resident = _ResidentMeshes(mesh_cache_bytes, mesh_cache_size)
        inner = self._gl._renderer  # pyrender.Renderer, made by OffscreenRenderer
        update = inner._update_context
        # One renderer per process: pyrender's EGL delete() terminates the display all contexts share.
        inner._update_context = lambda scene, flags: update(_SceneWithResident(scene, self._resident.meshes()), flags)
        self._added: dict = {}  # node -> order of scene.add, for the frame being rendered
        inner._sorted_mesh_nodes = lambda scene: draw_order(scene, self._added)

    @property
    def mesh_builds(self) -> int:
        """Models converted (and uploaded) so far: a model seen again costs nothing."""
        return self._resident.builds

    def _parts(self, model: ObjectModel) -> list[tuple[pyrender.Mesh, bool]]:
        return self._resident.get(model)

    def clear(self) -> None:
        """Drop every resident mesh (their GL buffers and textures go at the next render)."""
        self._resident = _ResidentMeshes(self._resident.max_bytes, self._resident.max_items)

    def close(self) -> None:
        self._gl.delete()

    def render(self, spec: FrameSpec, models: dict[str, ObjectModel], K: np.ndarray) -> RenderOut:
        """Render the objects of ``spec`` seen through intrinsics ``K`` (OpenCV)."""
        t0 = time.perf_counter()
        scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[spec.ambient] * 3)
        # pyrender puts pixel centres at index + 0.5: shift cx, cy to match OpenCV's K.
        cam = pyrender.IntrinsicsCamera(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5,
                                        znear=0.02, zfar=50.0)
        scene.add(cam, pose=CV_TO_GL.copy())
        seg_map = {}
        self._added = {}
        for obj in spec.objects:
            pose = make_RT(obj.R, obj.t, obj.s)
            for pm, is_handle in self._parts(models[obj.model_id]):
                node = scene.add(pm, pose=pose)
                self._added[node] = len(self._added)
                seg_map[node] = np.array([obj.inst_id, _HANDLE_G if is_handle else 0, 0], dtype=np.uint8)
        for light in spec.lights:
            if light.kind == "directional":
                lt = pyrender.DirectionalLight(color=light.color, intensity=light.intensity)
                z = -np.asarray(light.direction, dtype=np.float64)  # pyrender lights shine along -z
                helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
                x = np.cross(helper, z)
                x /= np.linalg.norm(x)
                pose = np.eye(4)
                pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
            else:
                lt = pyrender.PointLight(color=light.color, intensity=light.intensity)
                pose = np.eye(4)
                pose[:3, 3] = light.position
            scene.add(lt, pose=pose)
        t1 = time.perf_counter()
        rgba, _ = self._gl.render(scene, flags=pyrender.RenderFlags.RGBA)
        t2 = time.perf_counter()
        seg, depth = self._gl.render(scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg_map)
        t3 = time.perf_counter()
        inst = np.ascontiguousarray(seg[:, :, 0])
        handle = seg[:, :, 1] == _HANDLE_G
        depth = np.where(inst > 0, depth, 0.0).astype(np.float32)
        return RenderOut(
            rgba=np.ascontiguousarray(rgba), depth=depth, inst=inst, handle=handle,
            timings_ms={"scene_setup": 1e3 * (t1 - t0), "render_color": 1e3 * (t2 - t1), "render_seg": 1e3 * (t3 - t2)},
        )


# The three audit views of a NOCS-normalised model: rotations NOCS -> camera (rows: the
# camera's x right, y down, z forward written in NOCS; proper, det +1, so nothing is
# mirrored). Front: from the front (-z) side, looking along +z, so NOCS +x is on the image's
# left; side: from +x; top: from +y, NOCS -z (front) at the top of the image.
VIEWS = {
    "front": np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]),
    "side": np.array([[0, 0, -1.0], [0, -1.0, 0], [-1.0, 0, 0]]),
    "top": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
}


def render_views(renderer: Renderer, model: ObjectModel, size: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Orthographic-like views of a NOCS model (far camera, narrow field): per view name an
    (size, size, 4) RGBA image and the 3x4 projection ``P`` taking NOCS points (homogeneous)
    to pixels, for drawing axes and boxes on it. ``renderer`` must be ``size`` x ``size``."""
    dist = 20.0
    f = size * dist / 1.25  # the unit-diagonal box (radius 0.5) fills about 80 % of the view
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    d = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])  # travelling down-right: from the upper left
    light = LightSpec("directional", np.ones(3), 3.0, np.zeros(3), d)
    out = {}
    for name, Rv in VIEWS.items():
        t = np.array([0.0, 0.0, dist])
        obj = ObjectSpec(1, model.model_id, model.category, model.cls_id, model.synset, Rv, t, 1.0, model.extents)
        spec = FrameSpec("audit", 0, 0, 0, "none", [obj], [light], 0.5)
        rgba = renderer.render(spec, {model.model_id: model}, K).rgba
        out[name] = (rgba, K @ np.hstack([Rv, t[:, None]]))
    return out
