"""The configuration of a study (``nocsforge audit``, ``nocsforge transfer``): data and
generate blocks, the training and prediction blocks every run shares, metrics, variants, and
each run's validated training config. The keys are documented in :mod:`studies.audit`
and :mod:`studies.transfer`; every key is checked (``extra="forbid"``) and an error
names the file and the dotted key.

A study config is validated once and what follows from it is built once and handed on: each
scene file is read and validated once per process (:func:`studies.scenes.scene_once`), each
training setup once (:func:`training_setups`), each model's audit once (:func:`model_audit`)."""
from __future__ import annotations

import json
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Sequence

from pydantic import Field, PrivateAttr, ValidationError, field_validator, model_validator

from augment.pipeline import AugmentBlock
from nocsforge_core.config import StrictModel as _Strict, deep_merge, validate_model
from nocsforge_core.errors import format_validation_error, read_yaml
from nocsforge_core.resources import resolve_path
from studies.scenes import read_yaml_once, scene_once
from training.config import ConfigError, LogConfig, ModelConfig, OptimConfig, ScheduleConfig, TrainConfig, parse_config, trainable_block
from training.data_config import DepthMode, Layout, SourceConfig
from training.metrics import IOU_METHODS, METRICS
from training.models import MODELS

DEFAULT_METRICS = ("IoU50", "IoU75", "legacy/IoU50", "legacy/IoU75", "5deg2cm", "5deg5cm", "10deg5cm")
TRAIN_DATA_KEYS = ("n_points", "n_model_points", "batch_size", "num_workers", "extract_workers", "with_rgb", "crop_size",
                   "with_intrinsics", "prior")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")  # variant / target names are folder names
Log = Callable[[str], None]


RUNNER_KEYS = {"jobs", "executor", "address"}  # how a study's runs are executed, not what they are


class AuditError(ValueError):
    """A study that cannot run as configured (the message says why and what to do)."""


def log_stderr(msg: str) -> None:
    """The default :data:`Log` of a study: one line on stderr."""
    print(msg, file=sys.stderr, flush=True)


class FitBlock(_Strict):
    """``nocsforge fit TARGET --scene SCENE`` before generating: the scene's depth sensor and
    harmonize blocks are fitted to the target's frames (depth, colour and K only, never its
    labels) and the dataset is generated from the fitted scene, kept in ``OUT_fit/``."""

    target: str = Field(description="the target's frames, PATH[:LAYOUT[:SPLIT]] as nocsforge fit takes them")
    model: Literal["auto", "structured_light", "tof"] = "structured_light"
    frames: int = Field(24, ge=1, description="scene frames rendered once and re-composed per candidate")
    max_frames: int = Field(200, ge=1)
    budget: int = Field(60, ge=1)
    seed: int = Field(0, ge=0)
    harmonize: bool = True
    objects_only: bool = Field(False, description="sensor on the objects only (a target whose background depth is "
                                                  "the built-in backgrounds' own sensor depth)")


class GenerateSpec(_Strict):
    """A dataset made by datagen: ``nocsforge generate --scene SCENE --out OUT --frames N
    --val-frames V --seed S`` with ``overrides`` merged into the scene file (and, with a
    ``fit`` block, the fitted scene of ``nocsforge fit`` in its place)."""

    scene: Path
    out: Path
    frames: int = Field(ge=1)
    val_frames: int | None = Field(None, ge=0)
    seed: int = Field(0, ge=0)
    overrides: dict[str, Any] = Field(default_factory=dict)
    workers: int = Field(1, ge=1, description="generation processes (not part of the data's identity)")
    fit: FitBlock | None = None

    @model_validator(mode="after")
    def _scene_validates(self) -> "GenerateSpec":
        self.scene_config()  # a bad scene or override fails at load time
        if self.val_frames is not None and self.val_frames > self.frames:
            raise ValueError(f"val_frames ({self.val_frames}) must not exceed frames ({self.frames})")
        return self

    def scene_config(self):
        """The scene file with the overrides merged in, validated once per process
        (:func:`studies.scenes.scene_once`)."""
        from datagen.config import ConfigError as SceneError

        if not resolve_path(self.scene).is_file():  # a built-in scenes/... file from any directory
            raise ValueError(f"scene file {self.scene} does not exist")
        read_yaml_once(self.scene, "scene file")  # its ConfigError (a ValueError) as it is: duplicate keys too
        try:
            return scene_once(self.scene, self.overrides, f"{self.scene} + overrides")
        except SceneError as err:
            raise ValueError(str(err)) from None

    @property
    def fit_dir(self) -> Path:
        """``OUT_fit-<digest>``: the digest names the fit block, scene and overrides, so that a
        changed block fits again instead of reusing an older fit."""
        import hashlib

        ident = json.dumps({"scene": str(self.scene), "overrides": self.overrides,
                            "fit": self.fit.model_dump(mode="json") if self.fit else None}, sort_keys=True)
        return self.out.parent / f"{self.out.name}_fit-{hashlib.sha256(ident.encode()).hexdigest()[:8]}"

    def generated_scene(self):
        """The scene the dataset is generated from: the fitted one (``fit_dir/scene.yaml``) with
        a fit block, else :meth:`scene_config`. A fit block before its fit ran: None."""
        if self.fit is None:
            return self.scene_config()
        path = self.fit_dir / "scene.yaml"
        return scene_once(path, None, str(path)) if path.is_file() else None

    def identity(self) -> dict:
        return self.model_dump(mode="json", exclude={"workers"})


class DataSpec(_Strict):
    """One dataset split: a folder (``root``, as training.data_config.SourceConfig) or a
    ``generate`` block (its ``out`` is the root, layout nocsforge)."""

    root: Path | None = None
    generate: GenerateSpec | None = None
    layout: Layout = "auto"
    split: str = "train"
    weight: float = 1.0
    max_frames: int | None = None
    depth: DepthMode = "auto"

    @model_validator(mode="after")
    def _one_source(self) -> "DataSpec":
        if (self.root is None) == (self.generate is None):
            raise ValueError("give exactly one of 'root' (an existing dataset) or 'generate' (a datagen block)")
        if self.generate is not None and self.layout not in ("auto", "nocsforge"):
            raise ValueError(f"a generate block writes the nocsforge layout; got layout {self.layout!r}")
        try:
            self.source()
        except ValidationError as err:
            raise ValueError(format_validation_error(err, SourceConfig, "", style="inline")) from None
        return self

    @property
    def data_root(self) -> Path:
        return self.generate.out if self.generate is not None else self.root

    def source(self) -> SourceConfig:
        layout = "nocsforge" if self.generate is not None else self.layout
        return SourceConfig(layout=layout, root=self.data_root, split=self.split, weight=self.weight,
                            max_frames=self.max_frames, depth=self.depth)

    def describe(self) -> str:
        if self.generate is None:
            return f"`{self.root}` ({self.layout}, split {self.split})"
        g = self.generate
        over = f" + overrides {json.dumps(g.overrides, sort_keys=True)}" if g.overrides else ""
        return f"`{g.scene}`{over}, seed {g.seed}, split {self.split} of `{g.out}`"


class TrainBlock(_Strict):
    """What every run of a study shares (training.config blocks); seed, out_dir, the data
    sources and the augment block come from the study."""

    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = Field(None, ge=1)
    data: dict[str, Any] = Field(default_factory=dict)
    model: ModelConfig = Field(default_factory=ModelConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    schedule: ScheduleConfig = Field(default_factory=ScheduleConfig)
    log: LogConfig = Field(default_factory=lambda: LogConfig(every_steps=50, tensorboard=False, progress=False))

    @field_validator("data")
    @classmethod
    def _data_keys(cls, d: dict) -> dict:
        bad = sorted(set(d) - set(TRAIN_DATA_KEYS))
        if bad:
            raise ValueError(f"unknown or study-owned keys {bad}; allowed: {list(TRAIN_DATA_KEYS)} "
                             "(training data comes from 'sources' / a variant's 'sources')")
        return d


class PredictBlock(_Strict):
    """Prediction on the targets (training.predict conventions: GT masks as detections)."""

    n_points: int | None = Field(None, ge=16, description="points per instance (default: the training n_points)")
    seed: int = Field(0, ge=0, description="points of frame i drawn with default_rng([seed, i])")
    min_pixels: int = Field(32, ge=1)
    pose_source: Literal["direct", "nocs"] = "direct"
    batch_size: int = Field(256, ge=1)


def parse_metric(spec: str) -> tuple[str | None, str]:
    """``"IoU50"`` -> (None, "IoU50") (the primary IoU method); ``"legacy/IoU75"`` -> ("legacy", "IoU75")."""
    method, _, name = spec.rpartition("/")
    if name not in METRICS:
        raise ValueError(f"unknown metric {spec!r}; metrics are {list(METRICS)}, optionally prefixed "
                         f"by an IoU method ({'/'.join(IOU_METHODS)}), e.g. legacy/IoU50")
    if method and method not in IOU_METHODS:
        raise ValueError(f"metric {spec!r}: unknown IoU method {method!r}; expected one of {list(IOU_METHODS)}")
    return (method or None), name


class StudyConfig(_Strict):
    """The keys an audit and a transfer study share."""

    name: str = Field(min_length=1)
    out: Path
    cache_dir: Path | None = None
    sources: list[DataSpec] = Field(min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0, 1, 2], min_length=1)
    jobs: int = Field(1, ge=1)
    train: TrainBlock = Field(default_factory=TrainBlock)
    predict: PredictBlock = Field(default_factory=PredictBlock)
    iou_methods: list[Literal["legacy", "aligned", "oriented"]] = Field(default_factory=lambda: ["aligned", "legacy"],
                                                                        min_length=1)
    metrics: list[str] = Field(default_factory=lambda: list(DEFAULT_METRICS), min_length=1)
    confidence: float = Field(0.95, gt=0, lt=1)
    floor_metric: str = Field("IoU50", description="the metric a model must clear the trivial predictor on, on "
                              "the source's val split, to count as learned (studies.floor)")
    # Derived once from the validated values (training_setups, model_audit) and handed on.
    _setups: dict[str, "TrainingSetup"] | None = PrivateAttr(None)
    _model_audits: dict[str, "AuditConfig"] | None = PrivateAttr(None)

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False):
        """A copy (pydantic's) whose derived values stay only where ``update`` cannot change
        them: how the runs are executed (jobs, executor, address) or fewer of the same variants."""
        new = super().model_copy(update=update, deep=deep)
        keys = set(update or ())
        runner_only = keys <= RUNNER_KEYS
        same_variants = "variants" not in keys or all(
            v is getattr(self, "variants", {}).get(n) for n, v in update["variants"].items())
        new._setups = dict(self._setups) if self._setups is not None and keys - {"variants"} <= RUNNER_KEYS \
            and same_variants else None
        new._model_audits = ({k: sub.model_copy(update=update) for k, sub in self._model_audits.items()}
                             if self._model_audits is not None and runner_only else None)
        return new

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, s: list[int]) -> list[int]:
        if len(set(s)) != len(s) or min(s) < 0:
            raise ValueError(f"seeds must be distinct non-negative integers, got {s}")
        return s

    @field_validator("metrics")
    @classmethod
    def _metrics_parse(cls, m: list[str]) -> list[str]:
        for spec in m:
            parse_metric(spec)
        return m

    @model_validator(mode="after")
    def _metric_methods_evaluated(self):
        for key, spec in [("metrics", m) for m in self.metrics] + [("floor_metric", self.floor_metric)]:
            try:
                method = parse_metric(spec)[0]
            except ValueError as err:
                raise ValueError(f"{key}: {err}") from None
            if method is not None and method not in self.iou_methods:
                raise ValueError(f"{key}: {spec!r} needs IoU method {method!r} in iou_methods {self.iou_methods}")
        return self

    @property
    def primary_iou(self) -> str:
        return self.iou_methods[0]

    @property
    def cache(self) -> Path:
        return self.cache_dir if self.cache_dir is not None else self.out / "cache"

    def floor(self) -> tuple[str, str]:
        """(IoU method, metric name) of ``floor_metric``."""
        method, name = parse_metric(self.floor_metric)
        return method or self.primary_iou, name

    def headline(self) -> list[tuple[str, str, str]]:
        """(label, IoU method, metric name) of each headline metric."""
        out = []
        for spec in self.metrics:
            method, name = parse_metric(spec)
            out.append((spec if method else name, method or self.primary_iou, name))
        return out


class VariantConfig(_Strict):
    label: str | None = None
    description: str = ""
    augment: AugmentBlock = Field(default_factory=AugmentBlock)
    sources: list[DataSpec] | None = Field(None, min_length=1, description="this variant's training data")

    @field_validator("augment")
    @classmethod
    def _trainable_steps(cls, block: AugmentBlock) -> AugmentBlock:
        return trainable_block(block)


class ModelEntry(_Strict):
    """One estimator of a models x variants audit: the study's ``train`` block, then the
    ``recipe_block`` (``cpu`` or ``gpu``) of its ``recipe`` file (``configs/models/<name>.yaml``;
    its model, optim, schedule, threads, device and the data keys a study lets runs set), then
    ``train`` merged on top. The study's sources and variants give the data and augmentation. Without a
    ``model.name`` in the recipe or ``train``, a key that is a registered model names it (else
    the study's ``train.model`` is used)."""

    label: str | None = None
    recipe: Path | None = None
    recipe_block: Literal["cpu", "gpu"] = "cpu"
    train: dict[str, Any] = Field(default_factory=dict)


class AuditConfig(StudyConfig):
    targets: dict[str, DataSpec] = Field(min_length=1)
    variants: dict[str, VariantConfig] = Field(min_length=1)
    baseline: str | None = None
    gap_reference: str | None = None
    # Estimators compared (models x variants x seeds): each key trains every variant and seed
    # with its own recipe; empty = the one model of ``train``.
    models: dict[str, ModelEntry] = Field(default_factory=dict)
    executor: Literal["local", "ray"] = "local"
    address: str | None = Field(None, description="Ray cluster address (executor: ray); None starts a local Ray")

    @model_validator(mode="after")
    def _names(self) -> "AuditConfig":
        for what, names in (("variants", self.variants), ("targets", self.targets), ("models", self.models)):
            for n in names:
                if not NAME_PATTERN.match(n):
                    raise ValueError(f"{what}: name {n!r} is used as a folder name: letters, digits and _ . + - only")
        if self.baseline is not None and self.baseline not in self.variants:
            raise ValueError(f"baseline {self.baseline!r} is not a variant; variants: {list(self.variants)}")
        if self.gap_reference is not None and self.gap_reference not in self.targets:
            raise ValueError(f"gap_reference {self.gap_reference!r} is not a target; targets: {list(self.targets)}")
        return self

    @property
    def baseline_name(self) -> str:
        return self.baseline or next(iter(self.variants))

    def label(self, variant: str) -> str:
        return self.variants[variant].label or variant

    def model_label(self, key: str) -> str:
        return self.models[key].label or key


class _ModelTrain(_Strict):
    """The train block of one model's audit, validated on its own (its errors keep the
    ``train.`` key)."""

    train: TrainBlock


def model_audit(cfg: AuditConfig, key: str) -> AuditConfig:
    """The single-model audit of ``cfg.models[key]``: the same data, targets, variants and
    seeds, its own train block, written to ``OUT/models/<key>/``, sharing ``cfg``'s cache.
    Built once per config: only the merged train block is validated (the rest is ``cfg``'s)."""
    if cfg._model_audits is None:
        cfg._model_audits = {}
    if key not in cfg._model_audits:
        cfg._model_audits[key] = _model_audit(cfg, key)
    return cfg._model_audits[key]


def _model_audit(cfg: AuditConfig, key: str) -> AuditConfig:
    entry = cfg.models[key]
    train = cfg.train.model_dump(mode="json")
    recipe: dict = {}
    if entry.recipe is not None:
        from training.config import select_recipe

        chosen = select_recipe(read_yaml_once(entry.recipe, "model recipe"), entry.recipe_block,
                               f"{entry.recipe} (models.{key}.recipe)")
        recipe = {k: v for k, v in chosen.items() if k in TrainBlock.model_fields}
        # The study owns the training data (sources, variants) and the augment block.
        recipe["data"] = {k: v for k, v in (recipe.get("data") or {}).items() if k in TRAIN_DATA_KEYS}
    named = any("name" in (blk.get("model") or {}) for blk in (recipe, entry.train))
    train = deep_merge(deep_merge(train, recipe), entry.train)
    if not named and key in MODELS and train["model"]["name"] != key:
        train["model"] = {"name": key, "params": {}}  # the key names a registered model
    try:
        block = _ModelTrain.model_validate({"train": train}).train
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, AuditConfig, f"models.{key}", "model entry")) from None
    return cfg.model_copy(update={"name": f"{cfg.name}/{key}", "out": cfg.out / "models" / key,
                                  "cache_dir": cfg.cache, "train": block, "models": {}})


def validate_study(model: type[StudyConfig], data: Any, source: str) -> StudyConfig:
    """Validate a loaded mapping as ``model`` and every training setup (:func:`training_setups`,
    kept on the config for its runs); errors name ``source`` and the dotted key. Fewer than 3
    seeds warn (allowed for smoke runs)."""
    cfg = validate_model(model, data, source, model.__name__, "expected a mapping of study keys")
    models = getattr(cfg, "models", {})
    if not models:  # with models, only the models' runs train (and their errors name the model)
        training_setups(cfg, source)
    for key in models:
        training_setups(model_audit(cfg, key), f"{source}: models.{key}")
    check_generate_outs(cfg, source)
    if len(cfg.seeds) < 3:
        warnings.warn(f"{source}: seeds {cfg.seeds}: fewer than 3 seeds give no usable spread "
                      "(fine for a smoke run, not for conclusions)", UserWarning, stacklevel=2)
    return cfg


def load_audit_config(path: str | Path) -> AuditConfig:
    """Read and validate an audit YAML (see the module docstring)."""
    return validate_study(AuditConfig, read_study_yaml(path), str(path))


def read_study_yaml(path: str | Path) -> Any:
    """The data of a study's YAML file; a :class:`ConfigError` naming the file when it is
    missing or not valid YAML."""
    # A relative configs/... path falls back to the built-in file; invalid YAML, a binary file,
    # a duplicate key: ConfigError too.
    return read_yaml(path, "study config", missing="{path}: no such config file")


@dataclass(frozen=True)
class TrainingSetup:
    """One distinct training setup of a study (a variant of an audit, the training of a
    transfer study): its data, its augment block and its training config, validated once;
    each run is the setup at one seed in its own folder."""

    name: str  # the dotted key: variants.<name>, or training
    sources: tuple[DataSpec, ...]
    augment: AugmentBlock
    config: TrainConfig

    def run_config(self, seed: int, run_dir: Path) -> TrainConfig:
        """The run's training config: the validated setup with its seed and folder (neither
        takes part in any check)."""
        return self.config.model_copy(update={"seed": seed, "out_dir": Path(run_dir)})


def _setup_inputs(cfg: StudyConfig) -> list[tuple[str, list[DataSpec], AugmentBlock]]:
    if isinstance(cfg, AuditConfig):
        return [(f"variants.{n}", v.sources or cfg.sources, v.augment) for n, v in cfg.variants.items()]
    return [("training", cfg.sources, getattr(cfg, "augment", AugmentBlock()))]


def training_setups(cfg: StudyConfig, source: str | None = None) -> dict[str, TrainingSetup]:
    """name -> :class:`TrainingSetup` of each distinct training setup of a study, validated the
    first time they are asked for and kept on ``cfg``; errors name ``source`` (when given) and
    the setup."""
    if cfg._setups is None:
        cfg._setups = {}
    out = {}
    for name, sources, augment in _setup_inputs(cfg):
        if name not in cfg._setups:
            where = f"{source}: {name}" if source else name
            cfg._setups[name] = TrainingSetup(name, tuple(sources), augment,
                                              train_config(cfg, sources, augment, cfg.seeds[0], cfg.out / "check", where))
        out[name] = cfg._setups[name]
    return out


def all_data(cfg: StudyConfig) -> list[tuple[str, DataSpec]]:
    """(dotted key, spec) of every dataset a study reads."""
    out = [(f"sources.{i}", s) for i, s in enumerate(cfg.sources)]
    for key in ("targets",):
        out += [(f"{key}.{n}", s) for n, s in getattr(cfg, key, {}).items()]
    if getattr(cfg, "source_val", None) is not None:
        out.append(("source_val", cfg.source_val))
    for n, v in getattr(cfg, "variants", {}).items():
        out += [(f"variants.{n}.sources.{i}", s) for i, s in enumerate(v.sources or [])]
    return out


def check_generate_outs(cfg: StudyConfig, source: str) -> None:
    """Two generate blocks writing one folder must describe the same dataset."""
    seen: dict[Path, tuple[str, dict]] = {}
    for key, spec in all_data(cfg):
        if spec.generate is None:
            continue
        out = spec.generate.out.resolve()
        ident = spec.generate.identity()
        if out in seen and seen[out][1] != ident:
            raise ConfigError(f"{source}: {key}.generate writes {spec.generate.out} like {seen[out][0]}.generate, "
                              "but with other settings; give one of them another 'out'")
        seen.setdefault(out, (key, ident))


def train_config(cfg: StudyConfig, sources: Sequence[DataSpec], augment: AugmentBlock, seed: int, run_dir: Path,
                 where: str) -> TrainConfig:
    """The training.config.TrainConfig of one run (validated; errors name ``where``); the
    study's validated ``augment`` block is handed on, not built again."""
    t = cfg.train
    data = {"train": [s.source().model_dump(mode="json") for s in sources], "val": [],
            "cache_dir": str(cfg.cache), **t.data}
    d = {"seed": seed, "device": t.device, "threads": t.threads, "out_dir": str(run_dir), "data": data,
         "augment": augment, "model": t.model.model_dump(mode="json"), "optim": t.optim.model_dump(mode="json"),
         "schedule": t.schedule.model_dump(mode="json"), "log": t.log.model_dump(mode="json")}
    tc = parse_config(d, where)
    if tc.data.n_model_points == 0 and tc.augment.pipeline.of_kind("shape"):
        raise ConfigError(f"{where}: shape augmentation needs model points: set train.data.n_model_points > 0")
    return tc

