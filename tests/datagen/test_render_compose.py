"""Rendering and composition on hand-made assets: geometry, occlusion, anti-aliasing,
NOCS and handle visibility, checked against independent geometry."""
import dataclasses

import cv2
import numpy as np
import pytest
import trimesh

from datagen.assets.base import Background, ObjectModel
from nocsforge_core.categories import CAMERA_K
from datagen.compose import compose
from datagen.config import SceneConfig
from nocsforge_core.geometry import rotation_y
from datagen.sample import FrameSpec, LightSpec, ObjectSpec

H, W = 480, 640
EXACT = SceneConfig(harmonize={"enabled": False})  # no blur / noise: exact colour checks


@pytest.fixture(scope="module")
def renderer():
    from datagen.render import Renderer

    r = Renderer(W, H)
    yield r
    r.close()


def _coloured(mesh, rgb):
    mesh.visual.vertex_colors = np.tile([*rgb, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    return mesh


def box_model(extents=(0.3, 0.8, 0.5)):
    m = trimesh.creation.box(extents=extents)
    m.apply_scale(1.0 / np.linalg.norm(m.extents))
    return ObjectModel("box", "can", 4, "02946921", _coloured(m, (200, 40, 40)))


def mug_model():
    """A box body with a box 'handle' on +x, as one mesh with handle_faces."""
    body = _coloured(trimesh.creation.box(extents=[0.6, 0.8, 0.6]), (40, 200, 40))
    handle = _coloured(trimesh.creation.box(extents=[0.25, 0.4, 0.1]), (40, 40, 200))
    handle.apply_translation([0.425, 0.0, 0.0])
    mesh = trimesh.util.concatenate([body, handle])
    c = mesh.bounds.mean(0)
    mesh.apply_translation(-c)
    mesh.apply_scale(1.0 / np.linalg.norm(mesh.extents))
    hf = np.zeros(len(mesh.faces), bool)
    hf[len(body.faces):] = True
    return ObjectModel("mug", "mug", 6, "03797390", mesh, handle_faces=hf)


def plane_background(z=1.0, rgb=(90, 90, 90)):
    return Background("bg", np.full((H, W, 3), rgb, np.uint8), np.full((H, W), z, np.float32), CAMERA_K.copy())


def spec_of(model, R, t, s):
    light = LightSpec("directional", np.ones(3), 3.0, np.zeros(3), np.array([0.0, 0.6, 0.8]))
    obj = ObjectSpec(1, model.model_id, model.category, model.cls_id, model.synset, R, np.asarray(t, float), s, model.extents)
    return FrameSpec("train", 0, 0, 0, "bg", [obj], [light], 0.3)


def backproject(depth, mask):
    rows, cols = np.nonzero(mask)
    z = depth[rows, cols].astype(np.float64)
    K = CAMERA_K
    return np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], 1), rows, cols


def test_rendered_depth_lies_on_the_posed_box(renderer):
    model = box_model()
    R, t, s = rotation_y(0.4) @ trimesh.transformations.rotation_matrix(0.3, [1, 0, 0])[:3, :3], np.array([0.05, -0.02, 0.7]), 0.2
    out = renderer.render(spec_of(model, R, t, s), {"box": model}, CAMERA_K)
    assert np.array_equal(out.depth > 0, out.inst > 0)  # depth and mask from the same pass
    inner = out.rgba[:, :, 3] == 255
    r, g, b = (np.median(out.rgba[:, :, c][inner]) for c in range(3))
    assert r > 2 * g and r > 2 * b and r > 60  # the vertex colours (200, 40, 40) are used
    X, _, _ = backproject(out.depth, out.inst > 0)
    n = (X - t) @ R / s
    half = model.extents / 2
    # On the box surface: the largest normalised coordinate is 1 (0.05 mm at this size).
    assert np.abs(np.max(np.abs(n) / half, axis=1) - 1).max() < 2e-3
    # The mask's centroid is near the projection of the box centre.
    uv = (CAMERA_K @ t)[:2] / t[2]
    rows, cols = np.nonzero(out.inst > 0)
    assert abs(cols.mean() - uv[0]) < 15 and abs(rows.mean() - uv[1]) < 15


def test_compose_nocs_occlusion_and_antialiasing(renderer):
    model = box_model()
    R, t, s = rotation_y(0.5), np.array([0.0, 0.0, 0.7]), 0.25
    out = renderer.render(spec_of(model, R, t, s), {"box": model}, CAMERA_K)
    bg = plane_background(z=1.0)
    # Real geometry in front of the object on the left half of the image.
    bg.depth[:, : W // 2] = 0.5
    frame = compose(bg, out, spec_of(model, R, t, s), EXACT)
    left, right = np.zeros((H, W), bool), np.zeros((H, W), bool)
    left[:, : W // 2], right[:, W // 2:] = True, True
    assert (out.inst[left] > 0).any() and (out.inst[right] > 0).any()
    assert not (frame.mask[left] != 255).any()  # hidden by the background
    assert np.array_equal(frame.mask[right] == 1, out.inst[right] == 1)
    assert np.all(frame.depth_mm[left] == 500)
    assert np.all(frame.rgb[left] == 90)
    # NOCS: back-projecting the written depth through the inverse pose gives the NOCS map.
    vis = frame.mask == 1
    X, rows, cols = backproject(frame.depth_mm / 1000.0, vis)
    assert np.abs((X - t) @ R / s - frame.nocs[rows, cols]).max() < 1e-6
    assert frame.nocs_valid[vis].all() and not frame.nocs_valid[~vis].any()
    # Anti-aliased edge: some pixels outside the mask are blends of object and background.
    edge = (out.rgba[:, :, 3] > 0) & (out.rgba[:, :, 3] < 255) & right
    assert edge.sum() > 50
    blend = frame.rgb[edge].astype(int)
    assert np.any(blend != 90)
    inst = frame.instances[0]
    assert inst.visible_pixels == vis.sum()
    ys, xs = np.nonzero(vis)
    assert inst.bbox.tolist() == [ys.min(), xs.min(), ys.max() + 1, xs.max() + 1]


def test_mug_handle_visibility_follows_the_view(renderer):
    model = mug_model()
    t, s = np.array([0.0, 0.05, 0.6]), 0.15
    seen = {}
    # Handle on NOCS +x. yaw 0: handle to the camera's right (visible); yaw -pi/2: +x maps to
    # camera +z (pointing away, behind the body).
    for yaw in (0.0, -np.pi / 2):
        R = rotation_y(yaw)
        spec = spec_of(model, R, t, s)
        out = renderer.render(spec, {"mug": model}, CAMERA_K)
        frame = compose(plane_background(), out, spec, SceneConfig())
        seen[yaw] = frame.instances[0].handle_visible
        assert set(np.unique(frame.mask)) == {1, 255}  # handle pixels carry the mug's id
    assert seen[0.0] is True and seen[-np.pi / 2] is False


def test_noise_estimator_and_harmonized_layer_stay_inside_the_objects(renderer):
    from nocsforge_core.images import image_noise_sigma

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    smooth = (100 + 50 * np.sin(xx / 40.0) + 30 * np.cos(yy / 25.0))[:, :, None].repeat(3, 2)
    for sigma in (2.0, 6.0):
        img = np.clip(smooth + rng.normal(0, sigma, smooth.shape), 0, 255).astype(np.uint8)
        assert abs(image_noise_sigma(img) - sigma) / sigma < 0.15
    model = box_model()
    R, t, s = rotation_y(0.2), np.array([0.0, 0.0, 0.7]), 0.25
    spec = spec_of(model, R, t, s)
    out = renderer.render(spec, {"box": model}, CAMERA_K)
    bg = dataclasses.replace(plane_background(), rgb=np.clip(smooth + rng.normal(0, 4.0, smooth.shape), 0, 255).astype(np.uint8))
    a = compose(bg, out, spec, SceneConfig())
    b = compose(bg, out, spec, SceneConfig())
    assert np.array_equal(a.rgb, b.rgb)  # seeded per frame
    assert bg.info == {}  # the (cached, shared) background is only read
    sigma = image_noise_sigma(bg.rgb)
    assert np.array_equal(compose(bg, out, spec, SceneConfig(), noise_sigma=sigma).rgb, a.rgb)  # a kept sigma
    exact = compose(bg, out, spec, EXACT)
    near = cv2.dilate((out.rgba[:, :, 3] > 0).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert np.array_equal(a.rgb[~near], exact.rgb[~near])  # the background is untouched
    assert np.any(a.rgb[near] != exact.rgb[near])
    assert np.array_equal(a.mask, exact.mask) and np.array_equal(a.depth_mm, exact.depth_mm)


def _textured_model(model_id, seed):
    """A textured sphere (a scan-like mesh: UVs + an image)."""
    from PIL import Image
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    m = trimesh.creation.uv_sphere(radius=0.5, count=[24, 24])
    rng = np.random.default_rng(seed)
    img = Image.fromarray(rng.integers(0, 255, (64, 64, 4), dtype=np.uint8), "RGBA")
    uv = np.stack([np.arctan2(m.vertices[:, 2], m.vertices[:, 0]) / (2 * np.pi) + 0.5,
                   m.vertices[:, 1] + 0.5], 1)
    m.visual = TextureVisuals(uv=uv, material=PBRMaterial(baseColorTexture=img, baseColorFactor=[255] * 4))
    m.apply_scale(1.0 / np.linalg.norm(m.extents))
    return ObjectModel(model_id, "bowl", 2, "02880940", m)


def test_resident_meshes_render_the_pixels_of_a_fresh_upload(renderer):
    """Meshes and textures stay in the GL context across frames (uploaded once); a frame
    rendered after others gives the bytes of a first upload into an emptied context (one
    renderer per process: pyrender's EGL teardown ends every context of the process)."""
    a, b, mug = _textured_model("a", 1), _textured_model("b", 2), mug_model()
    models = {"a": a, "b": b, "mug": mug}
    frames = [spec_of(a, rotation_y(0.3), [0.0, 0.0, 0.8], 0.25), spec_of(b, rotation_y(1.0), [0.05, 0.0, 0.7], 0.3),
              spec_of(mug, rotation_y(2.0), [0.0, 0.05, 0.9], 0.3)]
    renderer.clear()
    for spec in frames:  # warm: every model uploaded
        renderer.render(spec, models, CAMERA_K)
    builds = renderer.mesh_builds
    again = [renderer.render(spec, models, CAMERA_K) for spec in frames]
    assert renderer.mesh_builds == builds  # nothing rebuilt
    gl_meshes = renderer._gl._renderer._meshes
    assert all(pm in gl_meshes for m in models.values() for pm, _ in renderer._parts(m))  # all resident
    for spec, out in zip(frames, again):
        renderer.clear()
        ref = renderer.render(spec, models, CAMERA_K)
        assert len(renderer._gl._renderer._meshes) == len(renderer._parts(models[spec.objects[0].model_id]))
        assert (out.inst > 0).sum() > 1000
        for k in ("rgba", "depth", "inst", "handle"):
            assert np.array_equal(getattr(out, k), getattr(ref, k)), k


def test_resident_meshes_are_bounded():
    from datagen.render import _gpu_bytes, _pyrender_parts, _ResidentMeshes

    models = [_textured_model(k, i) for i, k in enumerate("abc")]
    res = _ResidentMeshes(max_bytes=1 << 40, max_items=2)
    for m in (models[0], models[1], models[2], models[0]):
        res.get(m)
    assert res.builds == 4  # "a" was evicted by "c", then built again
    assert len(res.meshes()) == 2
    one = _gpu_bytes(_pyrender_parts(models[0]))
    res = _ResidentMeshes(max_bytes=int(1.5 * one), max_items=100)
    for m in models:
        res.get(m)
    assert len(res._entries) == 1 and res.bytes <= 1.5 * one


def test_draw_order_is_pyrenders_rule_with_ties_in_the_order_added():
    """Nodes sharing a pose (a mug's body and handle) are drawn in the order they were added,
    not in the order of pyrender's set of nodes (memory addresses), so the pixels at their
    joint are the same in every run; otherwise far to near, opaque before transparent."""
    import pyrender
    import trimesh

    from datagen.render import draw_order

    scene = pyrender.Scene()
    scene.add(pyrender.PerspectiveCamera(yfov=1.0), pose=np.eye(4))
    solid = pyrender.Mesh.from_trimesh(trimesh.creation.box())
    glass = pyrender.Mesh.from_trimesh(trimesh.creation.box())
    for prim in glass.primitives:
        prim.material.alphaMode = "BLEND"
        prim.material.baseColorFactor = [1.0, 1.0, 1.0, 0.5]
    assert glass.is_transparent and not solid.is_transparent
    added, expected = {}, []
    poses = [(-1.0, solid)] * 6 + [(-3.0, solid), (-2.0, glass)]  # z of the node in the camera's -z view
    for z, mesh in poses:
        pose = np.eye(4)
        pose[2, 3] = z
        node = scene.add(mesh, pose=pose)
        added[node] = len(added)
        expected.append(node)
    order = draw_order(scene, added)
    assert len(order) == len(poses)
    far_solid, glass_node, ties = expected[6], expected[7], expected[:6]
    assert order == [far_solid, *ties, glass_node]
