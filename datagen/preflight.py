"""What a generation run checks before it makes a frame, so bad input ends in one line.

- the arguments (``--frames``, ``--workers``, ``--layout``, ``--executor``) and the output
  folder (a folder, writable), before anything is created;
- that ``--out`` is a dataset this run may add to: one made with the same scene, seed,
  layout and asset contents (:func:`assets_digest`, recorded in ``manifest.json``), and not a
  folder holding frames or the user's own files without a manifest (refused, naming a file,
  unless ``--force``, which writes beside them and deletes nothing);
- the stale temporary files of a killed run: only nocsforge's own
  (:func:`nocsforge_core.files.is_own_tmp`), never a user's ``.*.tmp``.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from datagen.config import SceneConfig, scene_to_dict
from nocsforge_core.files import TMP_PREFIX, TMP_SUFFIX, content_key, file_stamp, is_own_tmp, sha256_file

# A temporary file in a cache shared by concurrent runs may still be in flight: only those
# older than this are stale (a cache entry takes seconds to write).
STALE_CACHE_TMP_S = 3600.0


def check_arguments(frames: int, workers: int, layout: str, executor: str, categories=None) -> None:
    """ValueError naming the option for an argument no run can use (``categories``: the
    scene's set; the camera25 layout is the six NOCS categories' format)."""
    if frames < 1:
        raise ValueError(f"--frames must be >= 1, got {frames}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if layout not in ("nocsforge", "camera25"):
        raise ValueError(f"--layout must be nocsforge or camera25, got {layout!r}")
    if executor not in ("local", "ray"):
        raise ValueError(f"--executor must be local or ray, got {executor!r}")
    if layout == "camera25" and categories is not None:
        from nocsforge_core.categories import NOCS

        if categories != NOCS:
            raise ValueError(f"--layout camera25 is the format of the six NOCS categories (SPD's and HS-Pose's "
                             f"loaders know only those); category set {categories.name!r} needs --layout nocsforge")


# A frame's peak memory in one process (its renderer, the background at the frame's size, the
# support-plane fit, compositing and encoding), fitted to peak RSS of one-frame `generate` runs
# (benchmarks/frame_memory.py, 2-core VM): 640x480 491 MiB, 1280x960 1218 MiB, 2048x2048
# 3278 MiB; least squares 303 MiB + 746 bytes per pixel. It gives 11.95 GiB at 4096x4096, where
# the filed issue measured 12.4 GB (not rerun: this VM's memory is shared with other work).
FRAME_BASE_BYTES = 303 * (1 << 20)
FRAME_BYTES_PER_PIXEL = 746


def frame_memory_estimate(width: int, height: int) -> int:
    """Bytes one process making ``width`` x ``height`` frames peaks at (an estimate)."""
    return int(FRAME_BASE_BYTES + FRAME_BYTES_PER_PIXEL * int(width) * int(height))


def check_frame_memory(cfg: SceneConfig, workers: int, executor: str = "local") -> None:
    """ValueError with the numbers when the frames of a local run would need more memory than
    is available (or than ``NOCSFORGE_MAX_FRAME_MEMORY_MB``): a 4096x4096 scene otherwise
    runs the machine out of memory at its first frame. Each worker process makes its own
    frames. A Ray run's frames are made on the cluster's nodes: not checked here."""
    from nocsforge_core.budgets import frame_memory_budget

    if executor != "local":
        return
    budget, source = frame_memory_budget()
    if budget is None:
        return
    w, h = cfg.camera.width, cfg.camera.height
    per = frame_memory_estimate(w, h)
    need = per * max(1, int(workers))
    if need > budget:
        gb = 1 << 30
        raise ValueError(f"camera {w}x{h}: a frame needs about {per / gb:.1f} GB per worker process "
                         f"({workers} x {per / gb:.1f} = {need / gb:.1f} GB), more than the {budget / gb:.1f} GB of "
                         f"{source}; use a smaller camera.width / height or fewer --workers "
                         f"(NOCSFORGE_MAX_FRAME_MEMORY_MB sets the budget)")


def check_out_folder(out: Path) -> None:
    """``--out`` is a folder (or can be made) and is writable; else ValueError naming it."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"--out {out}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: {probe} is not writable")


def frames_without_manifest(out: Path) -> str | None:
    """What ``out`` holds of a dataset when it has no ``manifest.json`` (None: nothing)."""
    if (out / "manifest.json").exists():
        return None
    for split in ("train", "val"):
        hit = next((out / split).glob("*/*_meta.txt"), None) if (out / split).is_dir() else None
        if hit is not None:
            return f"frames (e.g. {hit.relative_to(out)})"
    if (out / "obj_models").is_dir() and any((out / "obj_models").iterdir()):
        return "obj_models/"
    return None


def first_visible_file(root: Path) -> str | None:
    """The first file under ``root`` (sorted walk, relative path) outside hidden files and
    folders (nocsforge's own ``.cache`` and temporaries are hidden), None when there is none."""
    if not root.is_dir():
        return None
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        visible = sorted(f for f in files if not f.startswith("."))
        if visible:
            return str((Path(folder) / visible[0]).relative_to(root))
    return None


def read_manifest(path: Path) -> dict:
    """The manifest of a dataset as a dict; ValueError naming the file otherwise."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as err:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ValueError(f"{path}: not a readable manifest ({type(err).__name__}: {err}); "
                         f"remove it or choose another --out") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}; remove it or choose another --out")
    return data


def check_compatible(out: Path, cfg: SceneConfig, seed: int, layout: str, float_maps: bool, assets: str,
                     force: bool = False) -> None:
    """Refuse to add frames to ``out`` when that would mix datasets: a manifest of another
    scene, seed, layout or asset contents (``assets``: the :func:`assets_digest`, None: not
    compared), or frames or any other visible file without a manifest: the user's own files,
    which a run would overwrite (``force``: add anyway, beside them; nothing is deleted; the
    scene, seed and layout must still match)."""
    mpath = out / "manifest.json"
    if not mpath.is_file():
        found = frames_without_manifest(out)
        if not found:
            user = first_visible_file(out)
            found = f"files nocsforge did not write (e.g. {user})" if user else None
        if found and not force:
            raise ValueError(f"{out} holds {found} but no manifest.json, so what made them is unknown; "
                             f"use a new --out, or --force to add to it")
        return
    old = read_manifest(mpath)
    mine = {"scene": scene_to_dict(cfg), "seed": int(seed), "layout": layout, "float_maps": bool(float_maps)}
    diff = [k for k, v in mine.items() if old.get(k) != v]
    if diff:
        raise ValueError(f"{out} holds a dataset made with another {', '.join(diff)}; "
                         f"use a new --out or the same settings to resume it")
    # Manifests written before the digest was recorded carry none: nothing to compare.
    if assets is not None and old.get("assets_digest") not in (None, assets) and not force:
        raise ValueError(f"{out} was made from other asset files (the mesh or background files changed since: "
                         f"assets_digest {str(old['assets_digest'])[:12]}... != {assets[:12]}...); "
                         f"use a new --out, or --force to add frames from the new files")


def own_file(out: Path, name: str) -> bool | None:
    """Whether ``out/name`` is the file nocsforge wrote there, as its manifest's ``written``
    record (sha256 by name) says; None when there is no such file."""
    p = out / name
    if not (p.exists() or p.is_symlink()):
        return None
    try:
        written = read_manifest(out / "manifest.json").get("written")
    except ValueError:
        return False
    return isinstance(written, dict) and p.is_file() and written.get(name) == sha256_file(p)


def keep_users_preview(out: Path, force: bool, log) -> bool:
    """In a folder with a manifest, a ``preview.png`` the manifest does not name as its own is
    the user's: refused (ValueError naming it) before anything is written; with ``force`` the
    run writes beside it and leaves it as it is (True: do not write the preview)."""
    if not (out / "manifest.json").is_file() or own_file(out, "preview.png") is not False:
        return False
    p = out / "preview.png"
    if not force:
        raise ValueError(f"{p}: already there and not the preview nocsforge wrote (its manifest does not name it); "
                         f"move it, or --force to keep it and write no preview")
    log(f"warning: {p} is not nocsforge's: kept as it is, no preview written")
    return True


FRAME_FILE_SUFFIXES = ("_color.png", "_coord.png", "_depth.png", "_mask.png", "_label.pkl", "_label.json", "_meta.txt")


def refuse_files_in_the_way(out: Path, tasks: list[tuple[str, int]], layout: str, float_maps: bool,
                            preview: bool) -> None:
    """``--force`` into a folder without a manifest writes beside the user's files, never over
    them: ValueError naming the first file already at a path this run would write (a frame's
    files, ``preview.png``), before anything is written."""
    from nocsforge_core.camera25 import composed_depth_path, frame_prefix

    suffixes = FRAME_FILE_SUFFIXES + (("_depth.exr", "_coord.exr") if float_maps else ())
    paths = [out / "preview.png"] if preview else []
    for split, i in tasks:
        prefix = frame_prefix(out, split, i, layout)
        paths += [Path(f"{prefix}{x}") for x in suffixes]
        if layout == "camera25":
            paths.append(composed_depth_path(out, split, i))
    for p in paths:
        if p.exists() or p.is_symlink():
            raise ValueError(f"{p}: already there, not written by nocsforge, and this run would write it; --force "
                             f"writes beside your files, never over them (move it, or choose another --out)")


def ignored_mesh_folders(cfg: SceneConfig) -> list[str]:
    """Sub-folders of the scene's ``plain`` mesh folders (without a ``categories`` mapping)
    whose name is no category, so their meshes are not used: a misspelt ``botle/`` would
    otherwise vanish without a word. The run warns and counts them in the manifest."""
    if cfg.objects.source != "folders":
        return []
    return unused_mesh_folders(cfg.objects.folders, cfg.category_set)


def unused_mesh_folders(folders, categories=None) -> list[str]:
    """:func:`ignored_mesh_folders` of a list of mesh folder configs (``nocsforge assets``
    audits folders without a scene); ``categories``: the set (None: NOCS)."""
    from datagen.assets.mesh_index import detect_mesh_layout
    from nocsforge_core.categories import DISTRACTOR_NAME, NOCS

    known = {*(categories or NOCS).names, DISTRACTOR_NAME}
    out = []
    for f in folders:
        root = Path(f.path).expanduser()
        if f.categories is not None or not root.is_dir():
            continue
        if (f.layout if f.layout != "auto" else detect_mesh_layout(root)) != "plain":
            continue
        out += [str(root / d.name) for d in sorted(root.iterdir())
                if d.is_dir() and not d.name.startswith(".") and d.name not in known]
    return out


def unused_mesh_folders_warning(ignored: list[str], categories=None) -> str | None:
    """The one warning line for :func:`unused_mesh_folders` (None when there are none), with
    the closest category name of each misspelt folder (``Bottles`` -> ``bottle``)."""
    import difflib

    from nocsforge_core.categories import DISTRACTOR_NAME, NOCS

    if not ignored:
        return None
    cats = categories or NOCS
    names = [*cats.names, DISTRACTOR_NAME]
    close = []
    for folder in ignored:
        name = Path(folder).name
        hit = difflib.get_close_matches(name.lower(), names, n=1, cutoff=0.6)
        if hit:
            close.append(f"{name} -> {hit[0]}")
    text = (f"{len(ignored)} mesh sub-folders are named after no category and are not used "
            f"(e.g. {ignored[0]}); name them {list(cats.names)} or 'distractor', or map them with the "
            f"folder's 'categories'" + ("" if cats != NOCS else "; other categories need a category set "
                                        "(the scene's category_set)"))
    return text + (f"; did you mean: {', '.join(close)}" if close else "")


def _folder_files(root: Path) -> list[Path]:
    # The mesh index's own listing (it follows directory symlinks): a digest that walked
    # other files would miss an edited mesh behind a linked folder and accept the resume.
    from datagen.assets.mesh_index import walk_files

    return sorted(p for p in walk_files(root) if p.is_file() and not any(part.startswith(".") for part in
                                                                         p.relative_to(root).parts))


def assets_digest(cfg: SceneConfig, cache_dir=None) -> str:
    """A digest of the contents of the scene's asset files: every file under its mesh and
    background folders (and intrinsics files), or the code of the built-in generators. The
    sha256 of a file is remembered per (path, mtime, size) in ``cache_dir``, so an unchanged
    library is not read again."""
    from datagen.assets import procedural_backgrounds, procedural_meshes
    from datagen.assets.cache import StampedManifest, code_digest

    memo = StampedManifest(Path(cache_dir) / "asset_digests.json") if cache_dir is not None else None
    records = memo.read() if memo is not None else {}
    changes: dict = {}

    def file_digest(p: Path) -> str:
        stamp = file_stamp(p)
        rec = StampedManifest.valid(records, str(p.resolve()), stamp)
        if rec is None:
            rec = changes[str(p.resolve())] = {"stamp": stamp, "sha256": sha256_file(p)}
        return rec["sha256"]

    def folder(path: str) -> list:
        root = Path(path)
        if root.is_file():
            return [[root.name, file_digest(root)]]
        return [[str(p.relative_to(root)), file_digest(p)] for p in _folder_files(root)] if root.is_dir() else []

    parts: list = []
    if cfg.objects.source == "builtin":
        parts.append(["meshes", code_digest(procedural_meshes)])
    else:
        parts += [["meshes", f.path, folder(f.path)] for f in cfg.objects.folders]
    if cfg.backgrounds.source == "builtin":
        parts.append(["backgrounds", code_digest(procedural_backgrounds)])
    else:
        for f in cfg.backgrounds.folders:
            parts.append(["backgrounds", f.path, folder(f.path), folder(f.intrinsics) if f.intrinsics else []])
    if memo is not None and changes:
        try:
            memo.update(changes)
        except OSError:
            pass  # a read-only cache only costs re-hashing next time
    return content_key(*parts)


def remove_stale_temporaries(out: Path, cache_dir=None, now: float | None = None, out_too: bool = True) -> int:
    """Delete the temporary files a killed run left: nocsforge's own names only
    (``.nocsforge-<name>.<random>.tmp``), every one in ``out`` when ``out_too`` (no other run
    writes there without ``--shard``), and in a ``cache_dir`` outside ``out`` (which
    concurrent runs may share) those older than :data:`STALE_CACHE_TMP_S`. Returns how many
    were removed."""
    now = time.time() if now is None else now
    out = Path(out).resolve()
    places = [(out, 0.0)] if out_too else []
    if cache_dir is not None:
        cache = Path(cache_dir).resolve()
        if not out_too or (cache != out and out not in cache.parents):
            places.append((cache, STALE_CACHE_TMP_S))
    n = 0
    for root, min_age in places:
        if not root.is_dir():
            continue
        for p in root.rglob(TMP_PREFIX + "*" + TMP_SUFFIX):
            try:
                if is_own_tmp(p.name) and p.is_file() and now - p.stat().st_mtime >= min_age:
                    p.unlink()
                    n += 1
            except FileNotFoundError:  # removed by another run meanwhile
                pass
    return n
