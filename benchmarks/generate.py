"""Benchmark of ``nocsforge generate``: frames/s, per-stage milliseconds, asset loading.

Usage: ``.venv/bin/python benchmarks/generate.py [--frames 40] [--workers 1 2] [--folders]
[--textured] [--render-only] [--cache DIR] [--profile FILE]``

Prints the machine, then for each asset source (built-in; with ``--folders`` also the same
assets exported to a plain mesh folder and a paired RGB-D folder) and worker count:
- asset preparation (:mod:`datagen.assets.prepare`, on the largest worker count): every
  background with its support plane and every built-in mesh, cold (empty cache, or what
  ``--cache DIR`` lacks) and warm (checking a full cache);
- frames/s of a run with a warm asset cache, the mean ms per frame of each stage (sampling,
  each render pass, composition, encoding, writing) and the share of the in-worker frame time
  spent in the render passes. Encoding and writing overlap the next frame's rendering (a
  writer thread), so with one worker the stage times add up to more than the wall time; the
  rendering thread's own path (everything but encoding and writing) and the render passes'
  share of it are printed too.

``--profile FILE``: also run the frames once more in this process, one thread (sample,
render, compose, encode and write in turn), under cProfile; the stats go to FILE (read them
with ``python -m pstats FILE``) and the 25 costliest functions are printed.

``--textured``: also a generated textured-scan-like mesh folder (the built-in meshes of every
category subdivided to about 40k faces, UV-mapped, with a 4096 x 4096 JPEG texture each, as
OBJ + MTL), rendered over the built-in backgrounds, so that its per-frame times compare with
the built-in run's in the same process (the textures are downscaled to 2048 px once, into the
asset cache; meshes and textures stay resident in the renderer).
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from datagen.config import DEFAULT_SCENE, load_scene, scene_from_dict
from datagen.generate import generate


def machine() -> str:
    """CPU model, core count, Python and platform (also used by benchmarks/assets.py)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu} | {os.cpu_count()} CPUs | Python {platform.python_version()} | {platform.platform()}"


def prepare(cfg, cache: Path, workers: int) -> tuple[float, str]:
    """Seconds to prepare the scene's asset cache ahead of frames, and the report."""
    from datagen.assets.library import AssetLibrary
    from datagen.assets.prepare import prepare_assets

    t0 = time.perf_counter()
    rep = prepare_assets(AssetLibrary(cfg, cache_dir=cache), workers=workers, progress=False, log=lambda s: None)
    return time.perf_counter() - t0, rep.summary()


def profile_worker(cfg, cache: Path, frames: int, out: Path, path: Path, top: int = 25) -> None:
    """cProfile of one FrameWorker making ``frames`` frames in this thread, to ``path``."""
    import cProfile
    import pstats

    from datagen.generate import plan_frames
    from datagen.job import GenerateJob
    from datagen.worker import FrameWorker

    w = FrameWorker(GenerateJob(cfg, 0, Path(out), str(cache)))
    prof = cProfile.Profile()
    try:
        prof.enable()
        for split, index in plan_frames(cfg, frames).frames():
            w.run(split, index)
        prof.disable()
    finally:
        w.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    prof.dump_stats(str(path))
    print(f"\nprofile of one worker, {frames} frames, written to {path}:")
    pstats.Stats(str(path)).sort_stats("cumulative").print_stats(top)


def export_folders(root: Path, n_meshes: int = 12, n_backgrounds: int = 16) -> dict:
    """The built-in assets written as a plain mesh folder (OBJ with vertex colours) and a
    paired RGB-D folder (uint16 mm PNG + intrinsics.yaml); returns the scene dict."""
    from datagen.assets.procedural_backgrounds import builtin_background
    from datagen.assets.procedural_meshes import builtin_model
    from nocsforge_core.categories import CATEGORY_NAMES

    meshes, rgbd = root / "meshes", root / "rgbd"
    for c in CATEGORY_NAMES:
        for i in range(n_meshes):
            m = builtin_model(c, "train" if i < n_meshes - 2 else "val", i)
            d = meshes / c / ("train" if i < n_meshes - 2 else "val")
            d.mkdir(parents=True, exist_ok=True)
            m.mesh.export(d / f"{m.model_id}.obj")
    rgbd.mkdir(parents=True)
    for i in range(n_backgrounds):
        bg = builtin_background("train", i)
        cv2.imwrite(str(rgbd / f"v{i:03d}_color.png"), bg.rgb[:, :, ::-1])
        cv2.imwrite(str(rgbd / f"v{i:03d}_depth.png"), np.round(bg.depth * 1000).astype(np.uint16))
    K = bg.K
    (rgbd / "intrinsics.yaml").write_text(yaml.safe_dump({"fx": float(K[0, 0]), "fy": float(K[1, 1]),
                                                         "cx": float(K[0, 2]), "cy": float(K[1, 2])}))
    return {"name": "folders-bench",
            "objects": {"source": "folders", "distractors": [0, 0],
                        "folders": [{"path": str(meshes), "layout": "plain", "split": "seeded", "val_fraction": 0.2}]},
            "backgrounds": {"source": "folders", "folders": [{"path": str(rgbd), "layout": "paired"}]}}


def export_textured_scans(root: Path, per_category: int = 2, faces: int = 40_000, texture_px: int = 4096) -> dict:
    """A plain folder of textured-scan-like OBJ meshes (see the module docstring); the scene dict."""
    import trimesh
    from PIL import Image
    from trimesh.visual.material import SimpleMaterial
    from trimesh.visual.texture import TextureVisuals

    from datagen.assets.procedural_meshes import builtin_model
    from nocsforge_core.categories import CATEGORY_NAMES

    yy, xx = np.mgrid[0:texture_px, 0:texture_px].astype(np.float32) / texture_px
    for c in CATEGORY_NAMES:
        for i in range(per_category):
            m = builtin_model(c, "train", i).mesh
            m = trimesh.Trimesh(m.vertices, m.faces)
            while len(m.faces) < faces:
                m = m.subdivide()
            v = m.vertices - m.vertices.mean(0)
            uv = np.stack([np.arctan2(v[:, 2], v[:, 0]) / (2 * np.pi) + 0.5,
                           (v[:, 1] - v[:, 1].min()) / max(np.ptp(v[:, 1]), 1e-9)], 1)
            rng = np.random.default_rng(i)
            img = np.stack([127 + 120 * np.sin(2 * np.pi * (f * xx + g * yy)) for f, g in rng.uniform(2, 40, (3, 2))], -1)
            tex = Image.fromarray(img.astype(np.uint8), "RGB")
            m.visual = TextureVisuals(uv=uv, material=SimpleMaterial(image=tex))
            d = root / c / f"scan{i}"
            d.mkdir(parents=True, exist_ok=True)
            m.export(d / "model.obj")
            tex.save(d / "material_0.jpg", quality=90)  # scans ship JPEG textures
            mtl = next(d.glob("*.mtl"))
            mtl.write_text("\n".join(("map_Kd material_0.jpg" if line.startswith("map_Kd") else line)
                                    for line in mtl.read_text().splitlines()) + "\n")
            for png in d.glob("*.png"):
                png.unlink()
    return {"name": "textured-scans-bench",
            "objects": {"source": "folders", "distractors": [0, 0],
                        "folders": [{"path": str(root), "layout": "plain", "split": "train"}]}}


def bench_render(frames: int = 30, objects: int = 4, faces: int = 40_000, texture_px: int = 2048) -> None:
    """Steady-state render cost per frame (resident meshes, after every model was seen once):
    the built-in meshes against textured-scan-like versions of them (subdivided to ``faces``,
    UV-mapped, a ``texture_px`` texture: a 4K scan after the default texture limit), the same
    poses and lights, in one process and one renderer."""
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    from datagen.assets.base import ObjectModel
    from datagen.assets.procedural_meshes import builtin_model
    from datagen.render import Renderer
    from datagen.sample import FrameSpec, LightSpec, ObjectSpec
    from nocsforge_core.categories import CAMERA_K, CATEGORY_NAMES

    builtin = [builtin_model(c, "train", 0) for c in CATEGORY_NAMES]
    yy, xx = np.mgrid[0:texture_px, 0:texture_px].astype(np.float32) / texture_px
    textured = []
    for b in builtin:
        m = trimesh.Trimesh(b.mesh.vertices, b.mesh.faces)
        while len(m.faces) < faces:
            m = m.subdivide()
        if len(m.faces) > faces:  # subdivision overshoots up to 4x: decimate to the target
            import fast_simplification

            v, f = fast_simplification.simplify(np.asarray(m.vertices, np.float32), np.asarray(m.faces), target_count=faces)
            m = trimesh.Trimesh(v, f)
        v = m.vertices
        uv = np.stack([np.arctan2(v[:, 2], v[:, 0]) / (2 * np.pi) + 0.5, v[:, 1] + 0.5], 1)
        img = np.stack([127 + 120 * np.sin(2 * np.pi * (k + 3) * (xx + yy)) for k in range(3)], -1)
        m.visual = TextureVisuals(uv=uv, material=PBRMaterial(baseColorTexture=Image.fromarray(img.astype(np.uint8)),
                                                              baseColorFactor=[255] * 4))
        textured.append(ObjectModel(b.model_id + "-scan", b.category, b.cls_id, b.synset, m))
    rng = np.random.default_rng(0)
    specs = []
    for i in range(frames):
        pick = rng.choice(len(builtin), objects, replace=False)
        poses = [(int(k), np.linalg.qr(rng.normal(size=(3, 3)))[0], np.array([rng.uniform(-0.15, 0.15),
                  rng.uniform(-0.1, 0.1), rng.uniform(0.7, 1.0)])) for k in pick]
        specs.append(poses)
    light = LightSpec("directional", np.ones(3), 3.0, np.zeros(3), np.array([0.0, 0.6, 0.8]))
    r = Renderer(640, 480)
    try:
        for label, pool in (("built-in", builtin), ("textured scans", textured)):
            models = {m.model_id: m for m in pool}
            times = {"scene_setup": 0.0, "render_color": 0.0, "render_seg": 0.0}
            for rep in range(2):  # the first pass uploads every model; the second is timed
                for poses in specs:
                    objs = [ObjectSpec(j + 1, pool[k].model_id, pool[k].category, pool[k].cls_id, pool[k].synset,
                                       R * np.sign(np.linalg.det(R)), t, 0.2, pool[k].extents)
                            for j, (k, R, t) in enumerate(poses)]
                    out = r.render(FrameSpec("train", 0, 0, 0, "bg", objs, [light], 0.3), models, CAMERA_K)
                    if rep:
                        for k in times:
                            times[k] += out.timings_ms[k]
            n_faces = np.mean([len(m.mesh.faces) for m in pool])
            print(f"[render, resident] {label:<15} ({n_faces:,.0f} faces on average): " + ", ".join(
                f"{k} {v / frames:.1f}" for k, v in times.items()) + f", total {sum(times.values()) / frames:.1f} ms per frame")
    finally:
        r.close()


def bench(cfg, label: str, frames: int, workers_list: list[int], tmp: Path, cache: Path | None = None,
          profile: Path | None = None) -> None:
    cache = cache if cache is not None else tmp / f"cache-{label}"
    cold, rep = prepare(cfg, cache, max(workers_list))
    warm, _ = prepare(cfg, cache, max(workers_list))
    print(f"\n[{label}] asset preparation on {max(workers_list)} processes (backgrounds, planes, meshes): "
          f"{cold:.1f} s ({rep}); checking the full cache {warm:.2f} s")
    for workers in workers_list:
        out = tmp / f"run-{label}-{workers}"
        t0 = time.perf_counter()
        summary = generate(cfg, out, frames=frames, seed=0, workers=workers, progress=False, preview=False,
                           cache_dir=cache, log=lambda s: None, prepare=False, val_frames=0)
        wall = time.perf_counter() - t0
        n = max(summary.frames_timed, 1)
        per = {k: v / n for k, v in summary.timings_ms.items()}
        total = sum(per.values())
        render = sum(v for k, v in per.items() if k.startswith("render_"))
        print(f"[{label}] workers={workers}: {summary.written} frames in {wall:.1f} s = "
              f"{summary.written / wall:.2f} frames/s, {summary.written / wall / (os.cpu_count() or 1):.2f} frames/s per core "
              f"(skipped {sum(summary.skipped.values())}; wall includes process start-up)")
        steady = summary.rate_after(10)
        if steady is not None:
            print(f"    after the first 10 frames: {steady:.2f} frames/s")
        for k, v in per.items():
            print(f"    {k:<14} {v:8.1f} ms")
        print(f"    {'total':<14} {total:8.1f} ms per frame in-worker; render passes {100 * render / max(total, 1e-9):.0f} %")
        # The rendering thread's own path (encode and write run in the writer thread meanwhile):
        # what bounds one worker's frames/s once the writer keeps up.
        path = sum(v for k, v in per.items() if k not in ("encode", "write"))
        print(f"    {'render thread':<14} {path:8.1f} ms per frame; render passes {100 * render / max(path, 1e-9):.0f} % of it")
    if profile is not None:
        profile_worker(cfg, cache, frames, tmp / f"profile-{label}", profile)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--folders", action="store_true", help="also benchmark folder-loaded assets")
    ap.add_argument("--cache", type=Path, default=None, help="asset cache to use and keep (default: a temporary one)")
    ap.add_argument("--profile", type=Path, default=None, help="write a cProfile of one worker to this file")
    ap.add_argument("--render-only", action="store_true",
                    help="only the steady-state render comparison: built-in vs textured-scan-like meshes")
    ap.add_argument("--textured", action="store_true",
                    help="also benchmark a generated folder of textured scans (40k faces, 4K textures)")
    args = ap.parse_args()
    print("machine:", machine())
    print(f"scene: {args.scene}, {args.frames} frames at 640x480")
    if args.render_only:
        bench_render(frames=args.frames)
        return
    tmp = Path(tempfile.mkdtemp(prefix="nf-bench-"))
    try:
        bench(load_scene(args.scene), "built-in", args.frames, args.workers, tmp, args.cache, args.profile)
        if args.folders:
            scene = export_folders(tmp / "assets")
            bench(scene_from_dict(scene, "folders"), "folders", args.frames, args.workers, tmp)
        if args.textured:
            t0 = time.perf_counter()
            scene = export_textured_scans(tmp / "scans")
            print(f"\n(textured-scan folder written in {time.perf_counter() - t0:.0f} s)")
            base = load_scene(args.scene).model_dump(mode="json")
            base["objects"] = {**base["objects"], **scene["objects"]}
            bench(scene_from_dict(base, "textured scans"), "textured-folder", args.frames, args.workers, tmp,
                  cache=args.cache or tmp / "cache-built-in")  # the same backgrounds, already in the cache
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
