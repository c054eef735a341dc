"""``nocsforge audit --config FILE``: an augmentation audit — augmentation variants x seeds,
each trained, evaluated on every target domain, and compared with a baseline variant.

```yaml
name: my_audit
out: out/audits/my_audit          # runs/<variant>/seed<k>/, report.{md,html}, *.csv, results.json
cache_dir: null                   # extraction cache shared by every run (default OUT/cache)
sources:                          # training data: dataset folders or generate blocks
  - {generate: {scene: scenes/default.yaml, out: out/data/src, frames: 500, val_frames: 100, seed: 0}, split: train}
  # - {layout: nocsforge, root: out/quick, split: train, weight: 1}
targets:                          # name -> evaluation data
  source_val: {generate: {scene: scenes/default.yaml, out: out/data/src, frames: 500, val_frames: 100, seed: 0}, split: val}
  real: {layout: real275, root: data/REAL275, split: test}
variants:                         # name -> augment block (training.config), optional own training data
  none: {augment: []}
  linear: {label: "+linear shape", augment: [{name: box_scale, p: 0.3}]}
  sensor: {label: "+depth sensor", augment: [], sources: [...]}
baseline: none                    # default: the first variant
gap_reference: source_val         # optional: the target that is the source's own validation
seeds: [0, 1, 2]                  # >= 3 for an audit; 1-2 run with a warning (smoke runs)
jobs: 1                           # training processes at once (1 torch thread each is best on CPU)
train: {threads: 1, data: {n_points: 512, batch_size: 32}, model: {...}, optim: {...}, schedule: {epochs: 30}}
predict: {seed: 0, min_pixels: 32, pose_source: direct}
iou_methods: [aligned, legacy]    # the first one gates the pose metrics (aligned = corrected IoU)
metrics: [IoU50, IoU75, legacy/IoU50, legacy/IoU75, 5deg2cm, 5deg5cm, 10deg5cm]
confidence: 0.95
```

Every key is checked (``extra="forbid"``); an error names the file and the dotted key. Paths
are relative to the working directory (run from the repository root). A
``generate`` block makes its dataset with datagen (``nocsforge generate``: skipped when the
folder is complete, resumed when partial); ``overrides`` are merged into the scene file first,
so two datasets can differ in exactly one setting (e.g. ``output.depth_sensor``) with the same
seed, hence the same frames.

Runs: each (variant, seed) trains with training.train (skipped when ``run.json`` says it
finished with the same config; an interrupted run resumes from its checkpoint), then predicts
every target with ground-truth detections (the oracle setting of training.predict: pose and
size are measured, not detection) and evaluates with training.evaluate (NOCS / SPD protocol).
The extraction cache is shared by all runs, targets are read and their points drawn once per
audit and reused by every run; evaluations are skipped when their stamp (checkpoint bytes,
data, prediction settings) matches.

Variants' augment blocks run in training.train on point batches (after back-projection), so
only sample steps are accepted (shape: FS-Net box scaling, Chen et al. CVPR 2021; GPV-Pose box
cage, Di et al. CVPR 2022; RBP-Pose cubic warp, Zhang et al. ECCV 2022; pose, jitter, outliers,
dropout, canonicalize_symmetric). A depth-sensor variant is a variant with its own ``sources``:
the same scene and seed generated with ``output.depth_sensor``, so only the depth differs.

Statistics: for every metric and class, the spread over seeds and, for each variant, the
paired difference to the baseline over seeds (a seed fixes the initialisation and the
sampler and augmentation streams; every run sees the same target points): mean, std, and a
``confidence`` t interval (scipy.stats.t); "significant" only when the interval excludes 0.
Published gains from augmentation are about 2 points (Query6DoF, REAL275 5deg2cm, see
shared/reference/evaluation.md): that is why there are seeds.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import pickle
import re
import shutil
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from scipy import stats as scipy_stats

from nocsforge.categories import CATEGORY_NAMES
from nocsforge.errors import format_validation_error
from training.config import ConfigError, LogConfig, ModelConfig, OptimConfig, ScheduleConfig, TrainConfig, parse_config
from training.data_config import DepthMode, Layout, SourceConfig
from training.metrics import IOU_METHODS, METRICS
from training.report import (Report, curves_figure, heatmap_figure, mean_std, pct, seed_points_figure,
                             signed_interval, write_csv, write_json)

CLASSES = tuple(CATEGORY_NAMES) + ("mean",)
DEFAULT_METRICS = ("IoU50", "IoU75", "legacy/IoU50", "legacy/IoU75", "5deg2cm", "5deg5cm", "10deg5cm")
TRAIN_DATA_KEYS = ("n_points", "n_model_points", "batch_size", "num_workers", "extract_workers")
MIN_GAP = 0.01  # a baseline drop below 1 AP point has no "share closed"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")  # variant / target names are folder names
Log = Callable[[str], None]


class AuditError(ValueError):
    """A study that cannot run as configured (the message says why and what to do)."""


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ============================================================================ configuration

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``: mappings recursively, anything else replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class GenerateSpec(_Strict):
    """A dataset made by datagen: ``nocsforge generate --scene SCENE --out OUT --frames N
    --val-frames V --seed S`` with ``overrides`` merged into the scene file."""

    scene: Path
    out: Path
    frames: int = Field(ge=1)
    val_frames: int | None = Field(None, ge=0)
    seed: int = Field(0, ge=0)
    overrides: dict[str, Any] = Field(default_factory=dict)
    workers: int = Field(1, ge=1, description="generation processes (not part of the data's identity)")

    @model_validator(mode="after")
    def _scene_validates(self) -> "GenerateSpec":
        self.scene_config()  # a bad scene or override fails at load time
        if self.val_frames is not None and self.val_frames > self.frames:
            raise ValueError(f"val_frames ({self.val_frames}) must not exceed frames ({self.frames})")
        return self

    def scene_config(self):
        from datagen.config import ConfigError as SceneError, scene_from_dict

        if not self.scene.is_file():
            raise ValueError(f"scene file {self.scene} does not exist")
        try:
            data = yaml.safe_load(self.scene.read_text()) or {}
        except yaml.YAMLError as err:
            raise ValueError(f"{self.scene}: not valid YAML: {err}") from None
        try:
            return scene_from_dict(deep_merge(data, self.overrides), f"{self.scene} + overrides")
        except SceneError as err:
            raise ValueError(str(err)) from None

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
            raise ValueError("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())) from None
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
        for spec in self.metrics:
            method = parse_metric(spec)[0]
            if method is not None and method not in self.iou_methods:
                raise ValueError(f"metrics: {spec!r} needs IoU method {method!r} in iou_methods {self.iou_methods}")
        return self

    @property
    def primary_iou(self) -> str:
        return self.iou_methods[0]

    @property
    def cache(self) -> Path:
        return self.cache_dir if self.cache_dir is not None else self.out / "cache"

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
    augment: list[dict[str, Any]] = Field(default_factory=list)
    sources: list[DataSpec] | None = Field(None, min_length=1, description="this variant's training data")

    @field_validator("augment")
    @classmethod
    def _trainable_steps(cls, block: list[dict[str, Any]]) -> list[dict[str, Any]]:
        from augment.pipeline import SAMPLE_KINDS, build_pipeline

        pipe = build_pipeline(block, where="augment")
        for i, step in enumerate(pipe.steps):
            if step.kind not in SAMPLE_KINDS:
                # training.train applies the sample steps to point batches only; a depth, mask or
                # box step would silently do nothing there.
                raise ValueError(f"augment[{i}] ({step.name}): a {step.kind} step is not applied by training "
                                 "(the loader gives point clouds); for sensor depth give the variant its own "
                                 "'sources' generated with output.depth_sensor")
        return block


class AuditConfig(StudyConfig):
    targets: dict[str, DataSpec] = Field(min_length=1)
    variants: dict[str, VariantConfig] = Field(min_length=1)
    baseline: str | None = None
    gap_reference: str | None = None

    @model_validator(mode="after")
    def _names(self) -> "AuditConfig":
        for what, names in (("variants", self.variants), ("targets", self.targets)):
            for n in names:
                if not _NAME.match(n):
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


def validate_study(model: type[StudyConfig], data: Any, source: str) -> StudyConfig:
    """Validate a loaded mapping as ``model`` and every run's training config; errors name
    ``source`` and the dotted key. Fewer than 3 seeds warn (allowed for smoke runs)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of study keys, got {type(data).__name__}")
    try:
        cfg = model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, model, source, f"{model.__name__}")) from None
    for name, sources, augment in training_setups(cfg):
        train_config(cfg, sources, augment, cfg.seeds[0], cfg.out / "check", f"{source}: {name}")
    check_generate_outs(cfg, source)
    if len(cfg.seeds) < 3:
        warnings.warn(f"{source}: seeds {cfg.seeds}: fewer than 3 seeds give no usable spread "
                      "(fine for a smoke run, not for conclusions)", UserWarning, stacklevel=2)
    return cfg


def load_audit_config(path: str | Path) -> AuditConfig:
    """Read and validate an audit YAML (see the module docstring)."""
    return validate_study(AuditConfig, _read_yaml(path), str(path))


def _read_yaml(path: str | Path) -> Any:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None


def training_setups(cfg: StudyConfig) -> list[tuple[str, list[DataSpec], list[dict]]]:
    """(name, training data, augment block) of each distinct training setup of a study."""
    if isinstance(cfg, AuditConfig):
        return [(f"variants.{n}", v.sources or cfg.sources, v.augment) for n, v in cfg.variants.items()]
    return [("training", cfg.sources, getattr(cfg, "augment", []))]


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


def train_config(cfg: StudyConfig, sources: Sequence[DataSpec], augment: list[dict], seed: int, run_dir: Path,
                 where: str) -> TrainConfig:
    """The training.config.TrainConfig of one run (validated; errors name ``where``)."""
    t = cfg.train
    data = {"train": [s.source().model_dump(mode="json") for s in sources], "val": [],
            "cache_dir": str(cfg.cache), **t.data}
    d = {"seed": seed, "device": t.device, "threads": t.threads, "out_dir": str(run_dir), "data": data,
         "augment": augment, "model": t.model.model_dump(mode="json"), "optim": t.optim.model_dump(mode="json"),
         "schedule": t.schedule.model_dump(mode="json"), "log": t.log.model_dump(mode="json")}
    tc = parse_config(d, where)
    from augment.pipeline import build_pipeline

    if tc.data.n_model_points == 0 and build_pipeline(augment).of_kind("shape"):
        raise ConfigError(f"{where}: shape augmentation needs model points: set train.data.n_model_points > 0")
    return tc


# ============================================================================ data

def ensure_data(cfg: StudyConfig, log: Log = _stderr) -> None:
    """Generate every dataset of a ``generate`` block once (skipped when complete, resumed
    when partial) and check that every ``root`` exists."""
    from datagen.generate import generate

    done: set[Path] = set()
    for key, spec in all_data(cfg):
        if spec.generate is None:
            if not Path(spec.root).exists():
                raise AuditError(f"{key}.root: {spec.root} does not exist")
            continue
        g = spec.generate
        if g.out.resolve() in done:
            continue
        done.add(g.out.resolve())
        if generated_complete(g):
            continue
        log(f"[study] generating {g.out} ({g.frames} frames, scene {g.scene}, seed {g.seed}) for {key}")
        t0 = time.perf_counter()
        # One asset cache for all of a study's datasets (keyed by content): the sensor-depth copy
        # of a training set does not rebuild its backgrounds.
        summary = generate(g.scene_config(), g.out, frames=g.frames, seed=g.seed, workers=g.workers,
                           val_frames=g.val_frames, progress=False, preview=False, cache_dir=str(cfg.cache / "datagen"),
                           log=log)
        if summary.written == 0 and summary.already_done == 0:
            raise AuditError(f"{key}.generate: no frame of {g.out} could be made; see the skip reasons above")
        log(f"[study] {g.out}: {summary.written} frames in {time.perf_counter() - t0:.0f} s")


def generated_complete(g: GenerateSpec) -> bool:
    """Whether ``g.out`` holds the finished dataset of ``g``: manifest status complete, with the
    same scene (after overrides), seed and frame counts. Anything else goes to datagen, which
    resumes a partial dataset and refuses a folder made with other settings."""
    path = g.out / "manifest.json"
    if not path.is_file():
        return False
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError:
        return False
    n_val = g.val_frames if g.val_frames is not None else int(round(g.frames * g.scene_config().output.val_fraction))
    want = {"train": g.frames - n_val, "val": n_val}
    from datagen.config import scene_to_dict

    return (m.get("status") == "complete" and m.get("seed") == g.seed and m.get("scene") == scene_to_dict(g.scene_config())
            and all(m.get("splits", {}).get(s, {}).get("frames_requested") == n for s, n in want.items()))


def data_stamp(spec: DataSpec) -> str:
    """A digest naming a split's data: its location and, for nocsforge data, the manifest."""
    manifest = Path(spec.data_root) / "manifest.json"
    ident = {"source": spec.source().model_dump(mode="json", exclude={"weight"}),
             "root": str(Path(spec.data_root).resolve()),
             "manifest": hashlib.sha256(manifest.read_bytes()).hexdigest() if manifest.is_file() else None}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ============================================================================ targets

@dataclass
class PreparedTarget:
    """A target split read once: per frame the NOCS results dict without predictions
    (``image_path``, ``gt_*``, ``pred_class_ids``, ``pred_bboxes``), and the samples of all kept
    instances collated in one batch (``frame_of`` (K,): their frame)."""

    name: str
    frames: list[dict]
    batch: dict | None
    frame_of: np.ndarray


def prepare_target(name: str, spec: DataSpec, *, n_points: int, seed: int = 0, min_pixels: int = 32,
                   cache_dir: Path | None = None) -> PreparedTarget:
    """Read ``spec``'s frames and draw their points exactly as training.predict.predict_split
    does (frame i: ``default_rng([seed, i])``, instances with >= ``min_pixels`` valid depth
    pixels, no box filter), so every run of a study sees the same inputs and a results file
    equals the one ``nocsforge predict`` writes."""
    from nocsforge.geometry import make_RT
    from training.datasets import collate
    from training.instances import extract_instances, make_sample
    from training.predict import NO_BOX_LIMIT
    from training.readers import open_dataset

    src = spec.source()
    index = open_dataset(src.root, src.layout, src.split, depth=src.depth, cache_dir=cache_dir,
                         max_frames=src.max_frames)
    if len(index) == 0:
        raise AuditError(f"target {name!r}: {src.root} has no frames in split {src.split!r}")
    frames, samples, owner = [], [], []
    for i in range(len(index)):
        frame = index.read(i, rgb=False)
        labels = frame.instances
        kept = extract_instances(frame, min_pixels=min_pixels, max_box_width=NO_BOX_LIMIT, max_box_height=NO_BOX_LIMIT)
        rng = np.random.default_rng([seed, i])
        samples += [make_sample(inst, frame.frame_id, n_points, rng) for inst in kept.instances]
        owner += [i] * len(kept.instances)
        frames.append({
            "image_path": frame.frame_id,
            "gt_class_ids": np.array([lab.cls_id for lab in labels], np.int32),
            "gt_bboxes": np.array([lab.bbox for lab in labels], np.int32).reshape(-1, 4),
            "gt_RTs": np.array([make_RT(lab.R, lab.t, lab.s) for lab in labels], np.float64).reshape(-1, 4, 4),
            "gt_scales": np.array([lab.nocs_extents for lab in labels], np.float64).reshape(-1, 3),
            "gt_handle_visibility": np.array([int(lab.handle_visible) for lab in labels], np.int32),
            "pred_class_ids": np.array([x.label.cls_id for x in kept.instances], np.int32),
            "pred_bboxes": np.array([x.label.bbox for x in kept.instances], np.int32).reshape(-1, 4),
        })
    return PreparedTarget(name, frames, collate(samples) if samples else None, np.array(owner, np.int64))


def predict_prepared(model, target: PreparedTarget, *, device: str = "cpu", batch_size: int = 256,
                     pose_source: str = "direct") -> list[dict]:
    """NOCS results dicts (training.predict format, score 1 per prediction) of ``model`` on a
    prepared target; instances are independent, so they are batched across frames."""
    import torch

    from nocsforge.geometry import umeyama
    from training.datasets import to_device
    from training.train import nocs_poses, resolve_device

    dev = resolve_device(device)
    model = model.to(dev).eval()
    K = len(target.frame_of)
    R = np.zeros((K, 3, 3))
    t = np.zeros((K, 3))
    size = np.zeros((K, 3))
    for a in range(0, K, batch_size):
        chunk = {k: (v[a:a + batch_size]) for k, v in target.batch.items()}
        with torch.no_grad():
            out = model(to_device(chunk, dev))
        r, tt, s = (out[k].double().cpu().numpy() for k in ("R", "t", "size"))
        if pose_source == "nocs":
            if "nocs" not in out:
                raise AuditError("predict.pose_source nocs needs a model with a NOCS head (model.params.nocs_head: true)")
            nocs, points = out["nocs"].double().cpu().numpy(), chunk["points"].double().numpy()
            for k in range(len(r)):
                s_k, r[k], tt[k] = umeyama(nocs[k], points[k])
                s[k] *= s_k / np.linalg.norm(s[k])  # the fitted scale, the size head's aspect
        R[a:a + len(r)], t[a:a + len(r)], size[a:a + len(r)] = r, tt, s
    RTs, scales = nocs_poses(R, t, size)
    results = []
    for i, fr in enumerate(target.frames):
        sel = target.frame_of == i
        results.append({**fr, "pred_RTs": RTs[sel].reshape(-1, 4, 4), "pred_scales": scales[sel].reshape(-1, 3),
                        "pred_scores": np.ones(int(sel.sum()))})
    return results


# ============================================================================ runs

@dataclass
class RunSpec:
    """One trained model of a study: its training config (None for a given checkpoint)."""

    variant: str
    seed: int
    run_dir: Path
    train_config: TrainConfig | None = None
    checkpoint: Path | None = None

    @property
    def checkpoint_path(self) -> Path:
        return self.checkpoint if self.checkpoint is not None else self.run_dir / "checkpoint.pt"


@dataclass
class RunRecord:
    variant: str
    seed: int
    run_dir: Path
    status: str  # trained | reused | given
    train_summary: dict = field(default_factory=dict)
    evals: dict[str, dict] = field(default_factory=dict)  # target -> training.evaluate summary


def plan_audit_runs(cfg: AuditConfig) -> list[RunSpec]:
    runs = []
    for name, v in cfg.variants.items():
        for seed in cfg.seeds:
            run_dir = cfg.out / "runs" / name / f"seed{seed}"
            runs.append(RunSpec(name, seed, run_dir, train_config(cfg, v.sources or cfg.sources, v.augment, seed,
                                                                  run_dir, f"variants.{name}")))
    return runs


def warm_cache(cfg: TrainConfig) -> None:
    """Extract a run's training instances into the shared cache and sample its model points
    (what the first epoch of every run would otherwise do, in each process at once)."""
    from training.train import build_datasets

    train_set = build_datasets(cfg, with_val=False)[0]
    n = cfg.data.n_model_points
    if n:
        for part in train_set.datasets:
            ids = {part.frame_instances(f).instances[j].label.model_id for f, j in part.items}
            for model_id in sorted(ids):
                part.index.model_points(model_id, n)


def _train_job(cfg_json: str) -> dict:
    from training.train import train

    return train(TrainConfig.model_validate_json(cfg_json))


def train_runs(runs: Sequence[RunSpec], jobs: int = 1, log: Log = _stderr) -> dict[tuple[str, int], str]:
    """Train every run that has not finished (``run.json`` with the same config identity);
    returns (variant, seed) -> trained | reused | given. A run dir holding another config is
    an error. ``jobs`` > 1 trains in that many spawned processes."""
    from training.train import first_difference

    status: dict[tuple[str, int], str] = {}
    todo = []
    for r in runs:
        if r.train_config is None:
            if not r.checkpoint_path.is_file():
                raise AuditError(f"checkpoint {r.checkpoint_path} does not exist")
            status[(r.variant, r.seed)] = "given"
            continue
        stamp = r.run_dir / "run.json"
        ident = r.train_config.identity()
        if stamp.is_file():
            old = json.loads(stamp.read_text())
            diff = first_difference(old.get("identity"), ident)
            if diff:
                raise AuditError(f"{r.run_dir} holds a finished run with another config (first difference at "
                                 f"{diff!r}); delete that folder to retrain it, or use another 'out'")
            if r.checkpoint_path.is_file():
                status[(r.variant, r.seed)] = "reused"
                continue
        todo.append(r)
    if not todo:
        return status
    # Fill the extraction cache once per distinct training data, before any run starts.
    warmed: set[str] = set()
    for r in todo:
        key = json.dumps(r.train_config.data.model_dump(mode="json"), sort_keys=True)
        if key not in warmed:
            warmed.add(key)
            log(f"[study] extracting training instances of {[str(s.root) for s in r.train_config.data.train]}")
            warm_cache(r.train_config)
    t0 = time.perf_counter()

    def finished(k: int, r: RunSpec, summary: dict) -> None:
        write_json(r.run_dir / "run.json", {"identity": r.train_config.identity(), "summary": summary,
                                            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        status[(r.variant, r.seed)] = "trained"
        left = (time.perf_counter() - t0) / (k + 1) * (len(todo) - k - 1)
        log(f"[study] trained {r.variant} seed {r.seed} ({k + 1}/{len(todo)}) in {summary.get('wall_s', 0):.0f} s; "
            f"about {left / 60:.0f} min of training left")

    if jobs <= 1:
        from training.train import train

        for k, r in enumerate(todo):
            log(f"[study] training {r.variant} seed {r.seed} -> {r.run_dir}")
            finished(k, r, train(r.train_config))
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
            futures = [(r, pool.submit(_train_job, r.train_config.model_dump_json())) for r in todo]
            for k, (r, fut) in enumerate(futures):
                finished(k, r, fut.result())
    return status


def evaluate_runs(cfg: StudyConfig, runs: Sequence[RunSpec], targets: dict[str, DataSpec],
                  status: dict[tuple[str, int], str], log: Log = _stderr) -> list[RunRecord]:
    """Predict and evaluate every run on every target (skipped when ``eval.json`` matches);
    targets are prepared once and shared by all runs."""
    from training.evaluate import evaluate, frame_from_dict
    from training.train import load_checkpoint_model

    prepared: dict[tuple, PreparedTarget] = {}
    records = []
    for r in runs:
        ckpt = r.checkpoint_path
        rec = RunRecord(r.variant, r.seed, r.run_dir, status[(r.variant, r.seed)])
        if (r.run_dir / "run.json").is_file():
            rec.train_summary = json.loads((r.run_dir / "run.json").read_text()).get("summary", {})
        model = train_cfg = None
        digest = file_digest(ckpt)
        for name, spec in targets.items():
            edir = r.run_dir / "eval" / name
            if model is None:
                model, train_cfg = load_checkpoint_model(ckpt, "cpu")
            n_points = cfg.predict.n_points or int(train_cfg["data"]["n_points"])
            stamp = {"checkpoint_sha256": digest, "data": data_stamp(spec), "n_points": n_points,
                     "predict": cfg.predict.model_dump(mode="json"), "iou_methods": list(cfg.iou_methods)}
            if (edir / "eval.json").is_file() and (edir / "metrics.json").is_file():
                if json.loads((edir / "eval.json").read_text()) == stamp:
                    rec.evals[name] = json.loads((edir / "metrics.json").read_text())
                    continue
            key = (name, n_points, cfg.predict.seed, cfg.predict.min_pixels)
            if key not in prepared:
                log(f"[study] reading target {name} ({spec.describe()})")
                prepared[key] = prepare_target(name, spec, n_points=n_points, seed=cfg.predict.seed,
                                               min_pixels=cfg.predict.min_pixels, cache_dir=cfg.cache)
            target = prepared[key]
            if target.batch is None:
                raise AuditError(f"target {name!r}: no instance has >= {cfg.predict.min_pixels} valid depth pixels")
            results = predict_prepared(model, target, device=cfg.train.device, batch_size=cfg.predict.batch_size,
                                       pose_source=cfg.predict.pose_source)
            if edir.exists():
                shutil.rmtree(edir)
            edir.mkdir(parents=True)
            (edir / f"results_{name}.pkl").write_bytes(pickle.dumps(results, protocol=4))
            frames = [frame_from_dict(d, f"{name}:{d['image_path']}") for d in results]
            rec.evals[name] = evaluate(frames, edir, cfg.iou_methods)
            write_json(edir / "eval.json", stamp)
            log(f"[study] evaluated {r.variant} seed {r.seed} on {name}")
        records.append(rec)
    return records


# ============================================================================ statistics

def spread(values: Sequence[float]) -> dict:
    """n, mean, std (ddof 1; None below 2 values), min, max of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    return {"n": int(len(v)), "mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else None,
            "min": float(v.min()), "max": float(v.max())}


def paired_stats(baseline: Sequence[float], variant: Sequence[float], confidence: float = 0.95) -> dict:
    """The paired difference ``variant - baseline`` over seeds (element k of both = seed k).

    Returns n (pairs with both values finite), mean, std (ddof 1), sem = std / sqrt(n), the
    two-sided ``confidence`` t interval ``mean -+ t_{(1+c)/2, n-1} sem`` (scipy.stats.t),
    and ``significant`` = the interval excludes 0. Below 2 pairs std and the interval are
    None and nothing is significant.
    """
    a, b = np.asarray(baseline, float), np.asarray(variant, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired_stats: need two 1-D sequences of one length (one value per seed), got "
                         f"shapes {a.shape} and {b.shape}")
    d = (b - a)[np.isfinite(a) & np.isfinite(b)]
    n = len(d)
    out = {"n": n, "mean": float(d.mean()) if n else None, "std": None, "sem": None, "t_crit": None,
           "ci_low": None, "ci_high": None, "confidence": confidence, "significant": False}
    if n >= 2:
        sd = float(d.std(ddof=1))
        sem = sd / math.sqrt(n)
        tc = float(scipy_stats.t.ppf(0.5 + confidence / 2, n - 1))
        lo, hi = out["mean"] - tc * sem, out["mean"] + tc * sem
        out.update(std=sd, sem=sem, t_crit=tc, ci_low=lo, ci_high=hi, significant=bool(lo > 0 or hi < 0))
    return out


# ============================================================================ tables

def metric_rows(records: Sequence[RunRecord]) -> list[dict]:
    """Every AP of every run: variant, seed, target, iou_method, metric, class, ap."""
    rows = []
    for rec in records:
        for target, summ in rec.evals.items():
            for method in summ["iou_methods"]:
                for metric, per_class in summ["methods"][method]["metrics"].items():
                    for cls in CLASSES:
                        rows.append({"variant": rec.variant, "seed": rec.seed, "target": target, "iou_method": method,
                                     "metric": metric, "class": cls, "ap": per_class.get(cls)})
    return rows


def curve_rows(records: Sequence[RunRecord]) -> list[dict]:
    """Every AP-versus-threshold point: variant, seed, target, iou_method, curve, threshold, class, ap."""
    rows = []
    for rec in records:
        for target, summ in rec.evals.items():
            for method in summ["iou_methods"]:
                for curve, c in summ["methods"][method]["curves"].items():
                    for cls in CLASSES:
                        for x, ap in zip(c["thresholds"], c["ap"][cls]):
                            rows.append({"variant": rec.variant, "seed": rec.seed, "target": target,
                                         "iou_method": method, "curve": curve, "threshold": x, "class": cls, "ap": ap})
    return rows


class Table:
    """AP lookup: ``table.values(variant, target, method, metric, cls, seeds)`` -> list (NaN where missing)."""

    def __init__(self, rows: Sequence[dict]):
        self.ap = {(r["variant"], r["target"], r["iou_method"], r["metric"], r["class"], r["seed"]):
                   (np.nan if r["ap"] is None else float(r["ap"])) for r in rows}

    def values(self, variant, target, method, metric, cls, seeds) -> list[float]:
        return [self.ap.get((variant, target, method, metric, cls, s), np.nan) for s in seeds]


def summary_rows(table: Table, variants, targets, methods, seeds) -> list[dict]:
    rows = []
    for v in variants:
        for tg in targets:
            for m in methods:
                for metric in METRICS:
                    for cls in CLASSES:
                        rows.append({"variant": v, "target": tg, "iou_method": m, "metric": metric, "class": cls,
                                     **spread(table.values(v, tg, m, metric, cls, seeds))})
    return rows


def delta_rows(table: Table, baseline: str, variants, targets, methods, seeds, confidence: float) -> list[dict]:
    rows = []
    for v in variants:
        if v == baseline:
            continue
        for tg in targets:
            for m in methods:
                for metric in METRICS:
                    for cls in CLASSES:
                        b = table.values(baseline, tg, m, metric, cls, seeds)
                        x = table.values(v, tg, m, metric, cls, seeds)
                        rows.append({"variant": v, "baseline": baseline, "target": tg, "iou_method": m, "metric": metric,
                                     "class": cls, "baseline_mean": spread(b)["mean"], "variant_mean": spread(x)["mean"],
                                     **paired_stats(b, x, confidence)})
    return rows


def gap_rows(table: Table, reference: str, baseline: str, variants, targets, methods, seeds,
             confidence: float) -> list[dict]:
    """Per variant and target other than ``reference``: the drop reference - target (paired
    over seeds) and the share of the baseline's drop that the variant's target gain closes."""
    rows = []
    for tg in targets:
        if tg == reference:
            continue
        for m in methods:
            for metric in METRICS:
                for cls in CLASSES:
                    ref_b = spread(table.values(baseline, reference, m, metric, cls, seeds))["mean"]
                    tgt_b = spread(table.values(baseline, tg, m, metric, cls, seeds))["mean"]
                    base_gap = None if ref_b is None or tgt_b is None else ref_b - tgt_b
                    for v in variants:
                        ref = table.values(v, reference, m, metric, cls, seeds)
                        tgt = table.values(v, tg, m, metric, cls, seeds)
                        drop = paired_stats(tgt, ref, confidence)
                        tgt_v = spread(tgt)["mean"]
                        # A share of a gap below MIN_GAP (1 AP point) would be noise over noise.
                        closed = (None if base_gap is None or tgt_v is None or base_gap < MIN_GAP
                                  else (tgt_v - tgt_b) / base_gap)
                        rows.append({"variant": v, "reference": reference, "target": tg, "iou_method": m,
                                     "metric": metric, "class": cls, "reference_mean": spread(ref)["mean"],
                                     "target_mean": tgt_v, "baseline_gap": base_gap, "gap_closed": closed,
                                     **{f"drop_{k}": x for k, x in drop.items()}})
    return rows


def mean_curves(records: Sequence[RunRecord], group: Callable[[RunRecord], str], target: str, method: str):
    """{curve: (thresholds, {group: (mean over runs, std over runs) of the class-mean AP})}."""
    out: dict[str, tuple[np.ndarray, dict]] = {}
    for curve in ("iou", "degrees", "cm"):
        by: dict[str, list] = {}
        x = None
        for rec in records:
            if target not in rec.evals:
                continue
            c = rec.evals[target]["methods"][method]["curves"][curve]
            x = np.asarray(c["thresholds"], float)
            by.setdefault(group(rec), []).append(np.asarray([np.nan if a is None else a for a in c["ap"]["mean"]], float))
        if x is None:
            continue
        lines = {}
        for g, arrs in by.items():
            a = np.stack(arrs)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                lines[g] = (np.nanmean(a, 0), np.nanstd(a, 0, ddof=1) if len(a) > 1 else np.full(a.shape[1], np.nan))
        out[curve] = (x, lines)
    return out


def curve_panels(curves: dict, method: str) -> tuple[list, list]:
    labels = {"iou": f"3D IoU ({method}), %", "degrees": "rotation error, degrees (no translation limit)",
              "cm": "translation error, cm (no rotation limit)"}
    panels, lims = [], []
    for curve, lim in (("iou", (0, 100)), ("degrees", (0, 60)), ("cm", (0, 10))):
        if curve in curves:
            x, lines = curves[curve]
            panels.append((labels[curve], 100 * x if curve == "iou" else x, lines))
            lims.append(lim)
    return panels, lims


# ============================================================================ the audit

def execute_audit(cfg: AuditConfig, log: Log = _stderr, config_path: str | None = None) -> dict:
    """Generate data, train every variant x seed, evaluate every target, write the report.
    Returns the content of ``results.json``."""
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_json(cfg.out / "audit_config.json", cfg.model_dump(mode="json"))
    ensure_data(cfg, log)
    runs = plan_audit_runs(cfg)
    status = train_runs(runs, cfg.jobs, log)
    records = evaluate_runs(cfg, runs, cfg.targets, status, log)
    results = write_audit_outputs(cfg, records, time.perf_counter() - t0, config_path)
    log(f"[audit] wrote {cfg.out / 'report.md'} and {cfg.out / 'report.html'}")
    return results


def write_audit_outputs(cfg: AuditConfig, records: Sequence[RunRecord], wall_s: float,
                        config_path: str | None = None) -> dict:
    variants, targets, methods, seeds = list(cfg.variants), list(cfg.targets), list(cfg.iou_methods), list(cfg.seeds)
    rows = metric_rows(records)
    table = Table(rows)
    summary = summary_rows(table, variants, targets, methods, seeds)
    deltas = delta_rows(table, cfg.baseline_name, variants, targets, methods, seeds, cfg.confidence)
    gaps = (gap_rows(table, cfg.gap_reference, cfg.baseline_name, variants, targets, methods, seeds, cfg.confidence)
            if cfg.gap_reference else [])
    write_csv(cfg.out / "runs.csv", rows)
    write_csv(cfg.out / "curves.csv", curve_rows(records))
    write_csv(cfg.out / "summary.csv", summary)
    write_csv(cfg.out / "deltas.csv", deltas)
    if gaps:
        write_csv(cfg.out / "gaps.csv", gaps)
    results = {
        "name": cfg.name, "config": cfg.model_dump(mode="json"), "config_file": config_path, "wall_s": wall_s,
        "baseline": cfg.baseline_name, "units": "AP in [0, 1]",
        "runs": [{"variant": r.variant, "seed": r.seed, "run_dir": str(r.run_dir), "status": r.status,
                  "train": {k: v for k, v in r.train_summary.items() if k != "weights_sha256"},
                  "targets": {t: {m: s["methods"][m]["metrics"] for m in s["iou_methods"]} for t, s in r.evals.items()}}
                 for r in records],
        "summary": summary, "deltas": deltas, "gaps": gaps,
    }
    write_json(cfg.out / "results.json", results)
    report = audit_report(cfg, records, table, deltas, gaps, wall_s, config_path)
    report.write(cfg.out)
    (cfg.out / "readme_table.md").write_text(readme_table(cfg, table, deltas, gaps))
    return results


def _cell_delta(deltas_by: dict, v, tg, method, metric, cls="mean") -> str:
    return signed_interval(deltas_by.get((v, tg, method, metric, cls), {}))


def audit_report(cfg: AuditConfig, records, table: Table, deltas, gaps, wall_s: float, config_path) -> Report:
    variants, seeds, base = list(cfg.variants), list(cfg.seeds), cfg.baseline_name
    head = cfg.headline()
    dby = {(d["variant"], d["target"], d["iou_method"], d["metric"], d["class"]): d for d in deltas}
    rep = Report(f"Augmentation audit: {cfg.name}")
    n_trained = sum(r.status == "trained" for r in records)
    train_s = sum(float(r.train_summary.get("wall_s", 0.0)) for r in records)
    rep.text(f"{len(variants)} variants x {len(seeds)} seeds ({seeds}) = {len(records)} runs "
             f"({n_trained} trained now, {len(records) - n_trained} reused), evaluated on {len(cfg.targets)} targets. "
             f"Baseline: **{cfg.label(base)}**. Training time of all runs {train_s / 60:.1f} min, this invocation "
             f"{wall_s / 60:.1f} min" + (f"; config `{config_path}`." if config_path else "."))
    if len(seeds) < 3:
        rep.text(f"**Only {len(seeds)} seed(s): the spreads and intervals below are missing or too wide to tell "
                 "effects from noise. A smoke run, not a result.**")
    rep.heading("Setup")
    t = cfg.train
    rep.table(["variant", "augment (training.train, per batch)", "training data", "note"],
              [[cfg.label(v), ", ".join(f"`{s['name']}` p={s.get('p', 'default')}" for s in cfg.variants[v].augment)
                or "none", "; ".join(s.describe() for s in (cfg.variants[v].sources or cfg.sources)),
                cfg.variants[v].description] for v in variants])
    rep.table(["target", "data"], [[n, s.describe()] for n, s in cfg.targets.items()])
    rep.text(f"Training per run: model `{t.model.name}` {json.dumps(t.model.params)}, {t.schedule.epochs} epochs "
             f"({t.schedule.kind}), lr {t.optim.lr}, data {json.dumps(t.data)}. Predictions: ground-truth masks as "
             f"detections (score 1), points drawn with seed {cfg.predict.seed}, pose source {cfg.predict.pose_source}.")
    for tg in cfg.targets:
        rep.heading(f"Target: {tg}")
        rows = []
        for v in variants:
            cells = []
            for label, method, metric in head:
                s = spread(table.values(v, tg, method, metric, "mean", seeds))
                cells.append(mean_std(s["mean"], s["std"]))
            rows.append([cfg.label(v)] + cells)
        rep.table(["variant"] + [h[0] for h in head], rows,
                  f"mAP (mean over classes), %, mean ± std over {len(seeds)} seeds")
        if len(variants) > 1:
            rep.table(["variant"] + [h[0] for h in head],
                      [[cfg.label(v)] + [_cell_delta(dby, v, tg, m, metric) for _, m, metric in head]
                       for v in variants if v != base],
                      f"paired difference to {cfg.label(base)} over seeds, points: mean ± std "
                      f"[{100 * cfg.confidence:.0f} % t interval], * = interval excludes 0")
        panels = {label: {cfg.label(v): table.values(v, tg, m, metric, "mean", seeds) for v in variants}
                  for label, m, metric in head}
        rep.figure(f"{tg}_per_variant", seed_points_figure(panels, f"{tg}: mAP per variant (points: seeds)"),
                   f"{tg}: mAP per variant; small points are seeds, the bar is mean ± 1 std")
        if len(variants) > 1:
            others = [v for v in variants if v != base]
            mats = {label: np.array([[np.nan if dby.get((v, tg, m, metric, c), {}).get("mean") is None
                                      else dby[(v, tg, m, metric, c)]["mean"] for c in CLASSES] for v in others])
                    for label, m, metric in head}
            rep.figure(f"{tg}_class_deltas", heatmap_figure(mats, [cfg.label(v) for v in others], CLASSES,
                                                            f"{tg}: per-class AP difference to {cfg.label(base)}"),
                       f"{tg}: per-class paired difference to {cfg.label(base)} (mean over seeds, points)")
        curves = mean_curves(records, lambda r: cfg.label(r.variant), tg, cfg.primary_iou)
        panels_c, lims = curve_panels(curves, cfg.primary_iou)
        rep.figure(f"{tg}_ap_curves", curves_figure(panels_c, f"{tg}: AP versus threshold, mean ± std over seeds", lims),
                   f"{tg}: mean AP over classes against the IoU, rotation and translation thresholds")
    if gaps:
        gby = {(g["variant"], g["target"], g["iou_method"], g["metric"], g["class"]): g for g in gaps}
        for tg in cfg.targets:
            if tg == cfg.gap_reference:
                continue
            rep.heading(f"Domain gap: {cfg.gap_reference} -> {tg}")
            rows = []
            for v in variants:
                cells = []
                for _, m, metric in head:
                    g = gby[(v, tg, m, metric, "mean")]
                    drop = {k[5:]: x for k, x in g.items() if k.startswith("drop_")}
                    closed = "" if g["gap_closed"] is None or v == base else f"; closes {100 * g['gap_closed']:+.0f} %"
                    cells.append(signed_interval(drop) + closed)
                rows.append([cfg.label(v)] + cells)
            rep.table(["variant"] + [h[0] for h in head], rows,
                      f"drop {cfg.gap_reference} - {tg} (points, paired over seeds) and the share of "
                      f"{cfg.label(base)}'s drop closed by the variant's gain on {tg}")
    rep.heading("Notes")
    rep.bullets([
        "AP: NOCS / SPD protocol (training.evaluate), VOC all-point, mean over the classes present. "
        f"`IoU50` / `IoU75` use the {cfg.primary_iou} IoU; `legacy/...` is NOCS's `compute_3d_iou_new` with its "
        "axis bug, the one of the published tables (inflated; compare it with papers only). Pose metrics are "
        f"gated by {cfg.primary_iou} IoU > 0.1.",
        "Detections are the ground-truth masks (oracle setting): the numbers measure pose and size, not detection.",
        "Differences are paired by seed (a seed fixes the initialisation and the sampler and augmentation "
        "streams; all runs see the same target points); the "
        "interval is a t interval over seeds (scipy.stats.t). It covers training noise, not the choice of the "
        "target frames.",
        "Every number: runs.csv (per run, target, IoU method, metric, class), curves.csv, summary.csv, "
        "deltas.csv" + (", gaps.csv" if gaps else "") + ", results.json; per run: runs/<variant>/seed<k>/eval/"
        "<target>/metrics.json and the NOCS results pickle (nocsforge evaluate reads it).",
    ])
    return rep


def readme_table(cfg: AuditConfig, table: Table, deltas, gaps) -> str:
    """A compact Markdown table per non-reference target for the README: mean ± std per
    variant, the paired difference to the baseline, and (with a reference) the gap closed."""
    seeds, base, head = list(cfg.seeds), cfg.baseline_name, cfg.headline()
    dby = {(d["variant"], d["target"], d["iou_method"], d["metric"], d["class"]): d for d in deltas}
    gby = {(g["variant"], g["target"], g["iou_method"], g["metric"], g["class"]): g for g in gaps}
    lines = []
    for tg in cfg.targets:
        if tg == cfg.gap_reference:
            continue
        lines += [f"mAP on `{tg}`, %, mean ± std over {len(seeds)} seeds; in brackets the paired difference to "
                  f"{cfg.label(base)} (* = {100 * cfg.confidence:.0f} % interval excludes 0)"
                  + (f"; last columns: share of the baseline's {cfg.gap_reference} -> {tg} drop closed" if gaps else ""),
                  ""]
        closed_at = ("IoU50", "5deg5cm")
        header = ["variant"] + [h[0] for h in head] + ([f"gap closed, {m}" for m in closed_at] if gaps else [])
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for v in cfg.variants:
            cells = []
            for _, m, metric in head:
                s = spread(table.values(v, tg, m, metric, "mean", seeds))
                d = dby.get((v, tg, m, metric, "mean"))
                extra = ""
                if d and d["mean"] is not None:
                    extra = f" ({100 * d['mean']:+.1f}{' *' if d['significant'] else ''})"
                cells.append(pct(s["mean"]) + (f" ± {pct(s['std'])}" if s["std"] is not None else "") + extra)
            for m in (closed_at if gaps else ()):
                g = gby.get((v, tg, cfg.primary_iou, m, "mean"))
                cells.append("-" if v == base or not g or g["gap_closed"] is None else f"{100 * g['gap_closed']:+.0f} %")
            lines.append(f"| {cfg.label(v)} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


# ============================================================================ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="audit config YAML (see training/audit.py)")
    parser.add_argument("--jobs", type=int, default=None, help="override jobs: training processes at once")
    parser.add_argument("--dry-run", action="store_true", help="validate, print the plan and exit")


def describe_plan(cfg: StudyConfig, runs: Sequence[RunSpec]) -> str:
    lines = [f"study {cfg.name}: out {cfg.out}, cache {cfg.cache}"]
    for key, spec in all_data(cfg):
        state = ""
        if spec.generate is not None:
            state = " [generated]" if generated_complete(spec.generate) else " [to generate]"
        lines.append(f"  data {key}: {spec.describe()}{state}")
    for r in runs:
        done = (r.run_dir / "run.json").is_file() or r.train_config is None
        lines.append(f"  run {r.variant} seed {r.seed}: {r.run_dir}{' [done]' if done else ''}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_audit_config(args.config)
        if args.jobs is not None:
            cfg = cfg.model_copy(update={"jobs": max(1, args.jobs)})
        if args.dry_run:
            print(describe_plan(cfg, plan_audit_runs(cfg)))
            return 0
        execute_audit(cfg, config_path=args.config)
    except (ConfigError, AuditError) as err:
        print(f"nocsforge audit: {err}", file=sys.stderr)
        return 2
    print(f"nocsforge audit: report in {cfg.out / 'report.html'} and {cfg.out / 'report.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge audit", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
