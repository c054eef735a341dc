"""One mesh file -> one NOCS-normalised, cleaned, coloured mesh (+ a mug's handle faces).

The steps, in order (:func:`prepare_mesh`):

1. load with trimesh; a scene (glTF / GLB, multi-material OBJ) becomes its parts with their
   node transforms baked in;
2. check: unreadable, empty, too many faces (``max_faces``), non-finite vertices, flat (the
   smallest box extent below ``min_thickness`` of the largest: a sheet, one triangle) ->
   a mesh :class:`~nocsforge_core.skips.Skipped`;
3. unify colour: every part becomes either UV + base-colour image or per-vertex RGBA; several
   textured parts are packed into one texture atlas (trimesh's ``material.pack``) so that
   the result is one ``trimesh.Trimesh`` with one material, as the renderer needs;
4. rotate the source's canonical axes (``up``, ``front``, or found from the geometry with
   ``up: auto``: :mod:`nocsforge_core.mesh_orient`) onto NOCS (+y up, front -z);
5. clean: merge duplicate vertices (not across UV / colour seams), drop degenerate and
   duplicate faces, make the winding consistent and outward (``trimesh.repair.fix_normals``);
   more than ``face_budget`` faces: decimated (:mod:`datagen.assets.mesh_simplify`), cleaned again;
6. normalise to NOCS (Wang et al., "Normalized Object Coordinate Space for Category-Level
   6D Object Pose and Size Estimation", CVPR 2019): tight axis-aligned box centred at the
   origin, space diagonal 1; textures longer than ``max_texture_px`` downscaled;
7. mark ``double_sided`` where the surface is not watertight (open shells, single walls:
   their back faces are visible and must not be culled);
8. mugs: handle faces from part names containing "handle" when the file labels them,
   otherwise from geometry (:func:`find_handle_faces`);
9. the canonical-frame check (:func:`nocsforge_core.mesh_orient.check_canonical`): a bottle,
   bowl, can or mug whose symmetry axis is not NOCS y is skipped ("orientation").

The result is a dict of arrays (vertices, faces, uv + PNG texture bytes or vertex colours,
handle faces, flags), the form the cache stores; the library always rebuilds the mesh from it
(:func:`mesh_from_arrays`), so a cached and a fresh load give the same bytes.

Loading and merging (steps 1, 3) live in :mod:`datagen.assets.mesh_load`, the geometric handle
fit in :mod:`datagen.assets.mesh_handles`; their public names are re-exported here.
"""
from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from trimesh.visual.material import PBRMaterial
from trimesh.visual.texture import TextureVisuals

from datagen.assets import mesh_simplify
from datagen.assets.mesh_handles import find_handle_faces
from datagen.assets.mesh_load import load_parts, merge_parts, referenced_files, refused_texture
from nocsforge_core import mesh_orient
from nocsforge_core.mesh_orient import AXES, canonical_rotation, orientation as _orientation
from nocsforge_core.skips import Skipped

__all__ = ["AXES", "canonical_rotation", "load_parts", "merge_parts", "referenced_files",
           "clean_geometry", "is_watertight", "find_handle_faces", "prepare_mesh", "mesh_from_arrays"]

log = logging.getLogger(__name__)

# pyrender's defaults for vertex-coloured meshes; textured meshes get the same so both kinds
# look alike under one light (OBJ's Ns / Ks have no faithful metallic-roughness mapping).
METALLIC, ROUGHNESS = 0.2, 0.8


# --------------------------------------------------------------------------- cleaning


def _quantise(a: np.ndarray, step: float) -> np.ndarray:
    return np.round(np.asarray(a, np.float64) / step).astype(np.int64)


def _normalise(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre the tight box at the origin and scale the diagonal to 1; returns the diagonal."""
    lo, hi = vertices.min(0), vertices.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diag) or diag <= 1e-12:
        return vertices, diag
    return (vertices - (lo + hi) / 2.0) / diag, diag


def clean_geometry(vertices, faces, attrs, path=""):
    """Merge vertices, drop degenerate / duplicate faces, fix winding; vertices pre-normalised.

    vertices: (V, 3); faces: (F, 3); attrs: (V, k) per-vertex attributes (UV or RGBA) that a
    merge must respect (seams stay split). Returns ``(vertices, faces, attrs, topo_faces,
    keep)``: ``topo_faces`` (F, 3) are the same faces over merged positions (one index per
    distinct position, seams joined: for adjacency, watertightness and winding), ``keep``
    the (F_in,) mask of the input faces that were kept.
    """
    # Positions quantised at 1e-9 of the diagonal; attributes at 1e-9 (UV) or exactly (RGBA).
    pos_q = _quantise(vertices, 1e-9)
    attr_q = attrs.astype(np.int64) if attrs.dtype == np.uint8 else _quantise(attrs, 1e-9)
    _, first, inverse = np.unique(np.hstack([pos_q, attr_q]), axis=0, return_index=True,
                                  return_inverse=True)
    vertices, attrs = vertices[first], attrs[first]
    faces = inverse.reshape(-1)[faces]
    _, pos_first, pos_inverse = np.unique(pos_q[first], axis=0, return_index=True,
                                          return_inverse=True)
    topo = pos_inverse.reshape(-1)[faces]

    topo_mesh = trimesh.Trimesh(vertices[pos_first], topo, process=False)
    keep = topo_mesh.nondegenerate_faces(height=1e-8)
    keep &= (topo[:, 0] != topo[:, 1]) & (topo[:, 1] != topo[:, 2]) & (topo[:, 0] != topo[:, 2])
    unique = np.zeros(len(topo), bool)
    kept_idx = np.nonzero(keep)[0]
    _, first_face = np.unique(np.sort(topo[kept_idx], axis=1), axis=0, return_index=True)
    unique[kept_idx[np.sort(first_face)]] = True  # a face and its reverse twin: keep one
    keep &= unique
    faces, topo = faces[keep], topo[keep]
    if len(faces) == 0:
        raise Skipped.mesh("degenerate", path, "no face with non-zero area")

    topo_mesh = trimesh.Trimesh(topo_mesh.vertices, topo, process=False)
    before = topo_mesh.face_normals.copy()
    trimesh.repair.fix_normals(topo_mesh, multibody=True)
    flipped = np.einsum("ij,ij->i", before, topo_mesh.face_normals) < 0
    faces[flipped] = faces[flipped][:, ::-1]
    topo = np.asarray(topo_mesh.faces, np.int64)

    # Drop vertices no face uses (so the box is tight), keeping topo indices aligned.
    used = np.unique(faces)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    topo_used = np.unique(topo)
    topo_remap = np.full(topo.max() + 1, -1)
    topo_remap[topo_used] = np.arange(len(topo_used))
    return vertices[used], remap[faces], attrs[used], topo_remap[topo], keep


def is_watertight(topo_faces: np.ndarray) -> bool:
    """Every edge shared by exactly two faces, traversed in opposite directions."""
    edges = topo_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    tight, wound = trimesh.graph.is_watertight(edges)
    return bool(tight and wound)



# --------------------------------------------------------------------------- pipeline


def _unit_guess(diagonal: float) -> str:
    """The length unit a source probably uses, from its box diagonal (objects of 5 cm to 1 m)."""
    return "m" if diagonal < 3.0 else ("cm" if diagonal < 150.0 else "mm")


def prepare_mesh(path: str | Path, up: str = "+y", front: str = "-z", max_faces: int = 5_000_000,
                 detect_handle: bool = False, rng: np.random.Generator | None = None,
                 sandbox: str | Path | None = None, category: str = "distractor", face_budget: int = 10_000,
                 max_texture_px: int = 2048, min_thickness: float = 0.01, check_frame: bool = True,
                 rule: mesh_orient.OrientRule | None = None, up_source: str = "folder") -> dict:
    """Load, check, orient, clean, simplify and normalise one mesh file; the array form of the result.

    Raises a mesh :class:`~nocsforge_core.skips.Skipped` for unusable files. ``up`` /
    ``front``: the source's axes, or "auto" (:mod:`nocsforge_core.mesh_orient`, by ``rule``,
    default the NOCS ``category``'s). ``detect_handle`` (mugs) adds ``handle_faces``; ``rng`` seeds the surface
    sampling of the handle fit; ``sandbox`` as in :func:`load_parts`. More than
    ``face_budget`` faces: decimated; a texture longer than ``max_texture_px``: downscaled;
    smallest / largest box extent below ``min_thickness``: skipped ("flat"); ``check_frame``:
    the canonical-frame check (skipped "orientation" only when nothing settles a symmetric
    category's axis; its measures are recorded, :func:`nocsforge_core.mesh_orient.frame_check`;
    ``up_source`` "override" when a per-file override gave ``up``). A texture the file names but
    that is missing is logged (the flat colour is used instead).
    """
    path = Path(path)
    rule = mesh_orient.OrientRule.of(category) if rule is None else rule
    if path.suffix.lower() in (".obj", ".gltf") and path.is_file():
        missing = referenced_files(path)[1]
        if missing:
            log.warning("mesh %s references missing files %s; using flat material colours", path, missing)
        refused = refused_texture(path, sandbox)
        if refused is not None:
            raise Skipped.mesh("texture_refused", path, refused)
    parts = [p for p in load_parts(path, sandbox) if len(p.faces)]
    n_faces = sum(len(p.faces) for p in parts)
    if n_faces == 0 or sum(len(p.vertices) for p in parts) == 0:
        raise Skipped.mesh("empty", path, "no triangles")
    if n_faces > max_faces:
        raise Skipped.mesh("too_many_faces", path, f"{n_faces} faces > max_faces={max_faces}")
    for p in parts:
        if len(p.faces) and (p.faces.min() < 0 or p.faces.max() >= len(p.vertices)):
            raise Skipped.mesh("unreadable", path, f"part {p.name!r} indexes missing vertices")
        used = np.unique(p.faces)
        if not np.isfinite(p.vertices[used]).all():
            raise Skipped.mesh("non_finite", path, f"part {p.name!r} has NaN / inf vertices")
        if p.uv is not None and not np.isfinite(p.uv[used]).all():
            raise Skipped.mesh("non_finite", path, f"part {p.name!r} has NaN / inf UVs")
    try:
        vertices, faces, visual = merge_parts(parts, path)
    except Exception as e:  # broken or unreadable texture images surface here
        raise Skipped.mesh("unreadable", path, f"textures: {type(e).__name__}: {e}") from None

    textured = "uv" in visual
    attrs = visual["uv"] if textured else visual["colors"]
    used = np.unique(faces)  # unreferenced vertices must not widen the box
    remap = np.zeros(len(vertices), np.int64)
    remap[used] = np.arange(len(used))
    vertices, faces, attrs = vertices[used], remap[faces], attrs[used]
    with np.errstate(over="ignore", invalid="ignore"):
        lo, hi = vertices.min(0), vertices.max(0)
        source_diag = float(np.linalg.norm(hi - lo))
    if not np.isfinite(source_diag):
        raise Skipped.mesh("non_finite", path, "coordinates overflow")
    if source_diag <= 1e-12:
        raise Skipped.mesh("degenerate", path, "all vertices coincide")
    tri = (vertices[faces] - lo) / source_diag
    if not (np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-12).any():
        raise Skipped.mesh("degenerate", path, "no face with non-zero area")
    # Extents along the principal axes, so that a tilted sheet counts as flat too.
    centred = (vertices - vertices.mean(0)) / source_diag
    axes = np.linalg.svd(centred, full_matrices=False)[2]
    extents = np.sort(np.ptp(centred @ axes.T, axis=0)) * source_diag
    if extents[0] < min_thickness * extents[2]:
        raise Skipped.mesh("flat", path, f"extents {np.round(extents[::-1], 6).tolist()} along its principal axes: "
                          f"thinner than min_thickness={min_thickness} of the largest (a single sheet)")
    try:
        orient = _orientation((vertices - (lo + hi) / 2) / source_diag, faces, up, front, rule)
    except Exception as e:  # e.g. a degenerate convex hull; the mesh cannot be oriented
        raise Skipped.mesh("orientation", path, f"up: auto failed: {type(e).__name__}: {e}") from None
    vertices = vertices @ orient.R.T
    vertices, diag = _normalise(vertices)
    handle_label = np.array([("handle" in p.name.lower()) for p in parts])[visual["part_of_face"]]
    vertices, faces, attrs, topo, keep = clean_geometry(vertices, faces, attrs, path)
    handle_label = handle_label[keep]
    faces_cleaned = len(faces)
    simplified = None
    if len(faces) > face_budget:
        vertices, faces, attrs, handle_label, topo, simplified = _to_budget(vertices, faces, attrs, handle_label,
                                                                            face_budget, path)
    vertices, diag = _normalise(vertices)
    if diag <= 1e-12:
        raise Skipped.mesh("degenerate", path, "no extent left after cleaning")

    arrays = {"vertices": vertices, "faces": faces, "double_sided": np.bool_(not is_watertight(topo))}
    texture_size = None
    if textured:
        arrays["uv"] = attrs
        image = visual["image"]
        texture_size = [list(image.size), None]
        image = mesh_simplify.downscale_texture(image, max_texture_px)
        texture_size[1] = list(image.size)
        buf = io.BytesIO()
        image.save(buf, format="PNG")
        arrays["texture_png"] = np.frombuffer(buf.getvalue(), np.uint8)
    else:
        arrays["vertex_colors"] = attrs.astype(np.uint8)
    info = {"source_faces": int(n_faces), "faces_cleaned": int(faces_cleaned), "faces": int(len(faces)),
            "parts": len(parts), "up": [round(float(x), 6) for x in orient.up],
            "front": [round(float(x), 6) for x in orient.front], "orientation": orient.how,
            "orientation_detail": orient.detail, "source_diagonal": source_diag,
            "unit_guess": _unit_guess(source_diag), "texture_size": texture_size}
    if simplified is not None:
        info["simplified"] = simplified
    handle = None
    if detect_handle:
        if handle_label.any():
            handle, info["handle_source"] = handle_label, "label"
        else:
            rng = rng if rng is not None else np.random.default_rng(0)
            handle = find_handle_faces(vertices, faces, topo, rng)
            info["handle_source"] = "geometry"
            if not handle.any():
                log.warning("mug mesh %s: no handle found (no part outside a round body); its handle "
                            "will count as hidden in every frame", path)
        arrays["handle_faces"] = handle
        info["handle_found"] = bool(handle.any())
    if check_frame:
        up_from = "override" if up_source == "override" else ("auto" if up == "auto" else "folder")
        why, measures = mesh_orient.frame_check(vertices, faces, rule, handle, up_from)
        if why is not None:
            raise Skipped.mesh("orientation", path, f"{why}; up was {up!r}" + (
                "" if up == "auto" else " (try up: auto, or a per-file override)"))
        info.update(measures)
    arrays["info_json"] = np.frombuffer(json.dumps(info, sort_keys=True).encode(), np.uint8)
    return arrays


def _to_budget(vertices, faces, attrs, handle_label, face_budget: int, path: Path):
    """Decimate to ``face_budget`` faces (quadric; vertex clustering where that stalls, on thin
    triangles: :mod:`datagen.assets.mesh_simplify`), cleaned again. A mesh Skipped
    ("too_many_faces") when even that does not fit the budget. Returns the cleaned arrays,
    the topology and how it was simplified."""
    n = len(faces)
    reached = mesh_simplify.quadric_reaches(vertices, faces, face_budget)
    if reached <= face_budget:
        out, how = mesh_simplify.simplify(vertices, faces, attrs, handle_label, face_budget), "quadric"
    else:
        log.warning("mesh %s: quadric decimation stops at %d of %d faces (face_budget=%d; thin triangles?); "
                    "merging its vertices on a grid instead", path, reached, n, face_budget)
        out, how = mesh_simplify.cluster(vertices, faces, attrs, handle_label, face_budget), "clustered"
    vertices, faces, attrs, handle_label = out
    if len(faces) == 0 or len(faces) > face_budget:
        raise Skipped.mesh("too_many_faces", path, f"{n} faces cannot be simplified to face_budget={face_budget}")
    vertices, _ = _normalise(vertices)
    vertices, faces, attrs, topo, keep = clean_geometry(vertices, faces, attrs, path)
    return vertices, faces, attrs, handle_label[keep], topo, how


def mesh_from_arrays(arrays: dict) -> tuple[trimesh.Trimesh, np.ndarray | None, dict]:
    """Rebuild ``(mesh, handle_faces or None, info)`` from :func:`prepare_mesh`'s arrays."""
    double_sided = bool(arrays["double_sided"])
    if "texture_png" in arrays:
        image = Image.open(io.BytesIO(np.asarray(arrays["texture_png"], np.uint8).tobytes()))
        image.load()
        material = PBRMaterial(baseColorTexture=image, baseColorFactor=[255, 255, 255, 255],
                               metallicFactor=METALLIC, roughnessFactor=ROUGHNESS,
                               doubleSided=double_sided)
        visual = TextureVisuals(uv=np.asarray(arrays["uv"], np.float64), material=material)
    else:
        visual = trimesh.visual.ColorVisuals(vertex_colors=np.asarray(arrays["vertex_colors"], np.uint8))
    mesh = trimesh.Trimesh(np.asarray(arrays["vertices"], np.float64),
                           np.asarray(arrays["faces"], np.int64), visual=visual, process=False)
    mesh.metadata["double_sided"] = double_sided
    info = json.loads(np.asarray(arrays["info_json"], np.uint8).tobytes().decode())
    handle = arrays.get("handle_faces")
    return mesh, (None if handle is None else np.asarray(handle, bool)), info
