"""``nocsforge predict``: NOCS-format predictions of a dataset split, for ``nocsforge evaluate``.

For every frame of the split it writes ``OUT/results_<frame id with / as _>.pkl`` (the NOCS /
SPD results format, read by training.evaluate.load_results), holding the ground truth and the
predictions side by side:

- ``gt_class_ids`` (G,) 1-based, ``gt_bboxes`` (G, 4) y1 x1 y2 x2, ``gt_RTs`` (G, 4, 4)
  ``s R | t`` (metres, NOCS -> OpenCV camera), ``gt_scales`` (G, 3) NOCS extents,
  ``gt_handle_visibility`` (G,) 0/1, for every labelled category instance of the frame;
- ``pred_class_ids`` (P,), ``pred_bboxes`` (P, 4), ``pred_RTs`` (P, 4, 4) with
  ``s = ||size||`` folded in, ``pred_scales`` (P, 3) = size / ||size||, ``pred_scores`` (P,);
- ``image_path`` (the frame id).

Detections: the ground-truth masks, class ids and boxes stand for a detector (the oracle
setting, as in SPD's and GPV-Pose's ablations with GT masks), each with score 1, so the
numbers measure pose and size only. An instance with fewer than ``--min-pixels`` valid depth
pixels gets no prediction (it stays in the ground truth and counts as missed); SPD's
600 x 440 px box filter is a training filter and is not applied here.

Predictors: ``--checkpoint OUT/checkpoint.pt`` (a trained model; ``--pose-source nocs`` fits
the pose to the model's NOCS head output with Umeyama, keeping the direct size head's aspect
ratio), ``--model trivial`` (training.models.trivial, fitted on the labels of ``--fit-split``) or
``--model scale-blind`` (training.models.oracle: the ground truth at the category's mean training
diagonal, the ceiling of an RGB-only model; ``--scale-gain`` scales that diagonal).
Points per instance are drawn with ``np.random.default_rng([seed, frame index])``. A
checkpoint's model gets the inputs it declares, as in training: the RGB crop (the training
config's ``data.crop_size``), the frame's intrinsics ``K`` and the category prior the
checkpoint saved.
"""
from __future__ import annotations

import argparse
import json
import pickle
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml
from tqdm import tqdm

from nocsforge_core.categories import NOCS
from nocsforge_core.category_set import CATEGORIES_FILE
from nocsforge_core.files import atomic_write_bytes, atomic_write_text
from nocsforge_core.geometry import make_RT
from nocsforge_core.seeds import make_rng
from training.datasets import build_dataset, collate, to_device
from training.inference import (apparent_sizes, fit_poses_to_nocs, label_arrays, load_checkpoint, nocs_poses,
                                resolve_device)
from nocsforge_readers.instances import extract_instances, make_sample
from training.models import TrivialPredictor
from training.models.oracle import ScaleBlindOracle
from training.models.trivial import TRANSLATIONS
from nocsforge_readers import FrameRecord, open_dataset

PRED_MIN_PIXELS = 32  # instances with fewer valid depth pixels are not predicted
NO_BOX_LIMIT = 10**6  # the extraction's box filter, switched off for evaluation


def results_name(frame_id: str) -> str:
    """``val/00012/0003`` -> ``results_val_00012_0003.pkl`` (NOCS's naming)."""
    return "results_" + frame_id.strip("/").replace("/", "_") + ".pkl"


def ground_truth(frame: FrameRecord) -> dict:
    """The ``gt_*`` arrays of a frame's results dict: every labelled category instance."""
    labels = frame.instances
    return {
        "gt_class_ids": np.array([lab.cls_id for lab in labels], np.int32),
        "gt_bboxes": np.array([lab.bbox for lab in labels], np.int32).reshape(-1, 4),
        "gt_RTs": np.array([make_RT(lab.R, lab.t, lab.s) for lab in labels], np.float64).reshape(-1, 4, 4),
        "gt_scales": np.array([lab.nocs_extents for lab in labels], np.float64).reshape(-1, 3),
        "gt_handle_visibility": np.array([int(lab.handle_visible) for lab in labels], np.int32),
    }


def model_inputs(predictor: torch.nn.Module, crop_size: int = 192, prior: np.ndarray | None = None) -> dict:
    """What the samples of ``predictor`` must carry besides points (its declarations):
    ``with_rgb``, ``crop_size`` (pixels, the trained crop), ``with_intrinsics``, ``prior``
    (6, P, 3) or None."""
    if getattr(predictor, "needs_prior", False) and prior is None:
        raise ValueError("the checkpoint's model needs a category prior but the checkpoint holds none")
    return {"with_rgb": bool(getattr(predictor, "needs_rgb", False)), "crop_size": int(crop_size),
            "with_intrinsics": bool(getattr(predictor, "needs_intrinsics", False)),
            "prior": prior if getattr(predictor, "needs_prior", False) else None}


def instance_samples(frame: FrameRecord, *, n_points: int, rng: np.random.Generator,
                     min_pixels: int = PRED_MIN_PIXELS, inputs: dict | None = None):
    """(kept FrameInstances, one model sample per kept instance) of a frame, as prediction
    draws them: no box filter, points drawn with ``rng`` in instance order; with the RGB crop
    (``inputs["with_rgb"]``, ``crop_size``) and ``K`` (``with_intrinsics``) when asked. The
    prior is left to the caller (per sample here, per batch in a study)."""
    inputs = inputs or {}
    kept = extract_instances(frame, min_pixels=min_pixels, max_box_width=NO_BOX_LIMIT, max_box_height=NO_BOX_LIMIT,
                             with_rgb=inputs.get("with_rgb", False), crop_size=inputs.get("crop_size", 192))
    samples = [make_sample(inst, frame.frame_id, n_points, rng) for inst in kept.instances]
    if inputs.get("with_intrinsics"):
        for sample in samples:
            sample["K"] = np.asarray(frame.K, np.float32)
    return kept, samples


def prepare_frame(frame: FrameRecord, *, n_points: int, rng: np.random.Generator, min_pixels: int = PRED_MIN_PIXELS,
                  inputs: dict | None = None) -> tuple[dict, list[dict]]:
    """(the frame's NOCS results dict without the predicted poses: ``image_path``, ``gt_*``,
    ``pred_class_ids``, ``pred_bboxes``; one model sample per predicted instance, in that order),
    drawn as :func:`instance_samples` draws them."""
    kept, samples = instance_samples(frame, n_points=n_points, rng=rng, min_pixels=min_pixels, inputs=inputs)
    head = {"image_path": frame.frame_id, **ground_truth(frame),
            "pred_class_ids": np.array([i.label.cls_id for i in kept.instances], np.int32),
            "pred_bboxes": np.array([i.label.bbox for i in kept.instances], np.int32).reshape(-1, 4)}
    return head, samples


def predict_batch(predictor: torch.nn.Module, batch: dict, *, device: torch.device, pose_source: str = "direct",
                  prior: np.ndarray | None = None, pose_key: str = "--pose-source") -> tuple[np.ndarray, np.ndarray]:
    """(pred_RTs (B, 4, 4), pred_scales (B, 3)) in the NOCS results format of a collated batch
    of samples (on the CPU). ``prior``: the (6, P, 3) NOCS-frame category priors, given to each
    instance by its class; ``pose_source`` ``nocs``: the pose fitted to the NOCS head
    (:func:`~training.inference.fit_poses_to_nocs`); ``pose_key`` names that setting in the
    error of a model without a NOCS head."""
    if prior is not None:
        batch = {**batch, "prior": torch.as_tensor(np.asarray(prior, np.float32)[batch["cls_id"].numpy() - 1])}
    with torch.no_grad():
        out = predictor(to_device(batch, device))
    R, t, size = (out[k].double().cpu().numpy() for k in ("R", "t", "size"))
    if pose_source == "nocs":
        if "nocs" not in out:
            raise ValueError(f"{pose_key} nocs needs a model with a NOCS head (model.params.nocs_head: true)")
        fit_poses_to_nocs(out["nocs"].double().cpu().numpy(), batch["points"].double().numpy(), R, t, size)
    return nocs_poses(R, t, size)


def with_predictions(head: dict, pred_RTs: np.ndarray, pred_scales: np.ndarray) -> dict:
    """A frame's results dict: ``head`` (:func:`prepare_frame`) with its poses, score 1 each."""
    return {**head, "pred_RTs": pred_RTs.reshape(-1, 4, 4), "pred_scales": pred_scales.reshape(-1, 3),
            "pred_scores": np.ones(len(pred_RTs))}


def frame_results(frame: FrameRecord, predictor: torch.nn.Module, *, n_points: int, rng: np.random.Generator,
                  device: torch.device, min_pixels: int = PRED_MIN_PIXELS, pose_source: str = "direct",
                  inputs: dict | None = None) -> dict:
    """The NOCS results dict of one frame (see the module docstring); ``inputs`` as from
    :func:`model_inputs` (default: points only). The frame's instances form one batch."""
    inputs = inputs or {}
    head, samples = prepare_frame(frame, n_points=n_points, rng=rng, min_pixels=min_pixels, inputs=inputs)
    if not samples:
        return with_predictions(head, np.zeros((0, 4, 4)), np.zeros((0, 3)))
    return with_predictions(head, *predict_batch(predictor, collate(samples), device=device, pose_source=pose_source,
                                                 prior=inputs.get("prior")))


@dataclass
class PreparedFrames:
    """A split read and its points drawn once, for any number of models: per frame the results
    dict without poses (:func:`prepare_frame`), and the samples of all predicted instances
    collated in one batch (None: no instance), ``frame_of`` (K,) the frame of each."""

    frames: list[dict]
    batch: dict | None
    frame_of: np.ndarray


def prepare_frames(index, *, n_points: int, seed: int = 0, min_pixels: int = PRED_MIN_PIXELS,
                   inputs: dict | None = None) -> PreparedFrames:
    """Every frame of a nocsforge_readers index, drawn as :func:`predict_split` draws it (frame
    i: ``default_rng([seed, i])``), so predictions from it equal the files ``nocsforge predict``
    writes."""
    inputs = inputs or {}
    frames, samples, owner = [], [], []
    for i in range(len(index)):
        frame = index.read(i, rgb=bool(inputs.get("with_rgb")))
        head, new = prepare_frame(frame, n_points=n_points, rng=make_rng(seed, i), min_pixels=min_pixels,
                                  inputs=inputs)
        samples += new
        owner += [i] * len(new)
        frames.append(head)
    return PreparedFrames(frames, collate(samples) if samples else None, np.array(owner, np.int64))


def predict_prepared(predictor: torch.nn.Module, prepared: PreparedFrames, *, device: str = "cpu",
                     batch_size: int = 256, pose_source: str = "direct", prior: np.ndarray | None = None,
                     pose_key: str = "--pose-source") -> list[dict]:
    """The results dicts of ``predictor`` on prepared frames (:func:`predict_batch` on batches of
    ``batch_size`` instances across frames: instances are independent)."""
    dev = resolve_device(device)
    predictor = predictor.to(dev).eval()
    K = len(prepared.frame_of)
    RTs, scales = np.zeros((K, 4, 4)), np.zeros((K, 3))
    for a in range(0, K, batch_size):
        chunk = {k: v[a:a + batch_size] for k, v in prepared.batch.items()}
        rts, sc = predict_batch(predictor, chunk, device=dev, pose_source=pose_source, prior=prior, pose_key=pose_key)
        RTs[a:a + len(rts)], scales[a:a + len(rts)] = rts, sc
    return [with_predictions(head, RTs[prepared.frame_of == i], scales[prepared.frame_of == i])
            for i, head in enumerate(prepared.frames)]


def predict_split(predictor: torch.nn.Module, root: str | Path, out_dir: str | Path, *, layout: str = "auto",
                  split: str = "val", n_points: int = 1024, seed: int = 0, device: str = "cpu",
                  min_pixels: int = PRED_MIN_PIXELS, pose_source: str = "direct", max_frames: int | None = None,
                  progress: bool = True, inputs: dict | None = None) -> list[Path]:
    """Write one results pickle per frame of ``root``'s ``split``; returns their paths. A
    dataset of another category set than NOCS's also gets its set as ``OUT/categories.yaml``,
    which ``nocsforge evaluate`` reads; a model trained on another set than the data's is refused."""
    dev = resolve_device(device)
    predictor = predictor.to(dev).eval()
    index = open_dataset(root, layout, split, max_frames=max_frames)
    trained = getattr(predictor, "categories", None)
    if trained is not None and trained != index.categories:
        raise ValueError(f"the model was trained on category set {trained.name!r} {list(trained.names)[:8]}; {root} "
                         f"holds set {index.categories.name!r} {list(index.categories.names)[:8]}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if index.categories != NOCS:
        atomic_write_text(out / CATEGORIES_FILE, index.categories.to_yaml())
    written = []
    for i in tqdm(range(len(index)), desc=f"predict {split}", disable=not progress):
        frame = index.read(i, rgb=bool((inputs or {}).get("with_rgb")))
        res = frame_results(frame, predictor, n_points=n_points, rng=make_rng(seed, i), device=dev,
                            min_pixels=min_pixels, pose_source=pose_source, inputs=inputs)
        path = out / results_name(frame.frame_id)
        atomic_write_bytes(path, pickle.dumps(res, protocol=4))
        written.append(path)
    return written


def _label_set(root: str | Path, layout: str, split: str, cache_dir):
    """The kept instances of a split, for fitting a non-learned predictor to its labels."""
    return build_dataset([{"layout": layout, "root": root, "split": split}], n_points=1, n_model_points=0,
                         cache_dir=cache_dir)[0]


def fit_trivial(root: str | Path, layout: str = "auto", split: str = "train", cache_dir=None,
                rotation: str = "mean", translation: str = "centroid") -> TrivialPredictor:
    """The trivial predictor fitted on the kept instances of a training split."""
    train_set = _label_set(root, layout, split, cache_dir)
    apparent = apparent_sizes(train_set) if translation == "box" else None
    return TrivialPredictor(rotation, translation, train_set.categories).fit(*label_arrays(train_set),
                                                                            apparent=apparent)


def fit_scale_blind(root: str | Path, layout: str = "auto", split: str = "train", cache_dir=None,
                    gain: float = 1.0) -> ScaleBlindOracle:
    """The scale-blind oracle with the mean diagonals of a training split's kept instances."""
    cls_ids, sizes, _ = label_arrays(_label_set(root, layout, split, cache_dir))
    return ScaleBlindOracle(gain).fit(cls_ids, sizes)


# -- CLI -----------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset root (nocsforge, CAMERA25, REAL275 or BOP layout)")
    parser.add_argument("--layout", default="auto", choices=["auto", "nocsforge", "camera25", "real275", "bop"])
    parser.add_argument("--split", default="val", help="split to predict (default val)")
    parser.add_argument("--out", required=True, help="folder for results_*.pkl")
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", help="a training checkpoint (OUT/checkpoint.pt of nocsforge train)")
    which.add_argument("--model", choices=["trivial", "scale-blind"],
                       help="a non-learned predictor: trivial (the floor), or scale-blind (the ground truth at the "
                            "category's mean training diagonal about the camera centre: the ceiling of an RGB-only model)")
    parser.add_argument("--fit-data", default=None, help="--model trivial / scale-blind: dataset root it is fitted "
                                                         "on (default --data; e.g. the training set of a test folder)")
    parser.add_argument("--fit-split", default="train", help="--model trivial / scale-blind: split whose labels it "
                                                             "is fitted on")
    parser.add_argument("--trivial-rotation", default="mean", choices=["mean", "identity"])
    parser.add_argument("--trivial-translation", default="centroid", choices=list(TRANSLATIONS),
                        help="--model trivial: centroid of the depth points, or box: RGB only (the box's centre "
                             "at the category's apparent-size depth; the floor of an RGB-only model)")
    parser.add_argument("--scale-gain", type=float, default=1.0,
                        help="--model scale-blind: factor on the category's mean diagonal (> 0)")
    parser.add_argument("--cache-dir", default=None, help="extraction cache (as data.cache_dir in training)")
    parser.add_argument("--model-param", action="append", default=[], metavar="NAME=VALUE",
                        help="--checkpoint: replace one of the model's parameters at test time (repeatable; "
                             "`nocsforge models` lists them), e.g. refine_iters=0 for GSNet's paper fit")
    parser.add_argument("--pose-source", default="direct", choices=["direct", "nocs"])
    parser.add_argument("--n-points", type=int, default=None, help="points per instance (default: the checkpoint's)")
    parser.add_argument("--min-pixels", type=int, default=PRED_MIN_PIXELS)
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--no-progress", action="store_true")


def parse_model_params(items: list[str]) -> dict:
    """``--model-param NAME=VALUE`` items -> {name: value}, each value read as a YAML scalar
    (safe loader: a number, a bool or a string); ValueError naming the bad item."""
    out = {}
    for item in items:
        name, eq, text = item.partition("=")
        if not eq or not name.strip():
            raise ValueError(f"--model-param {item!r}: expected NAME=VALUE, e.g. refine_iters=0")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = None
        if not isinstance(value, (int, float, str, bool)):
            raise ValueError(f"--model-param {item!r}: the value must be a number, true/false or a word")
        out[name.strip()] = value
    return out


def run(args: argparse.Namespace) -> int:
    try:
        if args.model == "trivial":
            predictor = fit_trivial(args.fit_data or args.data, args.layout, args.fit_split, args.cache_dir,
                                    args.trivial_rotation, args.trivial_translation)
            n_points = args.n_points or 1024
            source = {"model": "trivial", "rotation": args.trivial_rotation, "translation": args.trivial_translation,
                      "fit_data": str(args.fit_data or args.data), "fit_split": args.fit_split}
            # "box" reads the crop's box and K, not the colour: the smallest crop will do.
            inputs = model_inputs(predictor, crop_size=8)
        elif args.model == "scale-blind":
            predictor = fit_scale_blind(args.fit_data or args.data, args.layout, args.fit_split, args.cache_dir,
                                        args.scale_gain)
            n_points = args.n_points or 1024
            source = {"model": "scale-blind", "scale_gain": args.scale_gain, "fit_split": args.fit_split}
            inputs = model_inputs(predictor)
        else:
            override = parse_model_params(args.model_param)
            loaded = load_checkpoint(args.checkpoint, params_override=override)
            predictor = loaded.model
            inputs = model_inputs(predictor, loaded.crop_size, loaded.prior)
            n_points = args.n_points or loaded.n_points
            source = {"checkpoint": str(args.checkpoint), "model": loaded.config["model"]}
            if override:
                source["model_params_override"] = override
        paths = predict_split(predictor, args.data, args.out, layout=args.layout, split=args.split,
                              n_points=n_points, seed=args.seed, device=args.device, min_pixels=args.min_pixels,
                              pose_source=args.pose_source, max_frames=args.max_frames,
                              progress=not args.no_progress, inputs=inputs)
    except (FileNotFoundError, ValueError) as err:
        print(f"nocsforge predict: {err}", file=sys.stderr)
        return 2
    info = {"data": str(args.data), "split": args.split, "frames": len(paths), "n_points": n_points,
            "pose_source": args.pose_source, "detections": "ground-truth masks (oracle), score 1", **source}
    (Path(args.out) / "predict.json").write_text(json.dumps(info, indent=2))
    print(f"nocsforge predict: wrote {len(paths)} results files to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge predict", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
