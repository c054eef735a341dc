"""One interface over every asset source, used by sampling and the worker.

An :class:`AssetLibrary` answers: which model ids a category has in a split, the
:class:`~datagen.assets.base.ObjectModel` of an id, which backgrounds a split has, a
background, its intrinsics and its detected support plane. Everything is loaded lazily and
cached per process (one library per worker), so assets are loaded once per worker.
"""
from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from functools import lru_cache

import numpy as np

from datagen.assets.base import Background, ObjectModel
from datagen.assets.cache import content_key
from nocsforge.categories import CAMERA_K, CATEGORY_NAMES, DISTRACTOR_NAME, REAL_K
from datagen.config import SceneConfig
from datagen.sample import FrameSkipped


def scene_intrinsics(cfg: SceneConfig) -> np.ndarray:
    """The 3x3 K the scene asks for (OpenCV convention)."""
    k = cfg.camera.intrinsics
    if k == "camera":
        return CAMERA_K.copy()
    if k == "real":
        return REAL_K.copy()
    return np.array([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])


@lru_cache(maxsize=1)
def _source_digest() -> str:
    """Digest of the code that makes built-in backgrounds and detects planes: part of every
    disk-cache key, so a code change never serves stale entries."""
    from pathlib import Path

    here = Path(__file__).resolve().parent
    files = [here / "procedural_backgrounds.py", here.parent / "plane.py", here.parent.parent / "augment" / "depth.py"]
    return content_key(*[f.read_bytes() for f in files if f.is_file()])


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(f"not JSON-able: {type(v).__name__}")


def _stable_seed(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


class _LRU:
    def __init__(self, size: int):
        self.size, self.data = size, OrderedDict()

    def get(self, key, make):
        if key in self.data:
            self.data.move_to_end(key)
            return self.data[key]
        value = make()
        self.data[key] = value
        if len(self.data) > self.size:
            self.data.popitem(last=False)
        return value


class AssetLibrary:
    """Assets of one scene config. ``splits`` are 'train' and 'val'."""

    def __init__(self, cfg: SceneConfig, cache_dir=None):
        self.cfg = cfg
        self.cache_dir = cache_dir
        self.K = scene_intrinsics(cfg)
        self._models = _LRU(512)
        self._backgrounds = _LRU(128)  # the whole built-in pool (80 x 2 MB) stays in memory
        self._planes: dict[str, object] = {}
        self.shape_pipeline = None
        if cfg.shape_augment:
            from augment.pipeline import build_pipeline

            self.shape_pipeline = build_pipeline(cfg.shape_augment, where="shape_augment")
        self._plane_errors: dict[str, str] = {}
        self._disk_caches: dict[str, object] = {}
        if cfg.objects.source == "builtin":
            from datagen.assets import procedural_meshes as pm
            self._pm = pm
            self._mesh_lib = None
        else:
            from datagen.assets.mesh_folders import MeshLibrary
            self._mesh_lib = MeshLibrary(list(cfg.objects.folders), cache_dir=cache_dir)
        if cfg.backgrounds.source == "builtin":
            from datagen.assets import procedural_backgrounds as pb
            self._pb = pb
            self._bg_lib = None
        else:
            from datagen.assets.background_folders import BackgroundLibrary
            self._bg_lib = BackgroundLibrary(list(cfg.backgrounds.folders), cache_dir=cache_dir)

    # -- objects ---------------------------------------------------------------------------
    @lru_cache(maxsize=None)
    def model_ids(self, category: str, split: str) -> tuple[str, ...]:
        if self._mesh_lib is None:
            return tuple(self._pm.builtin_model_ids(category, split))
        return tuple(self._mesh_lib.model_ids(category, split))

    def model(self, model_id: str) -> ObjectModel:
        """The model of an id; ``<id>~<seed>`` is ``<id>`` deformed by the scene's
        ``shape_augment`` pipeline with that seed (a new instance)."""
        def make():
            if AUG_SEP in model_id:
                return self._deformed(model_id)
            if self._mesh_lib is None:
                category, split, index = _parse_builtin_id(model_id)
                return self._pm.builtin_model(category, split, index)
            from datagen.assets.mesh_clean import MeshSkipped

            try:
                return self._mesh_lib.load(model_id)
            except MeshSkipped as err:
                raise FrameSkipped(f"mesh_{err.reason}", f"{err.path}: {err.detail}") from None
        return self._models.get(model_id, make)

    def validate(self, categories: list[str], log=print) -> None:
        """Check every folder asset once before rendering (skips counted and reported;
        a category without usable meshes is an error). Built-in assets need no check."""
        if self._mesh_lib is not None:
            report = self._mesh_lib.validate(list(categories) + [DISTRACTOR_NAME] if self.cfg.objects.distractors[1] > 0
                                             else list(categories))
            log(report.summary())
        if self._bg_lib is not None:
            log(self._bg_lib.validate().summary())
        self.model_ids.cache_clear()
        self.background_ids.cache_clear()

    def augmented_id(self, model_id: str, rng: np.random.Generator) -> str:
        """A new deformed-instance id for ``model_id`` (or the id itself without shape_augment)."""
        if self.shape_pipeline is None:
            return model_id
        return f"{model_id}{AUG_SEP}{int(rng.integers(0, 2**31)):010d}"

    def _deformed(self, model_id: str) -> ObjectModel:
        base_id, seed = model_id.split(AUG_SEP)
        base = self.model(base_id)
        v, info = self.shape_pipeline.deform_mesh(base.mesh.vertices, base.cls_id, np.random.default_rng(int(seed)))
        mesh = base.mesh.copy()  # deform_mesh returns NOCS-normalised vertices (tight box, unit diagonal)
        mesh.vertices = v
        return ObjectModel(model_id=model_id, category=base.category, cls_id=base.cls_id, synset=base.synset,
                           mesh=mesh, handle_faces=base.handle_faces, source=f"{base.source} deformed {info['steps']}")

    # -- backgrounds -----------------------------------------------------------------------
    @lru_cache(maxsize=None)
    def background_ids(self, split: str) -> tuple[str, ...]:
        if self._bg_lib is None:
            return tuple(f"nf-bg-{split}-{i:04d}" for i in range(self._pb.POOL_SIZES[split]))
        return tuple(self._bg_lib.ids(split))

    def _builtin_background(self, bg_id: str) -> Background:
        """A built-in background, from the disk cache when there is one. The key holds the
        generator's source code, so editing the generator invalidates the cache."""
        split, index = _parse_builtin_bg(bg_id)
        w, h = self.cfg.camera.width, self.cfg.camera.height
        cache = self._disk("backgrounds")
        key = None
        if cache is not None:
            key = content_key(_source_digest(), bg_id, w, h, self.K.tolist())
            hit = cache.load_npz(key)
            if hit is not None:
                info = json.loads(bytes(hit["info"]).decode())
                return Background(bg_id, hit["rgb"], hit["depth"], hit["K"], f"builtin:{bg_id}", info)
        bg = self._pb.builtin_background(split, index, width=w, height=h, K=self.K)
        if cache is not None:
            # Only the JSON-able facts travel (the tests' clean depth stays out of the cache).
            info = {k: v for k, v in bg.info.items() if k in ("light", "plane", "camera")}
            cache.save_npz(key, {"rgb": bg.rgb, "depth": bg.depth, "K": np.asarray(bg.K),
                                 "info": np.frombuffer(json.dumps(info, default=_jsonable).encode(), np.uint8)})
            bg = Background(bg.bg_id, bg.rgb, bg.depth, bg.K, bg.source, info)
        return bg

    def _disk(self, namespace: str):
        if self.cache_dir is None:
            return None
        from datagen.assets.cache import DiskCache

        if namespace not in self._disk_caches:
            self._disk_caches[namespace] = DiskCache(self.cache_dir, namespace)
        return self._disk_caches[namespace]

    def background(self, bg_id: str) -> Background:
        def make():
            if self._bg_lib is None:
                return self._builtin_background(bg_id)
            from datagen.assets.background_folders import BackgroundSkipped

            try:
                return self._bg_lib.load(bg_id)
            except BackgroundSkipped as err:
                raise FrameSkipped(f"background_{err.reason}", f"{err.path}: {err.detail}") from None
        bg = self._backgrounds.get(bg_id, make)
        w, h = bg.size
        if (w, h) != (self.cfg.camera.width, self.cfg.camera.height):
            raise FrameSkipped("background_size", f"{bg_id} is {w}x{h}, the scene renders "
                               f"{self.cfg.camera.width}x{self.cfg.camera.height}")
        return bg

    def intrinsics(self, bg_id: str) -> np.ndarray:
        return np.asarray(self.background(bg_id).K, dtype=np.float64)

    def background_info(self, bg_id: str) -> dict:
        bg = self.background(bg_id)
        if "brightness" not in bg.info:  # mean brightness (0..1), for matching the lights
            bg.info["brightness"] = float(bg.rgb.mean() / 255.0)
        return bg.info

    def plane(self, bg_id: str):
        """The detected support plane of a background (cached); FrameSkipped('no_plane')."""
        if bg_id in self._planes:
            return self._planes[bg_id]
        if bg_id in self._plane_errors:
            raise FrameSkipped("no_plane", self._plane_errors[bg_id])
        from datagen.plane import NoSupportPlaneError, SupportPlane, detect_support_plane
        bg = self.background(bg_id)
        pc = self.cfg.placement
        params = {"inlier_threshold_m": pc.plane_inlier_threshold_m, "max_angle_deg": pc.max_plane_angle_deg}
        cache = self._disk("planes")
        key = None
        if cache is not None:
            # The background's own identity: for built-ins what makes it (code, id, size, K),
            # for folders the hash of its files; hashing the decoded pixels would cost more.
            if self._bg_lib is None:
                bg_key = [bg_id, self.cfg.camera.width, self.cfg.camera.height, self.K.tolist()]
            else:
                bg_key = self._bg_lib.content_key(bg_id)
            key = content_key(_source_digest(), bg_key, params)
            hit = cache.load_npz(key)
            if hit is not None:
                if "error" in hit:
                    self._plane_errors[bg_id] = bytes(hit["error"]).decode()
                    raise FrameSkipped("no_plane", self._plane_errors[bg_id])
                plane = SupportPlane(hit["normal"], float(hit["d"]), hit["inlier_mask"], hit["origin"], hit["axes"], hit["polygon"])
                self._planes[bg_id] = plane
                return plane
        rng = np.random.default_rng(_stable_seed(bg_id))
        try:
            plane = detect_support_plane(bg.depth, bg.K, rng, **params)
        except NoSupportPlaneError as err:
            self._plane_errors[bg_id] = f"{bg_id}: {err}"
            if cache is not None:
                cache.save_npz(key, {"error": np.frombuffer(self._plane_errors[bg_id].encode(), np.uint8)})
            raise FrameSkipped("no_plane", self._plane_errors[bg_id]) from None
        if cache is not None:
            cache.save_npz(key, {"normal": plane.normal, "d": np.float64(plane.d), "inlier_mask": plane.inlier_mask,
                                 "origin": plane.origin, "axes": plane.axes, "polygon": plane.polygon})
        self._planes[bg_id] = plane
        return plane


AUG_SEP = "~"  # model ids of deformed instances: <base id>~<seed>


def _parse_builtin_id(model_id: str) -> tuple[str, str, int]:
    # "nf-<category>-<split>-<index>" as made by procedural_meshes.builtin_model_ids
    parts = model_id.split("-")
    if len(parts) != 4 or parts[0] != "nf" or parts[1] not in (*CATEGORY_NAMES, DISTRACTOR_NAME):
        raise KeyError(f"not a built-in model id: {model_id!r}")
    return parts[1], parts[2], int(parts[3])


def _parse_builtin_bg(bg_id: str) -> tuple[str, int]:
    parts = bg_id.split("-")
    if len(parts) != 4 or parts[:2] != ["nf", "bg"]:
        raise KeyError(f"not a built-in background id: {bg_id!r}")
    return parts[2], int(parts[3])
