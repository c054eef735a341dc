"""Reading one mesh file into coloured parts and merging them (steps 1 and 3 of
:mod:`datagen.assets.mesh_clean`): trimesh loading with a sandboxed asset resolver, the files a
mesh pulls in (MTL, textures, glTF buffers), one colour kind per mesh (UV + base-colour image
or per-vertex RGBA), texture atlases for several textured parts."""
from __future__ import annotations

import json
import logging
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from trimesh.visual.material import PBRMaterial, SimpleMaterial
from trimesh.visual.texture import TextureVisuals

from nocsforge_core.skips import Skipped

log = logging.getLogger(__name__)

DEFAULT_RGBA = np.array([180, 180, 180, 255], dtype=np.uint8)  # meshes with no colour at all
_MAX_TILES = 16  # untile repeating UVs up to this many copies of a texture before packing
_MAX_TILED_PIXELS = 4096 * 4096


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


# MTL map options and how many arguments each takes (min, max); the file name is whatever follows
# them, spaces included (the MTL spec's ``map_Kd [options] filename``).
_MAP_OPTIONS = {"-blendu": (1, 1), "-blendv": (1, 1), "-cc": (1, 1), "-clamp": (1, 1), "-imfchan": (1, 1),
                "-type": (1, 1), "-texres": (1, 1), "-bm": (1, 1), "-boost": (1, 1), "-mm": (1, 2),
                "-o": (1, 3), "-s": (1, 3), "-t": (1, 3)}
_TOKEN = re.compile(r"(\S+)\s*")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def map_file_name(spec: str) -> str:
    """The file a texture statement names: ``spec`` is the text after ``map_Kd`` (or ``bump``,
    ...), options first (``-o 0.5 0.5 -clamp on my texture.png`` names ``my texture.png``)."""
    rest = spec.strip()
    while True:
        m = _TOKEN.match(rest)
        if m is None or m.group(1).lower() not in _MAP_OPTIONS or m.end() >= len(rest):
            return rest
        least, most = _MAP_OPTIONS[m.group(1).lower()]
        rest = rest[m.end():]
        for i in range(most):
            t = _TOKEN.match(rest)
            # optional numeric arguments end at the first non-number; a name must remain
            if t is None or t.end() >= len(rest) or (i >= least and not _is_number(t.group(1))):
                break
            rest = rest[t.end():]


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
                    tex = map_file_name(t.group(1).decode("utf-8", "replace"))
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


def refused_texture(path: str | Path, sandbox: str | Path | None = None) -> str | None:
    """Why a texture ``path`` names is refused (None: none is): a file outside ``sandbox`` (the
    loader's resolver refuses it) or an image over PIL's decompression-bomb limit (``2 x
    Image.MAX_IMAGE_PIXELS``; PIL refuses to decode it). trimesh drops such a texture without a
    word and renders flat colours; this names it so the mesh is skipped, counted, instead."""
    path = Path(path)
    sandbox = (Path(sandbox) if sandbox is not None else path.resolve().parent.parent).resolve()
    limit = 2 * (Image.MAX_IMAGE_PIXELS or 0)
    for dep in referenced_files(path)[0]:
        if dep.suffix.lower() in (".mtl", ".bin"):
            continue
        if not dep.resolve().is_relative_to(sandbox):
            return f"texture {dep} lies outside the mesh folder {sandbox}"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                with Image.open(dep) as image:  # reads the header only
                    w, h = image.size
        except Image.DecompressionBombError as err:
            return f"texture {dep}: {err}"
        except Exception:  # noqa: BLE001 - an undecodable texture is load_parts' "unreadable"
            continue
        if limit and w * h > limit:
            return (f"texture {dep} is {w}x{h} = {w * h / 1e6:.0f}M pixels, over PIL's decompression-bomb "
                    f"limit of {limit / 1e6:.0f}M")
    return None


def load_parts(path: str | Path, sandbox: str | Path | None = None) -> list[_Part]:
    """The triangle-mesh parts of a file (scene transforms applied), or a mesh :class:`~nocsforge_core.skips.Skipped`.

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
            raise Skipped.mesh("unreadable", path, str(e)) from None
        bad = head.decode("utf-8", errors="replace").count("\ufffd") + head.count(b"\0")
        if bad > 0.01 * len(head) + 3:
            raise Skipped.mesh("unreadable", path, f"binary data in a text format ({bad} bad bytes "
                              f"in the first {len(head)})")
    try:
        loaded = trimesh.load(path, process=False, resolver=_SandboxResolver(path, sandbox))
    except ModuleNotFoundError as e:
        if e.name != "charset_normalizer":
            raise
        # trimesh guesses the encoding of non-UTF-8 text with this optional package.
        raise Skipped.mesh("unreadable", path, "text is not UTF-8 (garbage bytes, or another "
                          "encoding: trimesh needs the optional charset_normalizer for that)") from None
    except Exception as e:  # trimesh raises many types for bad bytes; all mean "unreadable"
        raise Skipped.mesh("unreadable", path, f"{type(e).__name__}: {e}") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
    elif isinstance(loaded, trimesh.Trimesh):
        meshes = [loaded]
    else:
        raise Skipped.mesh("unreadable", path, f"not a triangle mesh ({type(loaded).__name__})")
    parts = []
    for i, m in enumerate(meshes):
        meta = m.metadata or {}
        name = str(meta.get("node") or meta.get("name") or f"part{i}")
        try:
            parts.append(_part_from_trimesh(m, name))
        except (OSError, SyntaxError, ValueError, EOFError) as e:  # PIL decodes textures lazily, here
            raise Skipped.mesh("unreadable", path, f"texture {_unreadable_texture(path)}: "
                                                   f"{type(e).__name__}: {e}") from None
    return parts


def _unreadable_texture(path: Path) -> str:
    """The first image file ``path`` names that PIL cannot decode (the mesh file itself when
    none is found: a texture embedded in a binary file)."""
    for dep in referenced_files(path)[0]:
        if dep.suffix.lower() in (".mtl", ".bin"):
            continue
        try:
            with Image.open(dep) as image:
                image.load()
        except Exception:  # any decoder error marks the culprit
            return str(dep)
    return str(path)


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
