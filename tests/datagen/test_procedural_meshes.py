"""The built-in procedural meshes: NOCS normalisation, closed outward shells, determinism,
disjoint train/val pools, category-specific geometry (mug handle, bottle cap, laptop lid,
camera lens), variety, colours, and the mesh building blocks on hand-computed values."""
from __future__ import annotations

import hashlib
import io
import os
import re
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import trimesh

from datagen.assets import mesh_parts as mp
from datagen.assets.base import ObjectModel
from datagen.assets.procedural_meshes import (
    MUG_HANDLES,
    POOL_SIZES,
    STYLES,
    build_instance,
    builtin_model,
    builtin_model_ids,
)
from nocsforge_core.categories import BY_NAME, BY_SYNSET, CATEGORY_NAMES

POOLS = list(CATEGORY_NAMES) + ["distractor"]
REPO = Path(__file__).resolve().parents[2]


def sample_indices(category: str, split: str) -> list[int]:
    """Every style (and, for mugs, every handle) at least once, plus the pool's last index."""
    n_styles = len(STYLES[category]) * (len(MUG_HANDLES) if category == "mug" else 1)
    n = POOL_SIZES[category][split]
    first = range(n_styles if split == "train" else min(n_styles, 6))
    return sorted(set(first) | {n - 1})


SAMPLES = [(c, s, i) for c in POOLS for s in ("train", "val") for i in sample_indices(c, s)]


@lru_cache(maxsize=None)
def built(category: str, split: str, index: int):
    return build_instance(category, split, index)


def digest(model: ObjectModel) -> str:
    m = model.mesh
    h = hashlib.sha256()
    for a in (m.vertices, m.faces, m.visual.vertex_colors):
        h.update(np.ascontiguousarray(a).tobytes())
    if model.handle_faces is not None:
        h.update(np.ascontiguousarray(model.handle_faces).tobytes())
    return h.hexdigest()


def part_mask(inst, name: str) -> np.ndarray:
    ids = [k for k, n in enumerate(inst.part_names) if n == name]
    return np.isin(inst.face_part, ids)


def part_vertices(inst, name: str) -> np.ndarray:
    m = inst.model.mesh
    return np.asarray(m.vertices)[np.unique(m.faces[part_mask(inst, name)])]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


# --- pools, ids, fields -------------------------------------------------------------------


def test_pools_ids_are_unique_safe_and_split_disjoint():
    assert set(POOL_SIZES) == set(POOLS)
    for cat in POOLS:
        assert POOL_SIZES[cat]["train"] >= 300 and POOL_SIZES[cat]["val"] >= 30
        train, val = builtin_model_ids(cat, "train"), builtin_model_ids(cat, "val")
        assert len(train) == POOL_SIZES[cat]["train"] and len(val) == POOL_SIZES[cat]["val"]
        assert len(set(train)) == len(train) and len(set(val)) == len(val)
        assert not set(train) & set(val)
        assert all(re.fullmatch(r"[A-Za-z0-9_.-]+", i) for i in train + val)
    assert builtin_model_ids("mug", "train")[42] == "nf-mug-train-0042"


@pytest.mark.parametrize("category,split,index", SAMPLES[::5])
def test_model_fields(category, split, index):
    model = built(category, split, index).model
    assert model.model_id == builtin_model_ids(category, split)[index]
    assert model.category == category
    assert model.source == f"builtin:{category}/{split}/{index}"
    if category == "distractor":
        assert model.cls_id == 0
        assert re.fullmatch(r"\d{8}", model.synset) and model.synset not in BY_SYNSET
    else:
        assert model.cls_id == BY_NAME[category].cls_id and model.synset == BY_NAME[category].synset
    if category == "mug":
        assert model.handle_faces.dtype == bool and model.handle_faces.shape == (len(model.mesh.faces),)
    else:
        assert model.handle_faces is None


def test_distractor_synsets_vary():
    synsets = {built("distractor", "train", i).model.synset for i in range(16)}
    assert len(synsets) >= 6


# --- geometry common to all pools -----------------------------------------------------------


@pytest.mark.parametrize("category,split,index", SAMPLES)
def test_nocs_normalised_closed_outward_coloured(category, split, index):
    inst = built(category, split, index)
    m = inst.model.mesh
    lo, hi = m.bounds
    assert np.abs(0.5 * (lo + hi)).max() < 1e-12
    assert abs(np.linalg.norm(hi - lo) - 1.0) < 1e-9
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 0
    v = np.asarray(m.vertices)
    for k, name in enumerate(inst.part_names):  # every shell on its own is closed and outward
        assert signed_volume(v, m.faces[inst.face_part == k]) > 0, name
    faces = len(m.faces)
    assert (1000 if category != "distractor" else 40) <= faces <= 8200
    cols = m.visual.vertex_colors
    assert m.visual.kind == "vertex" and cols.dtype == np.uint8 and cols.shape == (len(v), 4)
    assert (cols[:, 3] == 255).all()
    if category != "distractor":  # a plain torus or ball may be one colour
        assert len(np.unique(cols[:, :3], axis=0)) >= 2


@pytest.mark.parametrize("category", POOLS)
def test_fix_normals_changes_nothing(category):
    m = built(category, "train", 1).model.mesh
    fixed = m.copy()
    fixed.fix_normals()
    assert np.array_equal(np.asarray(fixed.faces), np.asarray(m.faces))


def test_colours_and_closure_survive_merge_and_obj_round_trip():
    m = builtin_model("can", "train", 2).mesh
    merged = m.copy()
    merged.merge_vertices()
    assert merged.visual.kind == "vertex" and np.array_equal(merged.visual.vertex_colors, m.visual.vertex_colors)
    text = trimesh.exchange.obj.export_obj(m)
    back = trimesh.load(io.BytesIO(text.encode()), file_type="obj", process=False)
    assert back.is_watertight and np.allclose(back.vertices, m.vertices, atol=1e-7)
    assert np.array_equal(back.visual.vertex_colors, m.visual.vertex_colors)


@pytest.mark.parametrize("category", POOLS)
def test_deterministic_bytes(category):
    for index in (0, 5):
        a, b = builtin_model(category, "train", index), builtin_model(category, "train", index)
        assert a is not b and digest(a) == digest(b)


def test_same_bytes_in_another_process_with_other_hash_seed():
    code = (
        "import hashlib, numpy as np\n"
        "from datagen.assets.procedural_meshes import builtin_model\n"
        "m = builtin_model('mug', 'val', 7)\n"
        "h = hashlib.sha256()\n"
        "[h.update(np.ascontiguousarray(a).tobytes()) for a in (m.mesh.vertices, m.mesh.faces, m.mesh.visual.vertex_colors, m.handle_faces)]\n"
        "print(h.hexdigest())\n"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == digest(builtin_model("mug", "val", 7))


@pytest.mark.parametrize("category", POOLS)
def test_train_and_val_instances_are_distinct(category):
    seen = {}
    for split in ("train", "val"):
        for index in range(6):
            d = digest(built(category, split, index).model)
            assert d not in seen, f"{category}/{split}/{index} repeats {seen.get(d)}"
            seen[d] = (split, index)
        # same index, other split: a different shape, not just other colours
        a = built(category, "train", 3).model.mesh.vertices
        b = built(category, "val", 3).model.mesh.vertices
        assert a.shape != b.shape or not np.allclose(a, b)


# --- category geometry --------------------------------------------------------------------


def body_axis(inst) -> tuple[float, float, float]:
    """(x, z) of a revolved body's axis (its x-z box centre) and its largest radius."""
    v = part_vertices(inst, "body")
    cx, cz = 0.5 * (v[:, 0].min() + v[:, 0].max()), 0.5 * (v[:, 2].min() + v[:, 2].max())
    return cx, cz, float(np.hypot(v[:, 0] - cx, v[:, 2] - cz).max())


@pytest.mark.parametrize("index", list(range(16)) + [399])
def test_mug_handle_on_plus_x_outside_the_body(index):
    inst = built("mug", "train", index)
    model = inst.model
    hf = model.handle_faces
    assert 0 < hf.sum() < len(hf)
    assert np.array_equal(hf, part_mask(inst, "handle"))
    handle = trimesh.Trimesh(model.mesh.vertices, model.mesh.faces[hf], process=False)
    assert handle.is_watertight and handle.volume > 0
    cx, cz, radius = body_axis(inst)
    hv = np.asarray(model.mesh.vertices)[np.unique(model.mesh.faces[hf])]
    assert (hv[:, 0] > cx).all()  # the +x side
    # The body's outer radius at each handle vertex's height, from the outward-facing rings.
    body = trimesh.Trimesh(model.mesh.vertices, model.mesh.faces[part_mask(inst, "body")], process=False)
    used = np.unique(body.faces)
    v, n = body.vertices[used], body.vertex_normals[used]
    radial = np.stack([v[:, 0] - cx, v[:, 2] - cz], 1)
    r = np.linalg.norm(radial, axis=1)
    outward = np.einsum("ij,ij->i", n[:, [0, 2]], radial) > 0.3 * np.maximum(r, 1e-12)
    order = np.argsort(v[outward, 1])
    r_body = np.interp(hv[:, 1], v[outward, 1][order], r[outward][order])
    reach = hv[:, 0] - cx
    assert (reach - r_body).max() > 0.25 * radius  # sticks out well beyond the body
    assert np.mean(reach > r_body) > 0.7  # mostly outside; only the sunk ends are inside
    assert np.abs(hv[:, 2] - cz).max() < 0.5 * radius  # a thin loop in the x-y plane
    assert cx < 0  # the box centre shifted toward the handle


@pytest.mark.parametrize("split,index", [("train", i) for i in range(10)] + [("val", 0), ("val", 59)])
def test_bottle_cap_is_up_and_narrow(split, index):
    v = np.asarray(built("bottle", split, index).model.mesh.vertices)
    y = v[:, 1]
    ymin, ymax = y.min(), y.max()
    r = np.hypot(v[:, 0], v[:, 2] / (np.abs(v[:, 2]).max() / np.abs(v[:, 0]).max()))  # undo shampoo squash
    top = r[y > ymax - 0.05 * (ymax - ymin)].max()
    lower_half = r[y < ymin + 0.5 * (ymax - ymin)].max()
    assert top < 0.85 * lower_half


@pytest.mark.parametrize("category,index", [("bowl", i) for i in range(8)] + [("mug", i) for i in range(4)] + [("bottle", 0), ("can", 1)])
def test_open_top_for_bowl_and_mug_closed_top_otherwise(category, index):
    inst = built(category, "train", index)
    v = part_vertices(inst, "body")
    cx, cz, radius = body_axis(inst)
    y = v[:, 1]
    on_axis = np.hypot(v[:, 0] - cx, v[:, 2] - cz) < 1e-7  # the two poles of the revolved body
    pole_y = np.sort(y[on_axis])
    assert len(pole_y) == 2
    height = y.max() - y.min()
    if category in ("bowl", "mug"):
        assert pole_y[1] < y.min() + 0.4 * height  # the inside bottom, low in the object
        top = np.hypot(v[:, 0] - cx, v[:, 2] - cz)[y > y.max() - 0.02 * height]
        assert top.min() > 0.6 * radius  # only the rim up there: open
    else:
        assert pole_y[1] > y.max() - 0.05 * height  # a closed top


@pytest.mark.parametrize("index", list(range(6)) + [399])
def test_laptop_lid_up_screen_front_base_bottom(index):
    inst = built("laptop", "train", index)
    m = inst.model.mesh
    ext = m.extents
    assert ext[1] > 0.35 * ext[0]  # the open lid rises well above the thin base
    assert 70.0 <= inst.params["lid_angle_deg"] <= 130.0
    base, lid, screen = (part_vertices(inst, n) for n in ("base", "lid", "screen"))
    assert np.isclose(base[:, 1].min(), m.bounds[0, 1])
    assert np.isclose(lid[:, 1].max(), m.bounds[1, 1])
    assert base[:, 1].max() - base[:, 1].min() < 0.1 * ext[1]
    # The screen sits on the lid's face that looks toward -z (the lid's thin axis, by PCA).
    normal = np.linalg.svd(lid - lid.mean(axis=0), full_matrices=False)[2][-1]
    normal = -normal if normal[2] > 0 else normal
    assert np.dot(screen.mean(axis=0) - lid.mean(axis=0), normal) > 0
    assert lid[:, 2].max() > base[:, 2].max() - 0.05 * ext[2]  # hinged at the back (+z)
    keys = part_vertices(inst, "keys")
    assert keys[:, 1].min() > base[:, 1].min() and keys[:, 2].mean() > base[:, 2].mean()


@pytest.mark.parametrize("index", list(range(8)) + [399])
def test_camera_lens_points_to_minus_z(index):
    inst = built("camera", "train", index)
    m = inst.model.mesh
    lens, body = part_vertices(inst, "lens"), part_vertices(inst, "body")
    assert np.isclose(lens[:, 2].min(), m.bounds[0, 2])  # the lens is the front-most part
    assert lens[:, 2].mean() < body[:, 2].min() + 0.1 * m.extents[2]
    assert lens[:, 1].min() > body[:, 1].min() and lens[:, 1].max() < body[:, 1].max()
    for grip in ("grip",):
        if grip in inst.part_names:
            assert part_vertices(inst, grip)[:, 0].mean() > 0.0  # the right hand side, +x


# --- variety ------------------------------------------------------------------------------


@pytest.mark.parametrize("category", POOLS)
def test_variety_of_shapes_styles_and_colours(category):
    n = 2 * len(STYLES[category])
    insts = [built(category, "train", i) for i in range(n)]
    ext = np.array([inst.model.extents for inst in insts])
    ratios = np.stack([ext[:, 1] / ext[:, 0], ext[:, 2] / ext[:, 0]], 1)
    spread = ratios.std(axis=0).max() / ratios.mean(axis=0)[ratios.std(axis=0).argmax()]
    assert spread > 0.05
    assert {inst.params["style"] for inst in insts} == set(STYLES[category])
    digests = {digest(inst.model) for inst in insts}
    assert len(digests) == n
    modal = []  # each instance's most common colour
    for inst in insts:
        colours, counts = np.unique(inst.model.mesh.visual.vertex_colors, axis=0, return_counts=True)
        modal.append(tuple(colours[counts.argmax()]))
    colour_sets = {tuple(map(tuple, np.unique(inst.model.mesh.visual.vertex_colors, axis=0))) for inst in insts}
    assert len(colour_sets) == n and len(set(modal)) > n // 3


def test_category_ranges_cover_real_proportions():
    def params(cat, key, n=40):
        return np.array([built(cat, "train", i).params[key] for i in range(n)])

    bottle = params("bottle", "height_over_diameter")
    assert bottle.min() < 2.5 and bottle.max() > 4.3 and ((bottle >= 2) & (bottle <= 5)).all()
    bowl = params("bowl", "depth_over_diameter")
    assert bowl.min() < 0.32 and bowl.max() > 0.52 and ((bowl >= 0.25) & (bowl <= 0.6)).all()
    can = params("can", "height_over_diameter")
    assert can.min() < 1.3 and can.max() > 2.0 and ((can >= 1.1) & (can <= 2.2)).all()
    lid = params("laptop", "lid_angle_deg")
    assert lid.min() < 85 and lid.max() > 115
    assert len({built("mug", "train", i).params["handle"] for i in range(16)}) == len(MUG_HANDLES)


def test_bottle_cap_and_label_colours_differ_from_glass():
    for index in range(5):
        inst = built("bottle", "train", index)
        v, cols = inst.model.mesh.vertices, inst.model.mesh.visual.vertex_colors
        y = v[:, 1]
        top, mid = cols[y > y.max() - 0.01], cols[np.abs(y - np.median(y)) < 0.2]
        bottom = cols[y < y.min() + 0.005]
        assert not np.array_equal(np.unique(top, axis=0), np.unique(bottom, axis=0))
        assert len(np.unique(np.vstack([top, mid, bottom]), axis=0)) >= 3


# --- bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args,match",
    [
        (("chair", "train", 0), "unknown category 'chair'"),
        (("mug", "test", 0), "unknown split 'test'"),
        (("mug", "train", -1), r"index -1 out of range for mug/train: expected 0 <= index < 400"),
        (("mug", "val", 60), r"index 60 out of range for mug/val"),
        (("bowl", "train", 1.5), "index must be an int"),
        (("bowl", "train", True), "index must be an int"),
    ],
)
def test_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        builtin_model(*args)


def test_bad_arguments_for_ids():
    with pytest.raises(ValueError, match="unknown category"):
        builtin_model_ids("Mug", "train")
    with pytest.raises(ValueError, match="unknown split"):
        builtin_model_ids("mug", "validation")


# --- building blocks on hand-computed values ----------------------------------------------


def closed_ok(part: mp.Part) -> trimesh.Trimesh:
    m = trimesh.Trimesh(part.vertices, part.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    return m


def test_revolve_cylinder_is_a_closed_prism_of_known_volume():
    for profile in ([(0, 0), (2, 0), (2, 3), (0, 3)], [(0, 3), (2, 3), (2, 0), (0, 0)]):  # either direction
        part = mp.revolve(profile, np.zeros((4, 4), np.uint8), sections=12)
        m = closed_ok(part)
        assert len(part.vertices) == 2 * 12 + 2  # one vertex per pole
        assert np.isclose(m.volume, 0.5 * 12 * 4 * np.sin(2 * np.pi / 12) * 3)  # regular 12-gon prism
    with pytest.raises(ValueError, match="r = 0"):
        mp.revolve([(1, 0), (0, 1), (1, 2)], np.zeros((3, 4), np.uint8))


def test_revolve_loop_and_angle_convention():
    square = [(1.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0)]
    part = mp.revolve(square, np.zeros((4, 4), np.uint8), sections=8, loop=True)
    m = closed_ok(part)
    # an annulus of regular octagons: (outer - inner area) * height
    assert np.isclose(m.volume, 0.5 * 8 * np.sin(np.pi / 4) * (4 - 1) * 1.0)
    theta = mp.section_angles(8)
    assert np.allclose(part.vertices[:8, [0, 2]], np.stack([np.cos(theta), np.sin(theta)], 1))
    assert np.isclose(np.sin(mp.FRONT_THETA), -1.0)  # theta 3pi/2 faces -z


def test_tube_straight_is_an_elliptic_prism():
    path = np.stack([np.linspace(0, 2, 5), np.zeros(5), np.zeros(5)], 1)
    m = closed_ok(mp.tube(path, 0.3, 0.2, np.zeros(4, np.uint8), sides=16))
    assert np.isclose(m.volume, 0.5 * 16 * np.sin(2 * np.pi / 16) * 0.3 * 0.2 * 2.0)
    assert np.allclose(m.extents, [2.0, 0.4, 0.6])  # thickness in the plane, width along z


def test_boxes_rounded_box_and_hull():
    m = closed_ok(mp.boxes([(0, 0, 0), (5, 0, 0)], [(1, 2, 3), (0.5, 0.5, 0.5)], np.zeros(4, np.uint8)))
    assert np.isclose(m.volume, 48 + 1)
    rb = closed_ok(mp.rounded_box((1, 2, 3), (1.0, 0.5, 0.25), 0.1, np.zeros(4, np.uint8)))
    assert np.allclose(rb.bounds, [[0, 1.5, 2.75], [2, 2.5, 3.25]])  # exact flat faces
    assert 0.97 * 1.0 * 2 * 0.5 * 2 * 0.5 > rb.volume > 0.9 * 1.0  # rounded: a little under 1.0
    cube = closed_ok(mp.hull(np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)] + [[0.5, 0.5, 0.5]], float), np.zeros(4, np.uint8)))
    assert np.isclose(cube.volume, 1.0) and len(cube.vertices) == 8


def test_profile_tools():
    f = mp.fillet([(0, 0), (1, 0), (1, 1)], 0.3, n_arc=5)
    assert np.allclose(f[0], (0, 0)) and np.allclose(f[-1], (1, 1))
    assert np.allclose(f[1], (0.7, 0.0)) and np.allclose(f[-2], (1.0, 0.3)) and len(f) == 7
    # clamped to half the shared 0.1 segment: the two arcs meet in one point there
    g = mp.fillet([(0, 0), (1, 0), (1, 0.1), (0, 0.1)], 5.0)
    assert len(g) == 2 * 8 + 2 - 1 and np.allclose(g[8], (1.0, 0.05))
    pts, tags = mp.add_levels([(0, 0), (0, 2)], [7, 7], [0.5, 1.5], eps=0.01)
    assert np.allclose(pts[:, 1], [0, 0.49, 0.51, 1.49, 1.51, 2]) and (tags == 7).all()
    prof, tags = mp.join((np.array([(0, 0), (1, 0)]), 0), (np.array([(1, 0), (1, 1)]), 1), eps=0.01)
    assert np.allclose(prof, [(0, 0), (1, 0), (1, 0.01), (1, 1)]) and tags.tolist() == [0, 0, 1, 1]
    off = mp.offset_left(np.array([(1.0, 0.0), (1.0, 1.0), (1.0, 2.0)]), 0.1)  # going up: left is -r
    assert np.allclose(off[:, 0], 0.9)
    r = mp.resample([(0, 0), (0, 1), (1, 1)], 0.25, y_range=(0.2, 0.9))
    # refined between 0.2 and 0.9 only: 0.7 / 0.25 -> 3 equal pieces
    assert np.allclose(r[:, 1], [0, 0.2, 0.2 + 0.7 / 3, 0.2 + 1.4 / 3, 0.9, 1, 1]) and np.allclose(r[-1], (1, 1))


def test_assemble_normalises_and_keeps_colours():
    red, blue = mp.rgba((1, 0, 0)), mp.rgba((0, 0, 1))
    parts = [mp.boxes([(0, 0, 0)], [(1, 1, 1)], red), mp.boxes([(3, 0, 0)], [(1, 2, 1)], blue, name="other")]
    mesh, face_part = mp.assemble(parts)
    # the pair spans x -1..4, y -2..2, z -1..1: extents (5, 4, 2), diagonal sqrt(45)
    assert np.allclose(mesh.bounds, np.array([[-2.5, -2, -1], [2.5, 2, 1]]) / np.sqrt(45))
    assert np.allclose(mesh.vertices[0], (np.array([-1, -1, -1]) - [1.5, 0, 0]) / np.sqrt(45))
    assert face_part.tolist() == [0] * 12 + [1] * 12
    cols = mesh.visual.vertex_colors
    assert (cols[:8] == red).all() and (cols[8:] == blue).all()
    assert (mesh.copy().visual.vertex_colors == cols).all()
    with pytest.raises(ValueError, match="at least one part"):
        mp.assemble([])
