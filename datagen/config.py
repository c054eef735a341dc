"""Scene configuration: the validated data a scene YAML file holds.

A wrong key or value fails at load time with the key's dotted name and what is allowed
(:func:`load_scene`), never deep inside a run. Units: metres, degrees, kelvin.
"""
from __future__ import annotations

import math

from pathlib import Path
from typing import Any, Literal

from pydantic import ConfigDict, Field, field_validator, model_serializer, model_validator

from datagen.assets.background_folders import BackgroundFolderConfig
from datagen.assets.mesh_index import MeshFolderConfig
from nocsforge_core.categories import CATEGORY_NAMES, DISTRACTOR_NAME, NOCS
from nocsforge_core.category_set import CategorySet, category_set_from_dict, load_category_set
from nocsforge_core.config import StrictModel, load_model, validate_model
from nocsforge_core.errors import ConfigError  # noqa: F401  (re-exported)
from nocsforge_core.resources import DEFAULT_SCENE, resolve_path

class _Strict(StrictModel):
    # A scene is a value: its blocks never change after load. No NaN or infinity anywhere: a
    # light of NaN intensity or a blur of NaN pixels fails every frame at render time.
    model_config = ConfigDict(frozen=True, allow_inf_nan=False)


def _range(v: Any, name: str = "range") -> tuple[float, float]:
    lo, hi = v
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} must be finite numbers, got {list(v)}")
    if lo > hi:
        raise ValueError(f"{name} must be [low, high] with low <= high, got {list(v)}")
    return (lo, hi)


MAX_OFF_AXIS_DEG = 70


class CameraConfig(_Strict):
    """Output image size and intrinsics (OpenCV convention). ``intrinsics: camera`` is
    CAMERA25's K; a background folder's own K is used for real backgrounds."""

    # NaN / inf intrinsics reach _check_k, whose line names every bad one
    model_config = ConfigDict(frozen=True, allow_inf_nan=True)

    width: int = Field(640, ge=32, le=4096)
    height: int = Field(480, ge=32, le=4096)
    intrinsics: Literal["camera", "real"] | dict[str, float] = "camera"

    @field_validator("intrinsics")
    @classmethod
    def _check_k(cls, v):
        if isinstance(v, dict):
            missing = {"fx", "fy", "cx", "cy"} - set(v)
            extra = set(v) - {"fx", "fy", "cx", "cy"}
            if missing or extra:
                raise ValueError(f"intrinsics needs exactly the keys fx, fy, cx, cy (missing {sorted(missing)}, unknown {sorted(extra)})")
            bad = [k for k in ("fx", "fy") if not (math.isfinite(v[k]) and v[k] > 0)]
            bad += [k for k in ("cx", "cy") if not math.isfinite(v[k])]
            if bad:  # else every frame would be skipped at render time
                raise ValueError(f"intrinsics: fx and fy must be finite and > 0 (pixels), cx and cy finite; "
                                 f"bad: {', '.join(f'{k}={v[k]}' for k in bad)}")
        return v

    @model_validator(mode="after")
    def _check_principal_point(self):
        # A principal point far outside the image puts the whole image at a grazing angle to
        # the optical axis: no support plane is found and no object placed, so every frame is
        # skipped. 70 degrees off-axis for the image centre is past where any frame was made in
        # a probe (65 degrees: 1 frame in 6). Only explicit intrinsics: the named CAMERA25 / REAL275
        # K at a smaller size is the release's K cropped to the top-left corner, as documented.
        k = self.intrinsics
        if isinstance(k, dict):
            for c, f, size, axis in ((k["cx"], k["fx"], self.width, "cx"), (k["cy"], k["fy"], self.height, "cy")):
                angle = math.degrees(math.atan(abs(size / 2 - c) / f))
                if angle > MAX_OFF_AXIS_DEG:
                    raise ValueError(f"intrinsics: {axis}={c} is far outside the {self.width}x{self.height} image "
                                     f"(its centre {angle:.0f} deg off the optical axis, at most {MAX_OFF_AXIS_DEG}); "
                                     f"expected a principal point near the image centre ({size / 2})")
        return self


class ObjectsConfig(_Strict):
    """Which objects a frame holds. ``count`` and ``distractors`` are inclusive ranges of
    category objects and class-0 distractors per frame; ``categories`` are mix weights;
    ``diagonal_m`` overrides the metric box-diagonal range of a category. Category names are
    those of the scene's ``category_set`` (checked by :class:`SceneConfig`); the default weights
    are 1 for each of its categories."""

    source: Literal["builtin", "folders"] = "builtin"
    folders: list[MeshFolderConfig] = Field(default_factory=list)
    count: tuple[int, int] = (3, 6)
    distractors: tuple[int, int] = (0, 2)
    categories: dict[str, float] = Field(default_factory=lambda: {c: 1.0 for c in CATEGORY_NAMES})
    diagonal_m: dict[str, tuple[float, float]] = Field(default_factory=dict)
    distractor_diagonal_m: tuple[float, float] = (0.08, 0.25)
    max_per_category: int = Field(3, ge=1)

    @field_validator("count", "distractors")
    @classmethod
    def _check_count(cls, v):
        lo, hi = _range(v, "count")
        if lo < 0 or hi > 18:
            raise ValueError("counts must lie in 0..18 (the NOCS loaders accept fewer than 20 mask values)")
        return (int(lo), int(hi))

    @field_validator("categories")
    @classmethod
    def _check_weights(cls, v):
        if any(w < 0 for w in v.values()) or sum(v.values()) <= 0:
            raise ValueError("category weights must be >= 0 with a positive sum")
        return v

    @field_validator("diagonal_m")
    @classmethod
    def _check_diag(cls, v):
        for name, r in v.items():
            lo, hi = _range(r, f"diagonal_m.{name}")
            if lo <= 0:
                raise ValueError(f"diagonal_m.{name} must be positive metres")
        return v

    @field_validator("distractor_diagonal_m")
    @classmethod
    def _check_distractor_diag(cls, v):
        lo, hi = _range(v, "distractor_diagonal_m")
        if lo <= 0:
            raise ValueError("distractor_diagonal_m must be positive metres")
        return v

    @model_validator(mode="after")
    def _check_source(self):
        if self.source == "folders" and not self.folders:
            raise ValueError("source 'folders' needs a non-empty 'folders' list")
        if self.count[1] == 0:
            raise ValueError("count: at least one category object per frame is needed")
        return self


class BackgroundsConfig(_Strict):
    source: Literal["builtin", "folders"] = "builtin"
    folders: list[BackgroundFolderConfig] = Field(default_factory=list)

    @model_validator(mode="after")
    def _check_source(self):
        if self.source == "folders" and not self.folders:
            raise ValueError("source 'folders' needs a non-empty 'folders' list")
        return self


class LightsConfig(_Strict):
    """Randomised lights. Intensities are pyrender units (W/m^2 for directional lights,
    candela-like for point lights); ``match_background`` scales them by the background's
    brightness so objects do not look pasted."""

    ambient: tuple[float, float] = (0.25, 0.5)
    directional: tuple[int, int] = (1, 2)
    point: tuple[int, int] = (0, 2)
    directional_intensity: tuple[float, float] = (1.5, 4.0)
    point_intensity: tuple[float, float] = (0.5, 2.0)
    color_temperature_k: tuple[float, float] = (3000.0, 7500.0)
    match_background: bool = True

    @field_validator("ambient", "directional_intensity", "point_intensity", "color_temperature_k")
    @classmethod
    def _check_r(cls, v):
        lo, hi = _range(v)
        if lo < 0:
            raise ValueError("must be >= 0")
        return v

    @field_validator("directional", "point")
    @classmethod
    def _check_n(cls, v):
        lo, hi = _range(v)
        if lo < 0 or hi > 8:
            raise ValueError("light counts must lie in 0..8")
        return (int(lo), int(hi))


class PlacementConfig(_Strict):
    """Placement on the detected support plane. ``margin_m``: gap between footprints;
    ``max_tries``: rejection-sampling budget per object."""

    margin_m: float = Field(0.01, ge=0.0)
    max_tries: int = Field(60, ge=1)
    image_margin_px: int = Field(10, ge=0)
    min_distance_m: float = Field(0.25, gt=0.0)
    plane_inlier_threshold_m: float = Field(0.012, gt=0.0)
    # A table seen by a camera looking down 80 degrees has its normal 80 degrees from the
    # camera up (-y); walls facing the camera stay far outside.
    max_plane_angle_deg: float = Field(85.0, gt=0.0, le=90.0)


class RenderConfig(_Strict):
    occlusion_tolerance_m: float = Field(0.01, ge=0.0)
    handle_min_pixels: int = Field(10, ge=1)
    min_visible_pixels: int = Field(1, ge=1)
    max_attempts: int = Field(5, ge=1)


class HarmonizeConfig(_Strict):
    """Make rendered objects look taken by the background's camera: a per-object colour
    gain jitter (relative), a blur drawn from ``blur_sigma_px`` (pixels), and image noise
    of the strength measured in the background (``match_noise``)."""

    enabled: bool = True
    color_jitter: float = Field(0.06, ge=0.0, le=0.5)
    blur_sigma_px: tuple[float, float] = (0.0, 0.8)
    match_noise: bool = True

    @field_validator("blur_sigma_px")
    @classmethod
    def _check_blur(cls, v):
        lo, hi = _range(v, "blur_sigma_px")
        if lo < 0 or hi > 5:
            raise ValueError("blur_sigma_px must lie in 0..5 pixels")
        return v


class OutputConfig(_Strict):
    val_fraction: float = Field(0.2, ge=0.0, le=1.0)
    png_compression: int = Field(1, ge=0, le=9)  # zlib level: 1 is ~2x faster than 3, ~3 % larger
    depth_sensor: list[dict[str, Any]] = Field(default_factory=list)
    # Built-in backgrounds only: run depth_sensor on the background depth too (whole frame
    # like the target camera, as `nocsforge fit` writes it); off keeps the simulated
    # background depth as the background source made it.
    depth_sensor_on_background: bool = False


def _category_set(v: Any) -> CategorySet:
    """A scene's ``category_set``: a built-in name, a YAML path, an inline mapping or a set."""
    if isinstance(v, CategorySet):
        return v
    if isinstance(v, dict):
        return category_set_from_dict(v, "category_set")
    if isinstance(v, (str, Path)):
        return load_category_set(v)
    raise ValueError(f"category_set must be a built-in set name (nocs, housecat6d, boxes), a YAML file or a "
                     f"mapping with 'categories', got {type(v).__name__}")


class SceneConfig(_Strict):
    """A whole scene file. Every section is optional and defaults to the built-in demo.

    ``category_set``: the categories of the dataset (:mod:`nocsforge_core.category_set`): a
    built-in name (``nocs``, the default; ``housecat6d``; ``boxes``) or a YAML file (a path
    relative to the working directory); the set is written into the dataset."""

    name: str = "scene"
    description: str = ""
    category_set: CategorySet = NOCS
    camera: CameraConfig = CameraConfig()
    objects: ObjectsConfig = ObjectsConfig()
    backgrounds: BackgroundsConfig = BackgroundsConfig()
    lights: LightsConfig = LightsConfig()
    placement: PlacementConfig = PlacementConfig()
    render: RenderConfig = RenderConfig()
    harmonize: HarmonizeConfig = HarmonizeConfig()
    output: OutputConfig = OutputConfig()
    # Shape augmentation of train instances before rendering (an augment block of shape
    # steps: box_scale, box_cage, nonlinear); each placed train object becomes a new
    # deformed instance whose NOCS map, model file and labels come from the deformed mesh.
    shape_augment: list[dict[str, Any]] = Field(default_factory=list)

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        # The default NOCS set is left out: a scene of the six categories dumps as it did
        # before sets were data (manifests, study identities); any other set is dumped whole.
        data = handler(self)
        if isinstance(data, dict) and self.category_set == NOCS:
            data.pop("category_set", None)
        return data

    @model_validator(mode="before")
    @classmethod
    def _resolve_set(cls, data):
        if not isinstance(data, dict) or data.get("category_set") is None:
            return data
        from nocsforge_core.errors import ConfigError

        try:
            cats = _category_set(data["category_set"])
        except ConfigError as e:  # a set file's own error, named as it is
            raise ValueError(f"category_set: {e}") from None
        data = {**data, "category_set": cats}
        objects = data.get("objects")
        if cats != NOCS and (objects is None or (isinstance(objects, dict) and "categories" not in objects)):
            data["objects"] = {**(objects or {}), "categories": {n: 1.0 for n in cats.names}}
        return data

    @model_validator(mode="after")
    def _check_names(self):
        cats = self.category_set
        for key in ("categories", "diagonal_m"):
            bad = sorted(set(getattr(self.objects, key)) - set(cats.names))
            if bad:
                raise ValueError(f"objects.{key}: unknown categories {bad}; allowed (category set "
                                 f"{cats.name!r}): {list(cats.names)}")
        allowed = (*cats.names, DISTRACTOR_NAME)
        for i, f in enumerate(self.objects.folders):
            bad = {k: c for k, c in (f.categories or {}).items() if c not in allowed}
            if bad:
                raise ValueError(f"objects.folders[{i}].categories maps {bad} to unknown names; allowed "
                                 f"(category set {cats.name!r}): {list(allowed)}")
        if self.objects.source == "builtin":
            wanted = [n for n, w in self.objects.categories.items() if w > 0]
            none = [n for n in wanted if not (cats.by_name[n].builtin_meshes and n in CATEGORY_NAMES)]
            if none:
                raise ValueError(f"objects.categories: {none} have no built-in meshes (category set {cats.name!r}; "
                                 f"built-in meshes exist for {list(CATEGORY_NAMES)}); "
                                 f"give objects.source: folders with a folder per category (plain layout: "
                                 f"<root>/{none[0]}/*.obj), or set their weight to 0")
        return self

    @model_validator(mode="after")
    def _check_blocks(self):
        w, h = self.camera.width, self.camera.height
        if 2 * self.placement.image_margin_px >= min(w, h):  # no object centre could be placed
            raise ValueError(f"placement.image_margin_px={self.placement.image_margin_px} leaves no room in the "
                             f"{w}x{h} image: expected less than {min(w, h) // 2}")
        if self.render.min_visible_pixels > w * h:  # no object could ever count as visible
            raise ValueError(f"render.min_visible_pixels={self.render.min_visible_pixels} is more than the "
                             f"{w}x{h} image holds ({w * h})")
        if self.output.depth_sensor_on_background and self.backgrounds.source != "builtin":
            raise ValueError("output.depth_sensor_on_background needs backgrounds.source 'builtin' (folder "
                             "backgrounds hold a real sensor's depth already)")
        if self.shape_augment or self.output.depth_sensor:
            from augment.pipeline import build_pipeline

            shape = build_pipeline(self.shape_augment, where="shape_augment")
            bad = [s.name for s in shape.steps if s.kind != "shape"]
            if bad:
                raise ValueError(f"shape_augment takes shape steps only (box_scale, box_cage, nonlinear), got {bad}")
            depth = build_pipeline(self.output.depth_sensor, where="output.depth_sensor")
            bad = [s.name for s in depth.steps if s.kind != "depth"]
            if bad:
                raise ValueError(f"output.depth_sensor takes depth steps only, got {bad}")
        return self


_NOT_MAPPING = "a scene file must hold a mapping at the top level"


def scene_from_dict(data: dict, source: str = "<dict>") -> SceneConfig:
    return validate_model(SceneConfig, data, source, not_mapping=_NOT_MAPPING)


def load_scene(path: str | Path | None = None) -> SceneConfig:
    """Load and validate a scene YAML (default: ``scenes/default.yaml``)."""
    p = resolve_path(path) if path is not None else DEFAULT_SCENE
    return load_model(SceneConfig, p, file_kind="scene file", not_mapping=_NOT_MAPPING, empty={})


def scene_to_dict(cfg: SceneConfig) -> dict:
    """JSON-ready form (tuples as lists), for the manifest; ``scene_from_dict`` reads it back.
    The default NOCS set is left out (a scene of the six categories reads as before), any
    other set is written whole."""
    return cfg.model_dump(mode="json")
