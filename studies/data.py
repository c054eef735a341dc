"""The data of a study: generating every ``generate`` block once (datagen), the stamps that
name a split's data, and the targets, read once per study and predicted by every run."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from nocsforge_core.files import sha256_bytes, sha256_file
from nocsforge_core.seeds import make_rng
from training.datasets import collate, to_device
from training.inference import fit_poses_to_nocs, nocs_poses, resolve_device
from training.predict import ground_truth, instance_samples
from nocsforge_readers import open_dataset
from studies.config import AuditError, DataSpec, GenerateSpec, Log, StudyConfig, all_data, log_stderr


def ensure_data(cfg: StudyConfig, log: Log = log_stderr) -> None:
    """Generate every dataset of a ``generate`` block once (skipped when complete, resumed
    when partial) and check that every ``root`` exists."""
    from datagen.generate import generate

    done: set[Path] = set()
    # blocks with a fit run last: their target may be another block's dataset
    for key, spec in sorted(all_data(cfg), key=lambda kv: kv[1].generate is not None and kv[1].generate.fit is not None):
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
        t0 = time.perf_counter()
        if g.generated_scene() is None:
            from studies.fit.command import fit_command

            log(f"[study] fitting {g.scene} to {g.fit.target} into {g.fit_dir} for {key}")
            f = g.fit
            fit_command(f.target, str(g.scene), g.fit_dir, model=f.model, frames=f.frames, max_frames=f.max_frames,
                        seed=f.seed, budget=f.budget, harmonize=f.harmonize, cache_dir=str(cfg.cache / "datagen"),
                        background=False if f.objects_only else None,
                        base=g.scene_config(), log=log)
        log(f"[study] generating {g.out} ({g.frames} frames, scene {g.scene}, seed {g.seed}) for {key}")
        # One asset cache for all of a study's datasets (keyed by content): the sensor-depth copy
        # of a training set does not rebuild its backgrounds.
        summary = generate(g.generated_scene(), g.out, frames=g.frames, seed=g.seed, workers=g.workers,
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
    scene = g.generated_scene()
    if scene is None:  # its fit has not run
        return False
    n_val = g.val_frames if g.val_frames is not None else int(round(g.frames * scene.output.val_fraction))
    want = {"train": g.frames - n_val, "val": n_val}
    from datagen.config import scene_to_dict

    return (m.get("status") == "complete" and m.get("seed") == g.seed and m.get("scene") == scene_to_dict(scene)
            and all(m.get("splits", {}).get(s, {}).get("frames_requested") == n for s, n in want.items()))


def data_stamp(spec: DataSpec) -> str:
    """A digest naming a split's data: its location and, for nocsforge data, the manifest."""
    manifest = Path(spec.data_root) / "manifest.json"
    ident = {"source": spec.source().model_dump(mode="json", exclude={"weight"}),
             "root": str(Path(spec.data_root).resolve()),
             "manifest": sha256_file(manifest) if manifest.is_file() else None}
    return sha256_bytes(json.dumps(ident, sort_keys=True).encode())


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
                   cache_dir: Path | None = None, with_rgb: bool = False, crop_size: int = 192,
                   with_intrinsics: bool = False) -> PreparedTarget:
    """Read ``spec``'s frames and draw their points exactly as training.predict.predict_split
    does (frame i: ``default_rng([seed, i])``, instances with >= ``min_pixels`` valid depth
    pixels, no box filter), so every run of a study sees the same inputs and a results file
    equals the one ``nocsforge predict`` writes. ``with_rgb`` / ``crop_size`` /
    ``with_intrinsics``: the samples also carry the RGB crop, its mask, ``choose`` and
    ``crop_box``, and ``K`` (what a model declares it needs, :func:`training.predict.model_inputs`)."""
    src = spec.source()
    index = open_dataset(src.root, src.layout, src.split, depth=src.depth, cache_dir=cache_dir,
                         max_frames=src.max_frames)
    if len(index) == 0:
        raise AuditError(f"target {name!r}: {src.root} has no frames in split {src.split!r}")
    frames, samples, owner = [], [], []
    for i in range(len(index)):
        frame = index.read(i, rgb=with_rgb)
        kept, new = instance_samples(frame, n_points=n_points, rng=make_rng(seed, i),
                                     min_pixels=min_pixels, inputs={"with_rgb": with_rgb, "crop_size": crop_size,
                                                                    "with_intrinsics": with_intrinsics})
        samples += new
        owner += [i] * len(kept.instances)
        frames.append({
            "image_path": frame.frame_id,
            **ground_truth(frame),
            "pred_class_ids": np.array([x.label.cls_id for x in kept.instances], np.int32),
            "pred_bboxes": np.array([x.label.bbox for x in kept.instances], np.int32).reshape(-1, 4),
        })
    return PreparedTarget(name, frames, collate(samples) if samples else None, np.array(owner, np.int64))


def predict_prepared(model, target: PreparedTarget, *, device: str = "cpu", batch_size: int = 256,
                     pose_source: str = "direct", prior: np.ndarray | None = None) -> list[dict]:
    """NOCS results dicts (training.predict format, score 1 per prediction) of ``model`` on a
    prepared target; instances are independent, so they are batched across frames.
    ``prior``: (6, P, 3) NOCS-frame category priors (the checkpoint's), given to each instance
    by its class, for models that need one."""
    dev = resolve_device(device)
    model = model.to(dev).eval()
    K = len(target.frame_of)
    R = np.zeros((K, 3, 3))
    t = np.zeros((K, 3))
    size = np.zeros((K, 3))
    for a in range(0, K, batch_size):
        chunk = {k: (v[a:a + batch_size]) for k, v in target.batch.items()}
        if prior is not None:
            chunk["prior"] = torch.as_tensor(np.asarray(prior, np.float32)[chunk["cls_id"].numpy() - 1])
        with torch.no_grad():
            out = model(to_device(chunk, dev))
        r, tt, s = (out[k].double().cpu().numpy() for k in ("R", "t", "size"))
        if pose_source == "nocs":
            if "nocs" not in out:
                raise AuditError("predict.pose_source nocs needs a model with a NOCS head (model.params.nocs_head: true)")
            fit_poses_to_nocs(out["nocs"].double().cpu().numpy(), chunk["points"].double().numpy(), r, tt, s)
        R[a:a + len(r)], t[a:a + len(r)], size[a:a + len(r)] = r, tt, s
    RTs, scales = nocs_poses(R, t, size)
    results = []
    for i, fr in enumerate(target.frames):
        sel = target.frame_of == i
        results.append({**fr, "pred_RTs": RTs[sel].reshape(-1, 4, 4), "pred_scales": scales[sel].reshape(-1, 3),
                        "pred_scores": np.ones(int(sel.sum()))})
    return results

