"""The data of a study: generating every ``generate`` block once (datagen), the stamps that
name a split's data, and the targets, read once per study and predicted by every run."""
from __future__ import annotations

import json
import time
from pathlib import Path

from nocsforge_core.files import sha256_bytes, sha256_file
from training.predict import PreparedFrames, prepare_frames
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
                           val_frames=g.val_frames, progress=getattr(log, "progress", False), preview=False, cache_dir=str(cfg.cache / "datagen"),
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


def prepare_target(name: str, spec: DataSpec, *, n_points: int, seed: int = 0, min_pixels: int = 32,
                   cache_dir: Path | None = None, with_rgb: bool = False, crop_size: int = 192,
                   with_intrinsics: bool = False) -> PreparedFrames:
    """Read ``spec``'s frames and draw their points once for every run of a study, exactly as
    ``nocsforge predict`` does (:func:`training.predict.prepare_frames`), so a results file
    equals the one it writes. ``with_rgb`` / ``crop_size`` / ``with_intrinsics``: the samples
    also carry the RGB crop, its mask, ``choose`` and ``crop_box``, and ``K`` (what a model
    declares it needs, :func:`training.predict.model_inputs`)."""
    src = spec.source()
    index = open_dataset(src.root, src.layout, src.split, depth=src.depth, cache_dir=cache_dir,
                         max_frames=src.max_frames)
    if len(index) == 0:
        raise AuditError(f"target {name!r}: {src.root} has no frames in split {src.split!r}")
    return prepare_frames(index, n_points=n_points, seed=seed, min_pixels=min_pixels,
                          inputs={"with_rgb": with_rgb, "crop_size": crop_size, "with_intrinsics": with_intrinsics})
