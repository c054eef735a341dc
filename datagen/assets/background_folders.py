"""Users' RGB-D recordings as backgrounds: colour, metric depth and intrinsics per frame.

Layouts read (one :class:`BackgroundFolderConfig` each, the ``backgrounds.folders`` entries
of a scene):

- ``real275``: REAL275-like scene folders, ``<root>/scene_*/%04d_color.png`` with
  ``%04d_depth.png`` (Wang et al., CVPR 2019); a ``<root>`` that itself holds
  ``%04d_color.png`` files is read as one scene.
- ``paired``: ``*_color.<ext>`` beside ``*_depth.<ext>`` (same prefix, same folder),
  anywhere under ``<root>``.
- ``rgb_depth_dirs``: ``rgb/`` beside ``depth/`` (anywhere under ``<root>``), frames matched by
  file stem.
- ``bop``: a BOP dataset (``models/models_info.json``, ``<bop_split>/%06d/`` scenes): each image's
  own ``cam_K`` and ``depth_scale`` from ``scene_camera.json``, its annotated objects kept as
  clutter or masked out (``bop_objects``; :mod:`datagen.assets.background_bop`).
- ``auto``: ``bop`` for a BOP dataset root, else ``real275`` if there are ``scene_*`` folders (or
  ``%04d_color.png`` files in the root), else ``rgb_depth_dirs`` if some folder has ``rgb/`` and
  ``depth/``, else ``paired``.

Colour: PNG / JPEG read with OpenCV and turned from BGR to RGB, 8-bit. Depth, stored as:

- uint16 PNG / TIFF: value x ``depth_unit_m`` (REAL275: millimetres, the default 0.001);
- 3-channel 8-bit PNG: the legacy NOCS encoding, value = G * 256 + B (OpenCV's BGR order),
  then x ``depth_unit_m`` (read only: the NOCS loaders accept it, nocsforge never writes it);
- float TIFF or OpenEXR: metres. EXR files are read with the ``OpenEXR`` package (3.x API);
  the depth channel is the first present of ``Z``, ``depth.Z``, ``depth``, ``Y``, ``R``
  (a Z buffer, a depth layer, a luminance or red copy).
Non-finite and negative depths become 0 (no measurement).

Intrinsics: ``intrinsics`` in the config (a path, relative to the folder), else the first of
``intrinsics.yaml``, ``intrinsics.yml``, ``intrinsics.json``, ``camera.yaml``, ``camera.yml``,
``camera.json`` found in the frame's folder, then its parents up to the configured folder,
then that folder's parent. The file holds ``fx, fy, cx, cy`` (OpenCV convention, pixel centres
at integer coordinates) or ``K`` (3 x 3, or 9 numbers row-major), optionally under a top-level
``intrinsics`` or ``camera`` key, optionally with ``width`` / ``height`` (checked against
the frames). A missing or malformed file is an error when the library is built; an
unreadable or inconsistent frame is skipped at load (a background :class:`~nocsforge_core.skips.Skipped`) and counted.

``bg_id`` = ``<folder name>-<frame path relative to the folder, without _color / suffix>``,
sanitised; it depends only on the configured folder name and the relative layout, so it is
the same on every machine. ``content_key(bg_id)`` hashes the colour and depth bytes, K and the
depth unit, for caches (e.g. the support plane) that must notice edited recordings.

The readers of one frame's files (intrinsics, colour, depth) are :mod:`datagen.assets.background_readers`.
"""
from __future__ import annotations

import hashlib
import logging
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from datagen.assets.background_readers import (EXR_DEPTH_CHANNELS, IntrinsicsError, decode_image, header_size, read_depth,
                                               read_intrinsics)
from datagen.assets.background_bop import is_bop_root, load_bop_background, open_bop
from datagen.assets.base import Background
from nocsforge_core.config import StrictModel
from nocsforge_core.files import content_key, file_stamp
from nocsforge_core.skips import Skipped
from datagen.assets.cache import StampedManifest

__all__ = ["BackgroundFolderConfig", "BackgroundLibrary", "BackgroundReport",
           "IntrinsicsError", "INTRINSICS_NAMES", "EXR_DEPTH_CHANNELS", "read_depth", "read_intrinsics",
           "detect_background_layout"]

log = logging.getLogger(__name__)

INTRINSICS_NAMES = ("intrinsics.yaml", "intrinsics.yml", "intrinsics.json",
                    "camera.yaml", "camera.yml", "camera.json")
COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".exr", ".tif", ".tiff")
SPLITS = ("train", "val")
_FRAME = re.compile(r"^(\d+)_color$")


class BackgroundFolderConfig(StrictModel):
    """One entry of the scene YAML's ``backgrounds.folders`` list."""

    path: str
    layout: Literal["real275", "paired", "rgb_depth_dirs", "bop", "auto"] = "auto"
    depth_unit_m: float = Field(0.001, gt=0.0)  # metres per integer depth unit (PNG / TIFF)
    intrinsics: str | None = None  # a YAML / JSON file; default: searched (module docstring)
    split: Literal["train", "val", "both"] = "both"
    # layout bop: which BOP split folder to read, and what becomes of its annotated objects
    # (datagen.assets.background_bop): kept as distractors of known mask, or inpainted away.
    bop_split: str = "test"
    bop_objects: Literal["clutter", "mask_out"] = "clutter"



@dataclass
class BackgroundReport:
    loaded: int = 0
    skipped: Counter = field(default_factory=Counter)
    files: list[tuple[str, str, str]] = field(default_factory=list)
    usable: dict[str, int] = field(default_factory=dict)  # split -> n

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())

    def summary(self) -> str:
        reasons = ", ".join(f"{r}: {n}" for r, n in sorted(self.skipped.items()))
        return f"backgrounds: {self.loaded} loaded, {self.total_skipped} skipped" + (f" ({reasons})" if reasons else "")


@dataclass(frozen=True)
class FrameEntry:
    bg_id: str
    color: Path
    depth: Path
    K: np.ndarray = field(compare=False)
    size: tuple[int, int] | None  # (width, height) declared by the intrinsics file
    intrinsics_file: Path
    folder: int
    bop_frame: int | None = None  # layout bop: the frame's position in its folder's BopIndex


def _sanitise(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "bg"


# --------------------------------------------------------------------------- layouts


def _pairs_real275(root: Path) -> list[tuple[Path, Path]]:
    scenes = sorted(p for p in root.glob("scene_*") if p.is_dir())
    out = []
    for scene in scenes or [root]:
        for c in sorted(scene.glob("*_color.png")):
            if _FRAME.match(c.stem):
                out.append((c, c.with_name(c.stem[: -len("_color")] + "_depth.png")))
    return out


def _pairs_paired(root: Path) -> list[tuple[Path, Path]]:
    out = []
    for c in sorted(root.rglob("*_color.*")):
        if c.suffix.lower() not in COLOR_SUFFIXES:
            continue
        prefix = c.name[: c.name.rindex("_color.")]
        depths = [c.with_name(f"{prefix}_depth{s}") for s in DEPTH_SUFFIXES]
        depths += [d.with_suffix(d.suffix.upper()) for d in depths]
        out.append((c, next((d for d in depths if d.is_file()), depths[0])))
    return out


def _pairs_rgb_depth(root: Path) -> list[tuple[Path, Path]]:
    out = []
    for rgb in sorted(p for p in [root, *root.rglob("*")] if p.is_dir() and p.name == "rgb"):
        ddir = rgb.parent / "depth"
        if not ddir.is_dir():
            continue
        by_stem = {d.stem: d for d in sorted(ddir.iterdir()) if d.suffix.lower() in DEPTH_SUFFIXES}
        for c in sorted(rgb.iterdir()):
            if c.suffix.lower() in COLOR_SUFFIXES:
                out.append((c, by_stem.get(c.stem, ddir / f"{c.stem}.png")))
    return out


def detect_background_layout(root: Path) -> str:
    if is_bop_root(root):
        return "bop"
    if any(p.is_dir() for p in root.glob("scene_*")) or any(_FRAME.match(c.stem) for c in root.glob("*_color.png")):
        return "real275"
    if any(p.is_dir() and (p.parent / "depth").is_dir() for p in [root / "rgb", *root.rglob("rgb")]):
        return "rgb_depth_dirs"
    return "paired"


_PAIRS = {"real275": _pairs_real275, "paired": _pairs_paired, "rgb_depth_dirs": _pairs_rgb_depth}


class BackgroundLibrary:
    """Backgrounds of some RGB-D folders, by split; frames are read when loaded.

    ``ids(split)`` lists the indexed frames (a colour file without its depth partner is left
    out while indexing, counted as "unreadable") minus those a validation found unusable —
    this library's ``validate``, or an earlier one's through ``cache_dir``'s skip manifest
    (records hold while the frame's files keep their size and mtime). A frame that fails
    only at ``load`` stays listed, so the lists never change during a run.
    """

    def __init__(self, folders: list[BackgroundFolderConfig], cache_dir: Path | None = None):
        self.folders = [f if isinstance(f, BackgroundFolderConfig) else BackgroundFolderConfig.model_validate(f)
                        for f in folders]
        self.report = BackgroundReport()
        self._entries: dict[str, FrameEntry] = {}
        self._split_ids: dict[str, list[str]] = {s: [] for s in SPLITS}
        self._index_skips: dict[str, list[Skipped]] = {s: [] for s in SPLITS}
        self._skipped: dict[str, Skipped] = {}
        self._excluded: set[str] = set()
        self._loaded: set[str] = set()
        self._keys: dict[str, str] = {}
        self._manifest = None
        self._bop: dict = {}  # folder position -> its BopIndex (layout bop)
        if cache_dir is not None:
            (Path(cache_dir) / "backgrounds").mkdir(parents=True, exist_ok=True)
            self._manifest = StampedManifest(Path(cache_dir) / "backgrounds" / "skips.json")
        prefixes: set[str] = set()
        for i, cfg in enumerate(self.folders):
            root = Path(cfg.path).expanduser()
            prefix = _sanitise(root.name if root.name not in ("", ".", "..") else root.resolve().name)
            if prefix in prefixes:  # two folders of one name: tell them apart, deterministically
                prefix = f"{prefix}{i}"
            prefixes.add(prefix)
            self._index_folder(i, cfg, root, prefix)
        for ids in self._split_ids.values():
            ids.sort()
        self._apply_manifest()

    def _index_folder(self, index: int, cfg: BackgroundFolderConfig, root: Path, prefix: str) -> None:
        where = f"backgrounds.folders[{index}]"
        if not root.is_dir():
            raise FileNotFoundError(f"{where}.path: background folder {root} does not exist")
        layout = detect_background_layout(root) if cfg.layout == "auto" else cfg.layout
        if layout == "bop":
            self._index_bop(index, cfg, root, prefix, where)
            return
        pairs = _PAIRS[layout](root)
        splits = SPLITS if cfg.split == "both" else (cfg.split,)
        lonely = [c for c, d in pairs if not d.is_file()]
        for c, d in pairs:
            if not d.is_file():
                err = Skipped.background("unreadable", c, f"no depth file {d.name} beside it")
                self.report.skipped[err.reason] += 1
                self.report.files.append((err.path, err.reason, err.detail))
                for s in splits:
                    self._index_skips[s].append(err)
        if lonely:
            log.warning("%d colour frames in %s have no depth partner (e.g. %s); left out",
                        len(lonely), root, lonely[0])
        pairs = [(c, d) for c, d in pairs if d.is_file()]
        if not pairs:
            raise FileNotFoundError(f"{where}: no RGB-D frames in {root} for layout {layout!r} (expected "
                                    "scene_*/%04d_color.png + %04d_depth.png, *_color.* + *_depth.*, "
                                    "or rgb/ + depth/ folders with matching file stems)")
        fixed = None
        if cfg.intrinsics is not None:
            p = Path(cfg.intrinsics).expanduser()
            p = p if p.is_absolute() else root / p
            if not p.is_file():
                raise IntrinsicsError(f"{where}.intrinsics: file {p} does not exist")
            fixed = (p, *read_intrinsics(p))
        found: dict[Path, tuple] = {}
        for color, depth in pairs:
            if fixed is not None:
                intr = fixed
            else:
                d = color.parent
                if d not in found:
                    found[d] = self._find_intrinsics(d, root, where)
                intr = found[d]
            rel = color.relative_to(root).with_suffix("").as_posix()
            rel = re.sub(r"_color$", "", rel)
            if layout == "rgb_depth_dirs":
                rel = re.sub(r"(^|/)rgb/", r"\1", rel)
            bg_id = f"{prefix}-{_sanitise(rel.replace('/', '-'))}"
            if bg_id in self._entries:
                bg_id = f"{bg_id}-{hashlib.sha1(color.relative_to(root).as_posix().encode()).hexdigest()[:8]}"
            self._entries[bg_id] = FrameEntry(bg_id, color, depth, intr[1], intr[2], intr[0], index)
            for s in splits:
                self._split_ids[s].append(bg_id)

    def _index_bop(self, index: int, cfg: BackgroundFolderConfig, root: Path, prefix: str, where: str) -> None:
        bop = open_bop(root, cfg.bop_split, where)
        if not len(bop):
            raise FileNotFoundError(f"{where}: no RGB-D frames in {root / cfg.bop_split} (BOP layout: "
                                    f"%06d/ scenes with rgb/ or gray/ and depth/)")
        self._bop[index] = bop
        splits = SPLITS if cfg.split == "both" else (cfg.split,)
        for i, f in enumerate(bop.frames):
            bg_id = f"{prefix}-{_sanitise(f.frame_id.replace('/', '-'))}"
            K = bop._camera(f.scene_dir)[f.im_id][0]
            self._entries[bg_id] = FrameEntry(bg_id, f.image, f.depth, K, None, f.scene_dir / "scene_camera.json",
                                              index, i)
            for s in splits:
                self._split_ids[s].append(bg_id)

    @staticmethod
    def _find_intrinsics(d: Path, root: Path, where: str) -> tuple:
        dirs = []
        cur = d
        while True:
            dirs.append(cur)
            if cur == root or root not in cur.parents:
                break
            cur = cur.parent
        dirs.append(root.parent)
        for folder in dirs:
            for name in INTRINSICS_NAMES:
                if (folder / name).is_file():
                    return (folder / name, *read_intrinsics(folder / name))
        raise IntrinsicsError(f"{where}: no intrinsics for frames in {d}: looked for {list(INTRINSICS_NAMES)} "
                              f"in {[str(x) for x in dict.fromkeys(dirs)]}; add one (fx, fy, cx, cy or K) "
                              f"or set 'intrinsics' in the folder's config")

    def _stamp(self, e: FrameEntry) -> list[int]:
        return file_stamp(e.color, e.depth)

    def _apply_manifest(self) -> None:
        if self._manifest is None:
            return
        records = self._manifest.read()
        for e in self._entries.values():
            rec = StampedManifest.valid(records, str(e.color), self._stamp(e))
            if rec is not None:
                err = Skipped.background(rec["reason"], rec.get("path", e.color), rec.get("detail", ""))
                self._skipped[e.bg_id] = err
                self._excluded.add(e.bg_id)
                self._count(self.report, err)

    @staticmethod
    def _count(report: BackgroundReport, err: Skipped) -> None:
        report.skipped[err.reason] += 1
        report.files.append((err.path, err.reason, err.detail))

    # -- queries ----------------------------------------------------------------------------
    def ids(self, split: str) -> list[str]:
        """Sorted background ids of a split ('train' or 'val'); see the class docstring."""
        if split not in SPLITS:
            raise KeyError(f"unknown split {split!r}; expected one of {SPLITS}")
        return [b for b in self._split_ids[split] if b not in self._excluded]

    def entry(self, bg_id: str) -> FrameEntry:
        try:
            return self._entries[bg_id]
        except KeyError:
            raise KeyError(f"unknown background id {bg_id!r} (not in any of the {len(self.folders)} "
                           f"background folders)") from None

    def content_key(self, bg_id: str) -> str:
        """sha256 of the frame's colour and depth bytes, K and depth unit (for caches)."""
        if bg_id not in self._keys:
            e = self.entry(bg_id)
            if e.bop_frame is not None:  # what it reads depends on its masks and the bop_objects mode
                self._keys[bg_id] = self.load(bg_id).info["content_key"]
                return self._keys[bg_id]
            try:
                c, d = e.color.read_bytes(), e.depth.read_bytes()
            except OSError as err:
                raise Skipped.background("unreadable", e.color, str(err)) from None
            self._keys[bg_id] = content_key(c, d, e.K.tolist(), self.folders[e.folder].depth_unit_m)
        return self._keys[bg_id]

    def load(self, bg_id: str) -> Background:
        """The frame: rgb (H, W, 3) uint8 RGB, depth (H, W) float32 metres, K (3, 3).

        Raises a background :class:`~nocsforge_core.skips.Skipped` (logged once, counted in ``report``)."""
        e = self.entry(bg_id)
        if bg_id in self._skipped:
            raise self._skipped[bg_id]
        try:
            bg = self._read(e)
        except Skipped as err:
            log.warning("skipping background %s: %s%s", err.path, err.reason, f" ({err.detail})" if err.detail else "")
            self._skipped[bg_id] = err
            self._count(self.report, err)
            raise
        if bg_id not in self._loaded:
            self._loaded.add(bg_id)
            self.report.loaded += 1
        return bg

    def _read(self, e: FrameEntry) -> Background:
        if e.bop_frame is not None:
            bg = load_bop_background(self._bop[e.folder], e.bop_frame, e.bg_id, self.folders[e.folder].bop_objects,
                                     e.bg_id.split("-", 1)[0])
            self._keys[e.bg_id] = bg.info["content_key"]
            return bg
        unit = self.folders[e.folder].depth_unit_m
        try:
            cdata, ddata = e.color.read_bytes(), e.depth.read_bytes()
        except OSError as err:
            raise Skipped.background("unreadable", e.color, str(err)) from None
        sizes = header_size(cdata, e.color), (header_size(ddata, e.depth) if e.depth.suffix.lower() != ".exr" else None)
        if None not in sizes and sizes[0] != sizes[1]:  # before decoding either
            raise Skipped.background("size_mismatch", e.depth, f"depth is {sizes[1][0]}x{sizes[1][1]}, "
                                    f"colour {e.color.name} is {sizes[0][0]}x{sizes[0][1]}")
        bgr = decode_image(cdata, cv2.IMREAD_COLOR, e.color)
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        depth = read_depth(e.depth, unit, None if e.depth.suffix.lower() == ".exr" else ddata)
        h, w = rgb.shape[:2]
        if depth.shape != (h, w):
            raise Skipped.background("size_mismatch", e.depth, f"depth is {depth.shape[1]}x{depth.shape[0]}, "
                                    f"colour {e.color.name} is {w}x{h}")
        if e.size is not None and e.size != (w, h):
            raise Skipped.background("size_mismatch", e.color, f"frame is {w}x{h}, intrinsics file "
                                    f"{e.intrinsics_file} says {e.size[0]}x{e.size[1]}")
        if not (0 <= e.K[0, 2] <= w and 0 <= e.K[1, 2] <= h):
            raise Skipped.background("size_mismatch", e.color, f"principal point ({e.K[0, 2]}, {e.K[1, 2]}) of "
                                    f"{e.intrinsics_file} lies outside the {w}x{h} frame")
        if not (depth > 0).any():
            raise Skipped.background("no_valid_depth", e.depth, "every pixel is 0 / invalid")
        key = content_key(cdata, ddata, e.K.tolist(), unit)
        self._keys[e.bg_id] = key
        return Background(bg_id=e.bg_id, rgb=rgb, depth=depth, K=e.K.copy(), source=str(e.color),
                          info={"depth_file": str(e.depth), "intrinsics_file": str(e.intrinsics_file),
                                "depth_unit_m": unit, "content_key": key})

    def validate(self, splits: list[str] = SPLITS) -> BackgroundReport:
        """Read every frame of ``splits``; counts by reason (frames left out while indexing
        included). Unusable frames leave ``ids`` (and, with a cache, later libraries' ids).
        A split with no usable frame is a ValueError naming it and the folders."""
        for s in splits:
            if s not in SPLITS:
                raise KeyError(f"unknown split {s!r}; expected one of {SPLITS}")
        report = BackgroundReport()
        seen: set[str] = set()
        seen_index: set[str] = set()
        changes: dict[str, dict | None] = {}
        for s in splits:
            for err in self._index_skips[s]:
                if err.path not in seen_index:
                    seen_index.add(err.path)
                    self._count(report, err)
            ok = 0
            for bg_id in self._split_ids[s]:
                e = self._entries[bg_id]
                try:
                    self.load(bg_id)
                    ok += 1
                    if bg_id not in seen:
                        report.loaded += 1
                    changes[str(e.color)] = None
                except Skipped as err:
                    if bg_id not in seen:
                        self._count(report, err)
                    self._excluded.add(bg_id)
                    changes[str(e.color)] = {"reason": err.reason, "detail": err.detail, "path": err.path,
                                             "stamp": self._stamp(e)}
                seen.add(bg_id)
            report.usable[s] = ok
        if self._manifest is not None:
            self._manifest.update(changes)
        log.info("%s", report.summary())
        empty = [s for s in splits if report.usable[s] == 0]
        if empty:
            raise ValueError(f"no usable background for split(s) {empty} in background folders "
                             f"{[f.path for f in self.folders]} ({report.summary()})")
        return report
