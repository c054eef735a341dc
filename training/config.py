"""The validated training configuration (``nocsforge train --config FILE``).

A YAML file with the blocks below; every key is checked (unknown keys are refused, so a typo
fails loudly) and an error names the file and the dotted key. Paths are relative to the
working directory. Example: ``configs/quick.yaml``.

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
augment: []                  # the augment.pipeline block (list of dicts); [] = none
model: {name: baseline, params: {}}   # a key of training.models.MODELS and its Config
optim: {lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 5.0}
schedule: {epochs: 10, kind: cosine, warmup_steps: 0}           # cosine | onecycle | constant
log: {every_steps: 20, tensorboard: true, progress: true}
val: {every_epochs: 1}
```
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from nocsforge.errors import ConfigError, format_validation_error, read_yaml
from training.data_config import SourceConfig
from training.models import MODELS


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DataConfig(_Strict):
    train: list[SourceConfig] = Field(min_length=1)
    val: list[SourceConfig] = Field(default_factory=list)
    n_points: int = Field(1024, ge=16)
    n_model_points: int = Field(1024, ge=0, description="model surface points per sample (shape augmentation)")
    batch_size: int = Field(32, ge=1)
    num_workers: int = Field(0, ge=0, description="DataLoader worker processes")
    extract_workers: int = Field(0, ge=0, description="processes for the one-off frame extraction")
    cache_dir: Path | None = None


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
            bad = "; ".join(f"params.{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
            raise ValueError(f"{self.name} {bad}") from None
        return self


class OptimConfig(_Strict):
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float | None = Field(5.0, gt=0)


class ScheduleConfig(_Strict):
    epochs: int = Field(10, ge=1)
    kind: Literal["cosine", "onecycle", "constant"] = "cosine"
    warmup_steps: int = Field(0, ge=0)
    min_lr_ratio: float = Field(0.01, ge=0, le=1)


class LogConfig(_Strict):
    every_steps: int = Field(20, ge=1)
    tensorboard: bool = True
    progress: bool = True


class ValConfig(_Strict):
    every_epochs: int = Field(1, ge=1)
    max_batches: int | None = Field(None, ge=1)


class TrainConfig(_Strict):
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = Field(None, ge=1, description="torch CPU threads per process (None: torch's default)")
    out_dir: Path = Path("out/runs/default")
    data: DataConfig
    augment: list[dict[str, Any]] = Field(default_factory=list)
    model: ModelConfig = Field(default_factory=ModelConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    schedule: ScheduleConfig = Field(default_factory=ScheduleConfig)
    log: LogConfig = Field(default_factory=LogConfig)
    val: ValConfig = Field(default_factory=ValConfig)

    @field_validator("augment")
    @classmethod
    def _augment_builds(cls, block: list[dict[str, Any]]) -> list[dict[str, Any]]:
        from augment.pipeline import build_pipeline  # the augment engineer's validator

        build_pipeline(block)
        return block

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
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of config blocks, got {type(data).__name__}")
    try:
        return TrainConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, TrainConfig, source, "training config")) from None


def load_config(path: str | Path) -> TrainConfig:
    """Read and validate a YAML training config."""
    data = read_yaml(path, "training config")
    return parse_config(data, str(path))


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
