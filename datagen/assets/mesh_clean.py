"""One mesh file -> one NOCS-normalised, cleaned, coloured mesh (+ a mug's handle faces).

The steps, in order (:func:`prepare_mesh`):

1. load with trimesh; a scene (glTF / GLB, multi-material OBJ) becomes its parts with their
   node transforms baked in;
2. check: unreadable, empty, too many faces, non-finite vertices -> :class:`MeshSkipped`;
3. unify colour: every part becomes either UV + base-colour image or per-vertex RGBA; several
   textured parts are packed into one texture atlas (trimesh's ``material.pack``) so that
   the result is one ``trimesh.Trimesh`` with one material, as the renderer needs;
4. rotate the source's canonical axes (``up``, ``front``) onto NOCS (+y up, front -z);
5. clean: merge duplicate vertices (not across UV / colour seams), drop degenerate and
   duplicate faces, make the winding consistent and outward (``trimesh.repair.fix_normals``);
6. normalise to NOCS (Wang et al., "Normalized Object Coordinate Space for Category-Level
   6D Object Pose and Size Estimation", CVPR 2019): tight axis-aligned box centred at the
   origin, space diagonal 1;
7. mark ``double_sided`` where the surface is not watertight (open shells, single walls:
   their back faces are visible and must not be culled);
8. mugs: handle faces from part names containing "handle" when the file labels them,
   otherwise from geometry (:func:`find_handle_faces`).

The result is a dict of arrays (vertices, faces, uv + PNG texture bytes or vertex colours,
handle faces, flags), the form the cache stores; the library always rebuilds the mesh from it
(:func:`mesh_from_arrays`), so a cached and a fresh load give the same bytes.
"""
from __future__ import annotations

import io
import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from trimesh.visual.material import PBRMaterial, SimpleMaterial
from trimesh.visual.texture import TextureVisuals

log = logging.getLogger(__name__)

SKIP_REASONS = ("unreadable", "empty", "too_many_faces", "non_finite", "degenerate")
AXES: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}
DEFAULT_RGBA = np.array([180, 180, 180, 255], dtype=np.uint8)  # meshes with no colour at all
# pyrender's defaults for vertex-coloured meshes; textured meshes get the same so both kinds
# look alike under one light (OBJ's Ns / Ks have no faithful metallic-roughness mapping).
METALLIC, ROUGHNESS = 0.2, 0.8
# A mug body counts as round when this fraction of its (height, angle) cells has its outermost
# point within this relative distance of the fitted circle (a 12-gon deviates 3.4 %).
ROUND_TOLERANCE, ROUND_FRACTION = 0.06, 0.6
_MAX_TILES = 16  # untile repeating UVs up to this many copies of a texture before packing
_MAX_TILED_PIXELS = 4096 * 4096


class MeshSkipped(Exception):
    """A mesh file that cannot be used. ``reason`` is one of :data:`SKIP_REASONS`."""

    def __init__(self, reason: str, path: str | Path, detail: str = ""):
        if reason not in SKIP_REASONS:
            raise ValueError(f"unknown skip reason {reason!r}; expected one of {SKIP_REASONS}")
        self.reason, self.path, self.detail = reason, str(path), detail
        super().__init__(f"skipped mesh {path}: {reason}" + (f" ({detail})" if detail else ""))


def canonical_rotation(up: str, front: str) -> np.ndarray:
    """(3, 3) rotation taking the source's ``up`` axis to NOCS +y and ``front`` to NOCS -z.

    up, front: one of ``+x -x +y -y +z -z``, perpendicular. Always a proper rotation (det +1):
    a mirror would turn a mug's handle to the other side, so it is not expressible here.
    """
    for name, ax in (("up", up), ("front", front)):
        if ax not in AXES:
            raise ValueError(f"{name} axis {ax!r} is not one of {list(AXES)}")
    u, f = np.array(AXES[up]), np.array(AXES[front])
    if abs(u @ f) > 0.5:
        raise ValueError(f"up {up!r} and front {front!r} must be perpendicular axes")
    # Rows are the NOCS axes written in source coordinates: y = up, z = -front, x = y cross z.
    y, z = u, -f
    return np.stack([np.cross(y, z), y, z])


# --------------------------------------------------------------------------- loading


@dataclass
class _Part:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    name: str
    uv: np.ndarray | None = None  # (V, 2), with image
    image: Image.Image | None = None  # RGBA base colour
    colors: np.ndarray | None = None  # (V, 4) uint8


def _base_color(mat) -> tuple[Image.Image | None, np.ndarray]:
    """A material's base-colour image (RGBA, factor baked in) and its flat RGBA colour.

    Follows trimesh's atlas packer: a PBR texture is multiplied by ``baseColorFactor``; an OBJ
    (Simple) material with ``map_Kd`` uses the image alone (``Kd`` is ignored there).
    """
    if isinstance(mat, PBRMaterial):
        factor = mat.baseColorFactor
        flat = DEFAULT_RGBA if factor is None else trimesh.visual.color.to_rgba(factor).reshape(4)
        if mat.baseColorTexture is not None:
            img = mat.baseColorTexture.convert("RGBA")
            if factor is not None:
                scaled = np.asarray(img, np.float64) * (flat.astype(np.float64) / 255.0)
                img = Image.fromarray(np.round(scaled).astype(np.uint8), "RGBA")
            return img, flat
        return None, flat.astype(np.uint8)
    image = getattr(mat, "image", None)
    diffuse = getattr(mat, "diffuse", None)
    flat = DEFAULT_RGBA if diffuse is None else np.asarray(diffuse, np.uint8).reshape(4)
    return (image.convert("RGBA") if image is not None else None), flat


def _part_from_trimesh(m: trimesh.Trimesh, name: str) -> _Part:
    v = np.asarray(m.vertices, np.float64)
    f = np.asarray(m.faces, np.int64).reshape(-1, 3)
    vis = m.visual
    if isinstance(vis, TextureVisuals):
        image, flat = _base_color(vis.material)
        uv = None if vis.uv is None else np.asarray(vis.uv, np.float64)
        if image is not None and uv is not None and uv.shape == (len(v), 2):
            return _Part(v, f, name, uv=uv, image=image)
        return _Part(v, f, name, colors=np.tile(flat, (len(v), 1)))
    kind = getattr(vis, "kind", None)
    if kind == "vertex":
        return _Part(v, f, name, colors=np.asarray(vis.vertex_colors, np.uint8)[:, :4].copy())
    if kind == "face":
        # Face colours -> vertex colours without averaging: give each face its own corners;
        # the later merge re-joins corners that share position and colour.
        fc = np.asarray(vis.face_colors, np.uint8)[:, :4]
        return _Part(v[f.ravel()], np.arange(3 * len(f)).reshape(-1, 3), name,
                     colors=np.repeat(fc, 3, axis=0))
    return _Part(v, f, name, colors=np.tile(DEFAULT_RGBA, (len(v), 1)))


class _SandboxResolver(trimesh.resolvers.FilePathResolver):
    """Resolves a mesh's assets relative to its file, allowing ``../`` inside ``sandbox``.

    trimesh 5 refuses any asset outside the mesh's own folder, but ShapeNetCore v2 keeps
    textures in ``<id>/images/`` next to ``<id>/models/`` (``map_Kd ../images/...``).
    """

    def __init__(self, source: str | Path, sandbox: str | Path):
        super().__init__(str(source), allow_anywhere=True)
        self.sandbox = Path(sandbox).resolve()

    def absolute(self, name: str) -> Path:
        path = super().absolute(name)
        if not path.is_relative_to(self.sandbox):
            raise ValueError(f"asset {name!r} lies outside the mesh folder {self.sandbox}")
        return path

    def namespaced(self, namespace: str) -> "_SandboxResolver":
        return _SandboxResolver(Path(self.parent) / namespace, self.sandbox)


_TEXT_FORMATS = (".obj", ".off", ".gltf")
_TEXTURE_LINE = re.compile(rb"^[ \t]*(?:map_\w+|bump|disp|decal|refl)[ \t]+(.+?)[ \t]*\r?$", re.M | re.I)
_MTLLIB_LINE = re.compile(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t]*\r?$", re.M)


def referenced_files(path: str | Path, data: bytes | None = None) -> tuple[list[Path], list[str]]:
    """Files a mesh file pulls in: OBJ ``mtllib`` files and the maps they name, glTF buffer /
    image uris. Returns ``(existing paths, missing names)``; ``data``: the file's bytes."""
    path = Path(path)
    data = path.read_bytes() if data is None else data
    found: list[Path] = []
    missing: list[str] = []

    def add(p: Path, name: str):
        (found.append(p) if p.is_file() else missing.append(name))

    suffix = path.suffix.lower()
    if suffix == ".obj":
        for m in _MTLLIB_LINE.finditer(data):
            name = m.group(1).decode("utf-8", "replace")
            mtl = path.parent / name
            add(mtl, name)
            if mtl.is_file():
                for t in _TEXTURE_LINE.finditer(mtl.read_bytes()):
                    tex = t.group(1).decode("utf-8", "replace").split()[-1]  # options come first
                    add(path.parent / tex, tex)
    elif suffix == ".gltf":
        try:
            doc = json.loads(data)
        except ValueError:
            return found, missing  # the loader reports an unreadable glTF
        for item in [*doc.get("buffers", []), *doc.get("images", [])]:
            uri = item.get("uri", "") if isinstance(item, dict) else ""
            if uri and not uri.startswith("data:"):
                add(path.parent / uri, uri)
    return sorted(set(found)), sorted(set(missing))


def load_parts(path: str | Path, sandbox: str | Path | None = None) -> list[_Part]:
    """The triangle-mesh parts of a file (scene transforms applied), or MeshSkipped.

    sandbox: the folder the file's assets (MTL, textures, buffers) may come from; default the
    file's grandparent (ShapeNet's ``models/../images``).
    """
    path = Path(path)
    sandbox = Path(sandbox) if sandbox is not None else path.resolve().parent.parent
    if path.suffix.lower() in _TEXT_FORMATS:
        # trimesh's text parsers skip lines they do not understand, so binary junk in an .obj
        # would pass as an "empty" mesh; call it what it is.
        try:
            with open(path, "rb") as f:
                head = f.read(1 << 16)
        except OSError as e:
            raise MeshSkipped("unreadable", path, str(e)) from None
        bad = head.decode("utf-8", errors="replace").count("\ufffd") + head.count(b"\0")
        if bad > 0.01 * len(head) + 3:
            raise MeshSkipped("unreadable", path, f"binary data in a text format ({bad} bad bytes "
                              f"in the first {len(head)})")
    try:
        loaded = trimesh.load(path, process=False, resolver=_SandboxResolver(path, sandbox))
    except ModuleNotFoundError as e:
        if e.name != "charset_normalizer":
            raise
        # trimesh guesses the encoding of non-UTF-8 text with this optional package.
        raise MeshSkipped("unreadable", path, "text is not UTF-8 (garbage bytes, or another "
                          "encoding: trimesh needs the optional charset_normalizer for that)") from None
    except Exception as e:  # trimesh raises many types for bad bytes; all mean "unreadable"
        raise MeshSkipped("unreadable", path, f"{type(e).__name__}: {e}") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
    elif isinstance(loaded, trimesh.Trimesh):
        meshes = [loaded]
    else:
        raise MeshSkipped("unreadable", path, f"not a triangle mesh ({type(loaded).__name__})")
    parts = []
    for i, m in enumerate(meshes):
        meta = m.metadata or {}
        name = str(meta.get("node") or meta.get("name") or f"part{i}")
        parts.append(_part_from_trimesh(m, name))
    return parts


def _untile(image: Image.Image, uv: np.ndarray) -> tuple[Image.Image, np.ndarray]:
    """Bring repeating UVs into [0, 1] by tiling the image, so an atlas keeps the repeat.

    trimesh's packer wraps each vertex's UV modulo 1, which tears faces that cross a tile
    border; tiling the image first keeps them intact. Above a few tiles we leave the wrap.
    """
    lo = np.floor(uv.min(0) + 1e-6)
    tiles = np.maximum(np.ceil(uv.max(0) - 1e-6) - lo, 1).astype(int)
    shifted = uv - lo
    if tiles.prod() == 1:
        return image, shifted
    w, h = image.size
    if tiles.prod() > _MAX_TILES or tiles.prod() * w * h > _MAX_TILED_PIXELS:
        return image, uv
    tiled = np.tile(np.asarray(image), (tiles[1], tiles[0], 1))
    return Image.fromarray(tiled, image.mode), shifted / tiles


def merge_parts(parts: list[_Part], path: str | Path = "") -> tuple[np.ndarray, np.ndarray, dict]:
    """Concatenate parts into one geometry with one kind of colour.

    Returns ``(vertices (V, 3), faces (F, 3), visual)`` with visual either
    ``{"uv": (V, 2), "image": PIL RGBA}`` or ``{"colors": (V, 4) uint8}``, plus
    ``visual["part_of_face"]`` (F,) int, the part index of each face.
    """
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts])
    vertices = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    part_of_face = np.concatenate([np.full(len(p.faces), i) for i, p in enumerate(parts)])
    textured = [p for p in parts if p.image is not None]
    uniform = all(p.image is not None or (p.colors == p.colors[:1]).all() for p in parts
                  if len(p.vertices))
    if textured and not uniform:
        # Textures and per-vertex colours in one file: one material cannot hold both, so
        # sample the textures at the vertices (lossy; rare in practice).
        log.warning("%s mixes textured and vertex-coloured parts; textures become vertex colours", path)
        for p in textured:
            tv = TextureVisuals(uv=p.uv, image=p.image)
            p.colors = np.asarray(tv.to_color().vertex_colors, np.uint8)[:, :4]
            p.image = p.uv = None
        textured = []
    if not textured:
        return vertices, faces, {"colors": np.concatenate([p.colors for p in parts]),
                                 "part_of_face": part_of_face}
    if len(parts) == 1:  # one texture: keep it and its UVs as they are (repeat wrap intact)
        return vertices, faces, {"uv": parts[0].uv, "image": parts[0].image,
                                 "part_of_face": part_of_face}
    materials, uvs = [], []
    for p in parts:
        if p.image is not None:
            image, uv = _untile(p.image, p.uv)
        else:  # a flat-coloured part joins the atlas as a one-pixel image
            image = Image.fromarray(p.colors[:1].reshape(1, 1, 4), "RGBA")
            uv = np.full((len(p.vertices), 2), 0.5)
        materials.append(SimpleMaterial(image=image))
        uvs.append(uv)
    mat, uv = trimesh.visual.material.pack(materials, uvs)
    return vertices, faces, {"uv": np.asarray(uv, np.float64), "image": mat.image.convert("RGBA"),
                             "part_of_face": part_of_face}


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
        raise MeshSkipped("degenerate", path, "no face with non-zero area")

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


# --------------------------------------------------------------------------- mug handles


def find_handle_faces(vertices: np.ndarray, faces: np.ndarray, topo_faces: np.ndarray | None,
                      rng: np.random.Generator, n_samples: int = 20000, n_bins: int = 16,
                      n_sectors: int = 36, margin: float = 0.04,
                      min_cluster_area: float = 0.002) -> np.ndarray:
    """Faces of a mug's handle, found as the part outside the body's rotational hull.

    vertices: (V, 3) in the NOCS frame (+y = the body's axis direction); faces, topo_faces:
    (F, 3), the latter with coincident vertices merged (connectivity). Returns (F,) bool.

    No library fits a "rotational hull", so this is hand-written: the surface is sampled by
    area; the body axis (vertical, through an unknown (x0, z0)) and a radius per height bin
    come from a circle fit shared across bins to the outermost sample of every angular
    sector, trimming sectors far from their bin's median radius (the handle's few sectors);
    the body radius per bin is the median over sectors of the outermost radius, robust to a
    handle covering less than half the circle. Faces whose centroid lies more than
    ``margin`` (relative) outside that radius are handle candidates. A connected component
    that is mostly outside (a separate handle shell) is taken whole, including the part
    buried in the body wall; otherwise only its outside faces; clusters smaller than
    ``min_cluster_area`` of the total area are dropped as noise.
    """
    F = len(faces)
    none = np.zeros(F, bool)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if F < 4 or total <= 0:
        return none
    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False),
                                           n_samples, seed=rng)
    y0, y1 = vertices[:, 1].min(), vertices[:, 1].max()
    edges = np.linspace(y0, y1, n_bins + 1)
    b = np.clip(np.searchsorted(edges, pts[:, 1], side="right") - 1, 0, n_bins - 1)
    xz = pts[:, [0, 2]]

    def outermost(centre):
        d = xz - centre
        r = np.hypot(d[:, 0], d[:, 1])
        s = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * n_sectors).astype(int) % n_sectors
        cell = b * n_sectors + s
        order = np.lexsort((r, cell))
        last = np.r_[cell[order][1:] != cell[order][:-1], True]
        idx = order[last]  # the outermost sample of every occupied (bin, sector) cell
        radius_of_bin = np.full(n_bins, np.nan)
        for k in range(n_bins):
            rk = r[idx][b[idx] == k]
            if len(rk) >= n_sectors // 3:
                radius_of_bin[k] = np.median(rk)
        return idx, r[idx], radius_of_bin

    centre = np.median(xz, axis=0)
    for _ in range(4):
        idx, r_cell, r_bin = outermost(centre)
        ok = np.isfinite(r_bin[b[idx]]) & (np.abs(r_cell - r_bin[b[idx]]) <= 0.1 * r_bin[b[idx]])
        if ok.sum() < 8:
            return none
        p, bins = xz[idx[ok]], b[idx[ok]]
        used_bins, col = np.unique(bins, return_inverse=True)
        # x^2 + z^2 = 2 x0 x + 2 z0 z + c_bin: linear in (x0, z0, c_bin) -- a Kasa circle fit
        # with one centre shared by all heights.
        A = np.zeros((len(p), 2 + len(used_bins)))
        A[:, 0:2] = 2 * p
        A[np.arange(len(p)), 2 + col] = 1.0
        sol, *_ = np.linalg.lstsq(A, (p**2).sum(1), rcond=None)
        moved = np.linalg.norm(sol[:2] - centre)
        centre = sol[:2]
        if moved < 1e-6:
            break
    idx, r_cell, r_bin = outermost(centre)
    valid = np.isfinite(r_bin)
    if not valid.any():
        return none
    near = np.abs(r_cell - r_bin[b[idx]]) <= ROUND_TOLERANCE * r_bin[b[idx]]
    if np.nanmean(np.where(np.isfinite(r_bin[b[idx]]), near, np.nan)) < ROUND_FRACTION:
        log.debug("body is not a solid of revolution (%.0f%% of sectors on the fitted circle)",
                  100 * near.mean())
        return none
    mids = (edges[:-1] + edges[1:]) / 2
    g = tri.mean(1)
    body_r = np.interp(g[:, 1], mids[valid], r_bin[valid])
    outside = np.hypot(g[:, 0] - centre[0], g[:, 2] - centre[1]) > body_r * (1 + margin)
    if not outside.any():
        return none

    topo = faces if topo_faces is None else topo_faces
    adj = trimesh.graph.face_adjacency(faces=topo)
    comp = np.full(F, -1)
    for i, c in enumerate(trimesh.graph.connected_components(adj, nodes=np.arange(F))):
        comp[c] = i
    out_area = np.bincount(comp, weights=area * outside)
    comp_area = np.bincount(comp, weights=area)
    handle = outside | (out_area / np.maximum(comp_area, 1e-30) >= 0.5)[comp]
    # Drop small clusters (stray faces of an imperfect body) by connected area.
    sub = adj[handle[adj[:, 0]] & handle[adj[:, 1]]]
    for c in trimesh.graph.connected_components(sub, nodes=np.nonzero(handle)[0]):
        if area[c].sum() < min_cluster_area * total:
            handle[c] = False
    return handle


# --------------------------------------------------------------------------- pipeline


def prepare_mesh(path: str | Path, up: str = "+y", front: str = "-z", max_faces: int = 200_000,
                 detect_handle: bool = False, rng: np.random.Generator | None = None,
                 sandbox: str | Path | None = None) -> dict:
    """Load, check, orient, clean and normalise one mesh file; the array form of the result.

    Raises :class:`MeshSkipped` for unusable files. ``detect_handle`` (mugs) adds
    ``handle_faces``; ``rng`` seeds the surface sampling of the handle fit; ``sandbox`` as in
    :func:`load_parts`. A texture the file names but that is missing is logged (the material's
    flat colour is used instead).
    """
    path = Path(path)
    if path.suffix.lower() in (".obj", ".gltf") and path.is_file():
        missing = referenced_files(path)[1]
        if missing:
            log.warning("mesh %s references missing files %s; using flat material colours", path, missing)
    parts = [p for p in load_parts(path, sandbox) if len(p.faces)]
    n_faces = sum(len(p.faces) for p in parts)
    if n_faces == 0 or sum(len(p.vertices) for p in parts) == 0:
        raise MeshSkipped("empty", path, "no triangles")
    if n_faces > max_faces:
        raise MeshSkipped("too_many_faces", path, f"{n_faces} faces > max_faces={max_faces}")
    for p in parts:
        if len(p.faces) and (p.faces.min() < 0 or p.faces.max() >= len(p.vertices)):
            raise MeshSkipped("unreadable", path, f"part {p.name!r} indexes missing vertices")
        used = np.unique(p.faces)
        if not np.isfinite(p.vertices[used]).all():
            raise MeshSkipped("non_finite", path, f"part {p.name!r} has NaN / inf vertices")
        if p.uv is not None and not np.isfinite(p.uv[used]).all():
            raise MeshSkipped("non_finite", path, f"part {p.name!r} has NaN / inf UVs")
    try:
        vertices, faces, visual = merge_parts(parts, path)
    except Exception as e:  # broken or unreadable texture images surface here
        raise MeshSkipped("unreadable", path, f"textures: {type(e).__name__}: {e}") from None

    textured = "uv" in visual
    attrs = visual["uv"] if textured else visual["colors"]
    used = np.unique(faces)  # unreferenced vertices must not widen the box
    remap = np.zeros(len(vertices), np.int64)
    remap[used] = np.arange(len(used))
    vertices, faces, attrs = vertices[used] @ canonical_rotation(up, front).T, remap[faces], attrs[used]
    with np.errstate(over="ignore", invalid="ignore"):
        vertices, diag = _normalise(vertices)
    if not np.isfinite(diag):
        raise MeshSkipped("non_finite", path, "coordinates overflow")
    if diag <= 1e-12:
        raise MeshSkipped("degenerate", path, "all vertices coincide")
    handle_label = np.array([("handle" in p.name.lower()) for p in parts])[visual["part_of_face"]]
    vertices, faces, attrs, topo, keep = clean_geometry(vertices, faces, attrs, path)
    handle_label = handle_label[keep]
    vertices, diag = _normalise(vertices)
    if diag <= 1e-12:
        raise MeshSkipped("degenerate", path, "no extent left after cleaning")

    arrays = {"vertices": vertices, "faces": faces, "double_sided": np.bool_(not is_watertight(topo))}
    if textured:
        arrays["uv"] = attrs
        buf = io.BytesIO()
        visual["image"].save(buf, format="PNG")
        arrays["texture_png"] = np.frombuffer(buf.getvalue(), np.uint8)
    else:
        arrays["vertex_colors"] = attrs.astype(np.uint8)
    info = {"source_faces": int(n_faces), "parts": len(parts)}
    if detect_handle:
        if handle_label.any():
            arrays["handle_faces"], info["handle_source"] = handle_label, "label"
        else:
            rng = rng if rng is not None else np.random.default_rng(0)
            arrays["handle_faces"] = find_handle_faces(vertices, faces, topo, rng)
            info["handle_source"] = "geometry"
            if not arrays["handle_faces"].any():
                log.warning("mug mesh %s: no handle found (no part outside a round body); its handle "
                            "will count as hidden in every frame", path)
    arrays["info_json"] = np.frombuffer(json.dumps(info, sort_keys=True).encode(), np.uint8)
    return arrays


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
