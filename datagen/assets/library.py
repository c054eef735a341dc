"""The assets of one scene, as sampling and the worker use them.

An :class:`AssetLibrary` answers: which model ids a category has in a split, the
:class:`~datagen.assets.base.ObjectModel` of an id (deformed instances included), which
backgrounds a split has, a background, its intrinsics, its statistics and its detected
support plane. It draws from one :class:`~datagen.assets.sources.MeshSource` and one
:class:`~datagen.assets.sources.BackgroundSource` (built-in or folders, as the scene says),
keeps planes in a :class:`~datagen.assets.plane_cache.PlaneCache`, and turns an unusable asset
into a counted frame :class:`~nocsforge_core.skips.Skipped`. Everything is loaded lazily and kept
per process: build one library per process and reuse it for every frame.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from datagen.assets.background_folders import BackgroundLibrary
from datagen.assets.base import Background, ObjectModel
from datagen.assets.cache import DiskCache
from datagen.assets.mesh_folders import MeshLibrary
from datagen.assets.plane_cache import PlaneCache
from datagen.assets.sources import BackgroundSource, BuiltinBackgrounds, BuiltinMeshes, MeshSource
from datagen.config import SceneConfig
from datagen.support_plane import SupportPlane
from nocsforge_core.skips import Skipped
from nocsforge_core.categories import CAMERA_K, DISTRACTOR_NAME, REAL_K
from nocsforge_core.images import image_noise_sigma

AUG_SEP = "~"  # model ids of deformed instances: <base id>~<seed>
MODELS_IN_MEMORY = 512
BACKGROUNDS_IN_MEMORY = 128  # the whole built-in pool (80 x 2 MB) stays in memory


def scene_intrinsics(cfg: SceneConfig) -> np.ndarray:
    """The 3x3 K the scene asks for (OpenCV convention)."""
    k = cfg.camera.intrinsics
    if k == "camera":
        return CAMERA_K.copy()
    if k == "real":
        return REAL_K.copy()
    return np.array([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])


def mesh_source(cfg: SceneConfig, cache_dir=None) -> MeshSource:
    """The scene's ``objects.source``."""
    if cfg.objects.source == "builtin":
        return BuiltinMeshes(DiskCache(cache_dir, "meshes") if cache_dir is not None else None, cfg.category_set)
    return MeshLibrary(list(cfg.objects.folders), cache_dir=cache_dir, categories=cfg.category_set)


def background_source(cfg: SceneConfig, cache_dir=None) -> BackgroundSource:
    """The scene's ``backgrounds.source``."""
    if cfg.backgrounds.source == "builtin":
        cache = DiskCache(cache_dir, "backgrounds") if cache_dir is not None else None
        return BuiltinBackgrounds(cfg.camera.width, cfg.camera.height, scene_intrinsics(cfg), cache)
    return BackgroundLibrary(list(cfg.backgrounds.folders), cache_dir=cache_dir)


def _read_only(bg: Background) -> Background:
    """A cached background is shared by every frame: its arrays become read-only."""
    for a in (bg.rgb, bg.depth, bg.K):
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return bg


class AssetLibrary:
    """Assets of one scene config. ``splits`` are 'train' and 'val'."""

    def __init__(self, cfg: SceneConfig, cache_dir=None):
        self.cfg = cfg
        self.cache_dir = cache_dir
        self.K = scene_intrinsics(cfg)
        self.meshes = mesh_source(cfg, cache_dir)
        self.backgrounds = background_source(cfg, cache_dir)
        pc = cfg.placement
        self.planes = PlaneCache(self.backgrounds, pc.plane_inlier_threshold_m, pc.max_plane_angle_deg,
                                 DiskCache(cache_dir, "planes") if cache_dir is not None else None)
        self.shape_pipeline = None
        if cfg.shape_augment:
            from augment.pipeline import build_pipeline

            self.shape_pipeline = build_pipeline(cfg.shape_augment, where="shape_augment")
        # Per-library caches (functools.lru_cache on methods would be shared by all instances).
        self.model = lru_cache(maxsize=MODELS_IN_MEMORY)(self._model)
        self._background = lru_cache(maxsize=BACKGROUNDS_IN_MEMORY)(self._load_background)
        self._model_ids: dict[tuple[str, str], tuple[str, ...]] = {}
        self._background_ids: dict[str, tuple[str, ...]] = {}
        self._brightness: dict[str, float] = {}
        self._noise_sigma: dict[str, float] = {}

    # -- objects ---------------------------------------------------------------------------
    def model_ids(self, category: str, split: str) -> tuple[str, ...]:
        if (category, split) not in self._model_ids:
            self._model_ids[category, split] = tuple(self.meshes.model_ids(category, split))
        return self._model_ids[category, split]

    def _model(self, model_id: str) -> ObjectModel:
        """The model of an id (``self.model``, cached); ``<id>~<seed>`` is ``<id>`` deformed
        by the scene's ``shape_augment`` pipeline with that seed (a new instance)."""
        if AUG_SEP in model_id:
            return self._deformed(model_id)
        try:
            return self.meshes.load(model_id)
        except Skipped as err:
            raise err.as_frame() from None

    def model_obj(self, model_id: str) -> str | None:
        """The ``model.obj`` text of a model when its source keeps one ready (built-in meshes
        with a disk cache), else None: the writer exports the mesh itself."""
        obj_text = getattr(self.meshes, "obj_text", None)
        return None if obj_text is None or AUG_SEP in model_id else obj_text(model_id)

    def validate(self, categories: list[str], log=print, splits: tuple[str, ...] = ("train", "val")) -> None:
        """Check every asset once before rendering (skips counted and reported; a category
        without usable meshes in one of ``splits``, the splits the run renders, is an error).
        Built-in assets need no check. The reports are kept in ``self.reports`` (``meshes`` /
        ``backgrounds``) for the run's manifest."""
        wanted = list(categories) + [DISTRACTOR_NAME] if self.cfg.objects.distractors[1] > 0 else list(categories)
        self.reports = {"meshes": self.meshes.validate(wanted, list(splits)), "backgrounds": self.backgrounds.validate()}
        for report in self.reports.values():
            if report is not None:
                log(report.summary())
        self._model_ids.clear()
        self._background_ids.clear()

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
    def background_ids(self, split: str) -> tuple[str, ...]:
        if split not in self._background_ids:
            self._background_ids[split] = tuple(self.backgrounds.ids(split))
        return self._background_ids[split]

    def _load_background(self, bg_id: str) -> Background:
        try:
            return _read_only(self.backgrounds.load(bg_id))
        except Skipped as err:
            raise err.as_frame() from None

    def background(self, bg_id: str) -> Background:
        """The background of an id (cached, read-only); a frame Skipped when it is unusable or
        not of the scene's image size."""
        bg = self._background(bg_id)
        w, h = bg.size
        if (w, h) != (self.cfg.camera.width, self.cfg.camera.height):
            raise Skipped("background_size", f"{bg_id} is {w}x{h}, the scene renders "
                               f"{self.cfg.camera.width}x{self.cfg.camera.height}")
        return bg

    def intrinsics(self, bg_id: str) -> np.ndarray:
        return np.asarray(self.background(bg_id).K, dtype=np.float64)

    def background_info(self, bg_id: str) -> dict:
        """The background's ``info`` plus its mean ``brightness`` (0..1, for matching the
        lights); a new dict, the cached background is left as it is."""
        bg = self.background(bg_id)
        if bg_id not in self._brightness:
            self._brightness[bg_id] = float(bg.rgb.mean() / 255.0)
        return {"brightness": self._brightness[bg_id], **bg.info}

    def noise_sigma(self, bg_id: str) -> float:
        """The background's image noise (grey levels, :func:`nocsforge_core.images.image_noise_sigma`)."""
        if bg_id not in self._noise_sigma:
            self._noise_sigma[bg_id] = image_noise_sigma(self.background(bg_id).rgb)
        return self._noise_sigma[bg_id]

    def plane(self, bg_id: str) -> SupportPlane:
        """The detected support plane of a background (cached); a frame Skipped('no_plane')."""
        return self.planes.get(bg_id, self.background)
