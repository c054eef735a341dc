"""Did a study's model learn? Every study row is read against the trivial predictor
(:mod:`training.models.trivial`: the category's mean training size, the points' centroid, the
category's mean training rotation) on the source's own validation split.

A (model, variant) whose mean over seeds on that split does not exceed the trivial
predictor's on ``floor_metric`` (StudyConfig, default ``IoU50``; the class mean under the
primary IoU) "did not learn in this budget": the tables give its numbers under that verdict,
never as effects (a paired difference between two untrained models, or a share of a gap it
never had, is noise that reads like a result). A model that sees no depth at test time
(``sees_depth = False``, FAP-Net) is compared with the RGB-only form of the trivial predictor
(``translation="box"``): the depth centroid would measure the depth it is denied.

The trivial predictor is fitted on the study's training sources and evaluated once per kind
and study (``OUT/floor/<kind>/``, reused while its stamp matches: the data, prediction
settings and IoU methods).
"""
from __future__ import annotations

import json
import pickle
import shutil

import numpy as np

from nocsforge_core.report import write_json
from studies.config import DataSpec, Log, StudyConfig, log_stderr
from studies.data import data_stamp, prepare_target
from studies.statistics import spread
from training.datasets import build_dataset
from training.evaluate import evaluate, frame_from_dict
from training.inference import apparent_sizes, label_arrays
from training.models import MODELS, TrivialPredictor
from training.predict import predict_prepared

DID_NOT_LEARN = "did not learn in this budget"


def floor_kind(model_name: str) -> str:
    """``centroid`` for a model that reads depth points at test time, ``box`` for one that does
    not (the class attribute ``sees_depth``, default True)."""
    cls = MODELS.get(model_name)
    return "centroid" if cls is None or getattr(cls, "sees_depth", True) else "box"


def floor_summary(cfg: StudyConfig, reference: str, spec: DataSpec, model_name: str, log: Log = log_stderr) -> dict:
    """The evaluation summary (as ``metrics.json``) of the trivial predictor fitted on the
    study's sources, on target ``reference`` (``spec``); cached in ``OUT/floor/<kind>/``."""
    kind = floor_kind(model_name)
    edir = cfg.out / "floor" / kind / reference
    stamp = {"kind": kind, "sources": [data_stamp(s) for s in cfg.sources], "target": data_stamp(spec),
             "predict": cfg.predict.model_dump(mode="json"), "iou_methods": list(cfg.iou_methods)}
    if (edir / "eval.json").is_file() and (edir / "metrics.json").is_file():
        if json.loads((edir / "eval.json").read_text()) == stamp:
            return json.loads((edir / "metrics.json").read_text())
    log(f"[study] the trivial predictor ({kind}) on {reference}: the floor a trained model must clear")
    train_set = build_dataset([s.source() for s in cfg.sources], n_points=1, n_model_points=0,
                              cache_dir=cfg.cache)[0]
    trivial = TrivialPredictor("mean", kind).fit(*label_arrays(train_set),
                                                 apparent=apparent_sizes(train_set) if kind == "box" else None)
    box = kind == "box"
    n_points = cfg.predict.n_points or int(cfg.train.data.get("n_points", 1024))
    target = prepare_target(reference, spec, n_points=n_points, seed=cfg.predict.seed,
                            min_pixels=cfg.predict.min_pixels, cache_dir=cfg.cache, with_rgb=box,
                            crop_size=32, with_intrinsics=box)  # the box floor reads crop_box and K only
    if target.batch is None:
        raise ValueError(f"target {reference!r}: no instance has >= {cfg.predict.min_pixels} valid depth pixels")
    results = predict_prepared(trivial, target, device="cpu", batch_size=cfg.predict.batch_size)
    if edir.exists():
        shutil.rmtree(edir)
    edir.mkdir(parents=True)
    (edir / f"results_{reference}.pkl").write_bytes(pickle.dumps(results, protocol=4))
    # No AP-curve figure: the floor is a reference number, and the figure is most of an evaluation's time.
    summary = evaluate([frame_from_dict(d, f"{reference}:{d['image_path']}") for d in results], edir,
                       cfg.iou_methods, curves=False)
    write_json(edir / "eval.json", stamp)
    return summary


def floor_ap(summary: dict, method: str, metric: str) -> float | None:
    """The class-mean AP (in [0, 1]) of an evaluation summary, None when missing."""
    v = summary["methods"].get(method, {}).get("metrics", {}).get(metric, {}).get("mean")
    return None if v is None else float(v)


def learned_rows(table, floor: dict, variants, reference: str, method: str, metric: str, seeds,
                 model: str | None = None) -> list[dict]:
    """Per variant: its mean ± std over seeds on ``reference`` against the trivial predictor's
    on ``metric`` (AP in [0, 1]) and ``learned`` (the mean is above the floor; False when the
    runs gave no number)."""
    floor_v = floor_ap(floor, method, metric)
    rows = []
    for v in variants:
        s = spread(table.values(v, reference, method, metric, "mean", seeds))
        learned = s["mean"] is not None and floor_v is not None and s["mean"] > floor_v
        rows.append({**({"model": model} if model is not None else {}), "variant": v, "reference": reference,
                     "iou_method": method, "metric": metric, "mean": s["mean"], "std": s["std"],
                     "trivial": floor_v, "learned": bool(learned)})
    return rows


def verdict(row: dict) -> str:
    """``"65.3 ± 2.1 vs trivial 38.0"`` (points), with the verdict when it did not learn."""
    def p(x):
        return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{100 * x:.1f}"
    text = f"{row['metric']} {p(row['mean'])}" + (f" ± {p(row['std'])}" if row.get("std") is not None else "") + \
        f" vs trivial {p(row['trivial'])}"
    return text if row["learned"] else f"{DID_NOT_LEARN} ({text})"
