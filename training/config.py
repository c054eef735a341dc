"""The validated training configuration (``nocsforge train --config FILE``).

A YAML file with the blocks below; every key is checked (unknown keys are refused, so a typo
fails loudly) and an error names the file and the dotted key. Paths are relative to the
working directory. Example: ``configs/quick.yaml``; per-model recipes ``configs/models/``.
The config is also checked against what the model declares it needs
(:class:`~training.models.base.PoseModel`): e.g. a model with ``needs_rgb`` refuses a config
without ``data.with_rgb: true``.

```yaml
seed: 0                      # model init, sampler order, augmentation draws
device: auto                 # auto | cpu | cuda
threads: null                # torch CPU threads per process; null = torch's default
out_dir: out/runs/quick      # checkpoint.pt, train_log.csv, val_log.csv, summary.json, tb/
data:
  train: [{layout: nocsforge, root: out/quick, split: train}]   # training.data_config.SourceConfig
  val:   [{layout: nocsforge, root: out/quick, split: val}]
  n_points: 1024             # points per instance
  n_model_points: 1024       # model surface points per instance (shape augmentation needs them)
  batch_size: 32             # per process (DDP: the global batch is world_size times this)
  num_workers: 0             # DataLoader workers
  extract_workers: 0         # processes for the one-off frame extraction
  cache_dir: null            # extracted frames on disk (training.datasets), reused across runs
  with_rgb: false            # batch rgb (B, 3, C, C) in [0, 1], mask (B, C, C), choose (B, N), crop_box (B, 4)
  crop_size: 192             # C: side of the square RGB crop around the instance's mask box, pixels
  with_intrinsics: false     # batch K (B, 3, 3) float32: the source's OpenCV intrinsics
  prior: null                # {kind: mean_embedding | medoid | random, points: 1024, seed: 0}:
                             # batch prior (B, P, 3) NOCS points of the category (training.priors)
augment: []                  # the augment.pipeline block (list of dicts); [] = none. Built once
                             # at load: cfg.augment.pipeline (augment.pipeline.AugmentBlock)
model: {name: baseline, params: {}}   # a key of training.models.MODELS and its Config
optim: {kind: adamw, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}   # adamw | adam | ranger
schedule: {epochs: 10, kind: cosine, warmup_steps: 0}   # cosine | constant | step | flat_anneal | onecycle
                             # or {steps: 120000, epoch_steps: 8000, ...}: the length in optimiser steps
                             # (ScheduleConfig; step takes milestones (epochs) or milestone_steps +
                             # factors, flat_anneal anneal_start)
log: {every_steps: 20, tensorboard: true, progress: true}
val: {every_epochs: 1}
```
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from augment.pipeline import SAMPLE_KINDS, AugmentBlock
from nocsforge_core.config import StrictModel as _Strict, deep_merge, validate_model
from nocsforge_core.errors import ConfigError, format_validation_error, read_yaml
from training.data_config import SourceConfig
from training.models import MODELS
from training.priors.build import PriorConfig


class DataConfig(_Strict):
    train: list[SourceConfig] = Field(min_length=1)
    val: list[SourceConfig] = Field(default_factory=list)
    n_points: int = Field(1024, ge=16)
    n_model_points: int = Field(1024, ge=0, description="model surface points per sample (shape augmentation)")
    batch_size: int = Field(32, ge=1)
    num_workers: int = Field(0, ge=0, description="DataLoader worker processes")
    extract_workers: int = Field(0, ge=0, description="processes for the one-off frame extraction")
    cache_dir: Path | None = None
    with_rgb: bool = False
    crop_size: int = Field(192, ge=8, description="side of the square RGB crop, pixels")
    with_intrinsics: bool = False
    prior: PriorConfig | None = None


class ModelConfig(_Strict):
    name: str = "baseline"
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _params_fit_the_model(self) -> "ModelConfig":
        if self.name not in MODELS:
            raise ValueError(f"unknown model {self.name!r}; expected one of {sorted(MODELS)}")
        # Validate now so that a bad parameter fails at load time, naming itself.
        try:
            MODELS[self.name].Config(**self.params)
        except ValidationError as err:
            bad = format_validation_error(err, MODELS[self.name].Config, "params.", style="inline")
            raise ValueError(f"{self.name} {bad}") from None
        return self


class OptimConfig(_Strict):
    """The optimiser (training.optim.make_optimizer)."""

    kind: Literal["adamw", "adam", "ranger"] = "adamw"
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = Field(1e-8, gt=0)
    grad_clip: float | None = Field(5.0, gt=0)
    lookahead_k: int = Field(6, ge=1, description="ranger: inner steps between Lookahead syncs")
    lookahead_alpha: float = Field(0.5, gt=0, le=1, description="ranger: step of the slow weights")


class ScheduleConfig(_Strict):
    """The per-step LR schedule (training.optim.lr_factor) and the run's length.

    The length is given one of two ways:

    - ``steps`` (optimiser steps in all, the unit of the public code's iteration counts), with
      ``epoch_steps`` the steps of one epoch (the public code's fixed epoch length, e.g. SGPA's
      8,000; None: one draw per training instance) and ``milestone_steps`` for ``kind: step``:
      the run is the same number of iterations whatever the dataset size;
    - ``epochs`` (the default; an epoch is one draw per training instance, so the number of
      steps grows with the dataset) with ``milestones`` in epochs.
    """

    epochs: int = Field(10, ge=1, description="epochs of one draw per training instance (when steps is not given)")
    steps: int | None = Field(None, ge=1, description="optimiser steps in all (then epochs is derived)")
    epoch_steps: int | None = Field(None, ge=1, description="steps per epoch with steps (None: one draw per instance)")
    kind: Literal["cosine", "onecycle", "constant", "step", "flat_anneal"] = "cosine"
    warmup_steps: int = Field(0, ge=0)
    min_lr_ratio: float = Field(0.01, ge=0, le=1)
    milestones: list[int] = Field(default_factory=list, description="step: epochs done before each factor")
    milestone_steps: list[int] = Field(default_factory=list, description="step: optimiser steps done before each factor")
    factors: list[float] = Field(default_factory=list, description="step: LR factors of the base LR")
    anneal_start: float = Field(0.72, ge=0, le=1, description="flat_anneal: fraction of the steps where cosine starts")

    @model_validator(mode="after")
    def _step_lists(self) -> "ScheduleConfig":
        if self.steps is None and self.epoch_steps is not None:
            raise ValueError("schedule.epoch_steps: only with schedule.steps (the run's length in optimiser steps)")
        # A dumped schedule carries the default epochs beside its steps: only another value conflicts.
        if self.steps is not None and self.epochs != type(self).model_fields["epochs"].default:
            raise ValueError(f"schedule.epochs: give the length as schedule.steps ({self.steps}) or as epochs "
                             f"({self.epochs}), not both")
        if self.milestones and self.milestone_steps:
            raise ValueError("schedule.milestones / schedule.milestone_steps: give the decays in epochs or in steps, "
                             "not both")
        if self.steps is not None and self.milestones:
            raise ValueError("schedule.milestones: a schedule given in steps takes milestone_steps (steps done "
                             f"before each factor), got milestones {self.milestones}")
        marks, key = (self.milestone_steps, "milestone_steps") if self.milestone_steps else (self.milestones, "milestones")
        if self.kind == "step":
            if not marks or len(marks) != len(self.factors):
                raise ValueError(f"schedule.{key} and schedule.factors: kind 'step' needs two lists of one "
                                 f"length >= 1, got {marks} and {self.factors}")
            if any(b <= a for a, b in zip(marks, marks[1:])) or marks[0] < 1:
                unit = "steps" if self.milestone_steps else "epochs"
                raise ValueError(f"schedule.{key}: expected increasing {unit} >= 1, got {marks}")
            if self.steps is not None and marks[-1] >= self.steps:
                raise ValueError(f"schedule.{key}: {marks[-1]} is not before the last of schedule.steps ({self.steps})")
            if any(f <= 0 for f in self.factors):
                raise ValueError(f"schedule.factors: expected positive factors, got {self.factors}")
        elif marks or self.factors:
            raise ValueError(f"schedule.{key} / schedule.factors: only for kind 'step', not {self.kind!r}")
        return self

    def length(self, instance_steps: int) -> tuple[int, int, int]:
        """(steps per epoch, epochs, total steps) for a training set of ``instance_steps`` batches
        per epoch of one draw per instance; the last epoch is shorter when ``steps`` is not a
        multiple of the epoch."""
        if self.steps is None:
            return instance_steps, self.epochs, instance_steps * self.epochs
        per_epoch = min(self.epoch_steps or instance_steps, self.steps)
        return per_epoch, -(-self.steps // per_epoch), self.steps


class LogConfig(_Strict):
    every_steps: int = Field(20, ge=1)
    tensorboard: bool = True
    progress: bool = True


class ValConfig(_Strict):
    every_epochs: int = Field(1, ge=1)
    max_batches: int | None = Field(None, ge=1)


def trainable_block(block: AugmentBlock | list[dict[str, Any]], where: str = "augment") -> AugmentBlock:
    """Check an augment block for training (a list of entries is built first): only the kinds
    training applies to its batches (augment.pipeline.SAMPLE_KINDS); a depth, mask or box step
    would silently do nothing, as the loader reads back-projected points and crops from the
    instance cache. Returns the block."""
    if not isinstance(block, AugmentBlock):
        block = AugmentBlock(block, where)
    for i, step in enumerate(block.pipeline.steps):
        if step.kind == "depth":
            raise ValueError(f"{where}[{i}] ({step.name}): a depth step runs on a source's depth images before "
                             "back-projection: in a training config give the source depth_augment: [...] "
                             "(data.train[]); in a study give the variant its own sources generated with "
                             "output.depth_sensor")
        if step.kind not in SAMPLE_KINDS:
            raise ValueError(f"{where}[{i}] ({step.name}): a {step.kind} step is not applied by training (masks and "
                             f"crop boxes come from the instance cache); allowed kinds: {', '.join(SAMPLE_KINDS)}")
    return block


class TrainConfig(_Strict):
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = Field(None, ge=1, description="torch CPU threads per process (None: torch's default)")
    out_dir: Path = Path("out/runs/default")
    data: DataConfig
    augment: AugmentBlock = Field(default_factory=AugmentBlock)
    model: ModelConfig = Field(default_factory=ModelConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    schedule: ScheduleConfig = Field(default_factory=ScheduleConfig)
    log: LogConfig = Field(default_factory=LogConfig)
    val: ValConfig = Field(default_factory=ValConfig)

    @field_validator("augment")
    @classmethod
    def _augment_trains(cls, block: AugmentBlock) -> AugmentBlock:
        return trainable_block(block)

    @model_validator(mode="after")
    def _data_fits_the_model(self) -> "TrainConfig":
        cls = MODELS[self.model.name]  # the name was checked by ModelConfig
        need = [(cls.needs_rgb and not self.data.with_rgb, "data.with_rgb: true"),
                (cls.needs_intrinsics and not self.data.with_intrinsics, "data.with_intrinsics: true"),
                (cls.needs_prior and self.data.prior is None, "data.prior: {kind: ..., points: ...}"),
                (cls.needs_model_points and self.data.n_model_points == 0, "data.n_model_points > 0")]
        missing = [what for bad, what in need if bad]
        if missing:
            raise ValueError(f"model.name: {self.model.name} needs {', '.join(missing)}")
        for i, step in enumerate(self.augment.pipeline.steps):
            if "rgb" in step.needs and not self.data.with_rgb:
                raise ValueError(f"augment[{i}] ({step.name}): jitters the RGB crops; needs data.with_rgb: true "
                                 f"(a model that reads colour: {', '.join(n for n, c in MODELS.items() if c.needs_rgb)})")
        return self

    def identity(self) -> dict:
        """The parts that must match for a run to resume: everything but where and how
        fast it runs (device, threads, out_dir, workers, cache, logging)."""
        d = self.model_dump(mode="json")
        for key in ("device", "threads", "out_dir", "log"):
            d.pop(key)
        for key in ("num_workers", "extract_workers", "cache_dir"):
            d["data"].pop(key)
        return d


def parse_config(data: Any, source: str = "<config>") -> TrainConfig:
    """Validate a loaded mapping; :class:`ConfigError` names ``source`` and each bad key."""
    return validate_model(TrainConfig, data, source, "training config", "expected a mapping of config blocks")


def select_recipe(data: Any, recipe: str | None, source: str) -> Any:
    """A config file may hold several recipes of one model (``configs/models/``)::

        default_recipe: cpu          # optional; else "cpu"
        <shared blocks>              # optional, e.g. data: ..., merged under every recipe
        recipes:
          gpu: {...}                 # the published recipe
          cpu: {...}                 # a recipe that trains on a CPU

    Returns the chosen recipe's mapping: the shared blocks deep-merged with it (the recipe
    wins). A file without ``recipes`` is returned as it is (and takes no ``recipe``)."""
    if not isinstance(data, dict) or "recipes" not in data:
        if recipe is not None:
            raise ConfigError(f"{source}: --recipe {recipe}: this config has no 'recipes' block")
        return data
    shared = {k: v for k, v in data.items() if k not in ("recipes", "default_recipe")}
    recipes = data["recipes"]
    if not isinstance(recipes, dict) or not recipes:
        raise ConfigError(f"{source}: recipes: expected a mapping of recipe name -> config blocks")
    name = recipe or data.get("default_recipe", "cpu")
    if name not in recipes:
        raise ConfigError(f"{source}: recipes.{name}: unknown recipe; expected one of {sorted(recipes)}")
    chosen = dict(recipes[name] or {})
    chosen.pop("reference", None)  # what the recipe follows (RecipeReference): read by recipe_summary
    return deep_merge(shared, chosen)


class RecipeReference(_Strict):
    """A recipe's ``reference:`` block: the published figure it follows, in the paper's or the
    public code's units (``steps``: optimiser iterations in all; None where none was published)."""

    batch: int | None = Field(None, ge=1)
    steps: int | None = Field(None, ge=1, description="published iterations in all (None: not published)")
    figure: str = Field(min_length=1, description="the published figure in words, e.g. '15 epochs x 8,000 iterations'")
    source: str = Field(min_length=1, description="where it is published (paper section, repository file)")


def recipe_summary(path: str | Path, name: str, instances: int | None = None) -> dict:
    """What recipe ``name`` of a model config file runs, in the papers' units: batch, total
    optimiser steps (None for a recipe given in epochs of one draw per instance unless the
    training ``instances`` are given), the steps per epoch, and its ``reference`` block
    (:class:`RecipeReference`). Validates the recipe as :func:`load_config` does."""
    data = read_yaml(path, "training config")
    cfg = parse_config(select_recipe(data, name, str(path)), f"{path} (recipe {name})")
    raw = ((data.get("recipes") or {}).get(name) or {}).get("reference")
    ref = validate_model(RecipeReference, raw, f"{path} (recipe {name}): reference", "recipe reference",
                         "expected {batch, steps, figure, source}") if raw is not None else None
    s, bs = cfg.schedule, cfg.data.batch_size
    if s.steps is not None and s.epoch_steps is None and instances is None:
        per_epoch, epochs, total = None, None, s.steps  # an epoch is one pass: its length is the data's
    elif s.steps is not None or instances is not None:
        per_epoch, epochs, total = s.length((instances or 0) // bs)
    else:
        per_epoch, epochs, total = None, s.epochs, None
    return {"recipe": name, "batch": bs, "total_steps": total, "epoch_steps": per_epoch, "epochs": epochs,
            "samples": None if total is None else total * bs,
            "milestone_steps": list(s.milestone_steps) or None, "schedule": s.kind,
            "published": None if ref is None else ref.model_dump()}


def recipe_names(path: str | Path) -> list[str]:
    """The recipe names of a config file (``[]`` for a plain config)."""
    data = read_yaml(path, "training config")
    return sorted(data["recipes"]) if isinstance(data, dict) and isinstance(data.get("recipes"), dict) else []


def load_config(path: str | Path, recipe: str | None = None) -> TrainConfig:
    """Read and validate a YAML training config (``recipe``: which of its recipes, see
    :func:`select_recipe`)."""
    data = read_yaml(path, "training config")
    source = str(path) if recipe is None and not (isinstance(data, dict) and "recipes" in data) else \
        f"{path} (recipe {recipe or data.get('default_recipe', 'cpu')})"
    return parse_config(select_recipe(data, recipe, str(path)), source)


def first_difference(a, b, prefix: str = "") -> str | None:
    """Dotted key of the first difference between two JSON-like values (e.g. two
    :meth:`TrainConfig.identity` dicts), or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = first_difference(a.get(k), b.get(k), f"{prefix}{k}.")
            if d:
                return d
        return None
    return None if a == b else prefix.rstrip(".") or "<config>"
