"""Issue 13: no code from data files, no lost user files, every bad input one clear line.

One table per concern; each row names the reader or the bad input and what must happen.
Nothing here renders a frame except the tests marked slow.
"""
from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from nocsforge_testing import REPO, TINY_MODEL
from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_camera25_dataset, write_nocsforge_dataset

from datagen.config import ConfigError, load_scene, scene_from_dict
from datagen.inspect import inspect_dataset
from datagen.preview import write_preview
from datagen.preflight import (assets_digest, check_compatible, frames_without_manifest, remove_stale_temporaries)
from nocsforge.cli import build_parser
from nocsforge_core.files import atomic_write_bytes


class Payload:
    """Unpickling this creates ``path`` (``open(path, "w")``): proof that code ran."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def evil_pickle(marker: Path) -> bytes:
    return pickle.dumps({"class_ids": np.array([1]), "x": Payload(marker)}, protocol=4)


@pytest.fixture(scope="module")
def frames():
    return [render_frame(demo_objects(v)) for v in range(2)]


@pytest.fixture
def dataset(tmp_path, frames):
    return write_nocsforge_dataset(tmp_path / "ds", {"train": frames[:1], "val": frames[1:]})


def cli(argv: list[str], capsys) -> tuple[int, str]:
    """Run ``nocsforge ARGV`` in this process: (exit status, stderr)."""
    parser = build_parser(argv[0])
    args = parser.parse_args(argv)
    rc = int(args._run(args) or 0)
    return rc, capsys.readouterr().err


def one_line(err: str) -> str:
    """The error, checked to be one line (or, for a config file, the project's format: a line
    naming the file, then one line per bad key) and no traceback."""
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 or (lines[0].endswith("invalid configuration") and
                               all(ln.startswith("  - ") for ln in lines[1:])), err
    return " ".join(lines)


# -- 1. safe loading: each reader fed a crafted pickle / checkpoint ----------------------------
def _inspect(ds: Path, marker: Path):
    Path(f"{ds}/train/00000/0000_label.pkl").write_bytes(evil_pickle(marker))
    report = inspect_dataset(ds)
    assert not report.ok and any("refused to load" in f and "_label.pkl" in f for f in report.failures)
    assert "all checks passed" not in report.text()


def _preview(ds: Path, marker: Path):
    pkl = Path(f"{ds}/train/00000/0000_label.pkl")
    pkl.write_bytes(evil_pickle(marker))
    assert write_preview(ds, ds / "preview.png")  # the JSON twin is read: the pickle never is
    Path(f"{ds}/train/00000/0000_label.json").unlink()
    with pytest.raises(ValueError, match=f"{pkl}: refused to load"):
        write_preview(ds, ds / "preview2.png")


def _training_reader(ds: Path, marker: Path):
    from nocsforge_readers import open_dataset

    pkl = Path(f"{ds}/train/00000/0000_label.pkl")
    pkl.write_bytes(evil_pickle(marker))
    Path(f"{ds}/train/00000/0000_label.json").unlink()
    with pytest.raises(ValueError, match="refused to load"):
        open_dataset(ds, "nocsforge", "train").read(0)


def _camera25_reader(ds: Path, marker: Path):
    from nocsforge_readers import open_dataset

    root = write_camera25_dataset(ds.parent / "c25", [render_frame(demo_objects(0))])
    labels = list(root.rglob("*_label.pkl"))
    assert labels
    labels[0].write_bytes(evil_pickle(marker))
    with pytest.raises(ValueError, match="refused to load"):
        index = open_dataset(root, "camera25", "train")
        for i in range(len(index)):
            index.read(i)


def _evaluate(ds: Path, marker: Path, capsys=None):
    from training.evaluate import load_results

    res = ds.parent / "results"
    res.mkdir()
    (res / "results_0000.pkl").write_bytes(evil_pickle(marker))
    with pytest.raises(ValueError, match="results_0000.pkl.*refused to load"):
        load_results(res)


def _evil_checkpoint(path: Path, marker: Path) -> None:
    torch.save({"model": {}, "model_name": "baseline", "model_params": {}, "config": Payload(marker),
                "identity": {}}, path)


def _predict_checkpoint(ds: Path, marker: Path, capsys):
    ckpt = ds.parent / "evil.pt"
    _evil_checkpoint(ckpt, marker)
    rc, err = cli(["predict", "--data", str(ds), "--out", str(ds.parent / "pred"), "--checkpoint", str(ckpt),
                   "--no-progress"], capsys)
    assert rc == 2 and "evil.pt" in one_line(err) and "not a loadable nocsforge checkpoint" in err


def _resume_checkpoint(ds: Path, marker: Path, capsys):
    from training.loop import CHECKPOINT

    out = ds.parent / "run"
    out.mkdir()
    _evil_checkpoint(out / CHECKPOINT, marker)
    cfg = {"seed": 0, "device": "cpu", "threads": 1, "out_dir": str(out),
           "data": {"train": [{"layout": "nocsforge", "root": str(ds), "split": "train"}],
                    "n_points": 32, "n_model_points": 0, "batch_size": 1},
           "model": {"name": "baseline", "params": dict(TINY_MODEL)}, "schedule": {"epochs": 1},
           "log": {"progress": False, "tensorboard": False}}
    (ds.parent / "train.yaml").write_text(yaml.safe_dump(cfg))
    rc, err = cli(["train", "--config", str(ds.parent / "train.yaml")], capsys)
    assert rc == 2 and CHECKPOINT in one_line(err) and "not a loadable nocsforge checkpoint" in err


@pytest.mark.parametrize("reader", [_inspect, _preview, _training_reader, _camera25_reader, _evaluate,
                                    _predict_checkpoint, _resume_checkpoint],
                         ids=lambda f: f.__name__.strip("_"))
def test_no_reader_runs_code_from_a_data_file(tmp_path, dataset, reader, capsys):
    marker = tmp_path / "PWNED"
    # The payload works: a plain unpickling would create the marker.
    pickle.loads(evil_pickle(tmp_path / "control"))
    assert (tmp_path / "control").exists()
    if reader in (_predict_checkpoint, _resume_checkpoint):
        reader(dataset, marker, capsys)
    else:
        reader(dataset, marker)
    assert not marker.exists(), "a data file ran code"


def test_checkpoints_hold_plain_data_only(tmp_path):
    """What training saves loads with weights_only=True (so resume and predict can refuse the rest)."""
    from training.loop import save_checkpoint

    model = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(model.parameters(), betas=(0.9, 0.99))
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    gen = torch.Generator().manual_seed(3)
    state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
             "augment_generator": gen.get_state(), "config": {"a": [1, 2.5, "x", None]}, "epoch": 1}
    save_checkpoint(state, tmp_path / "c.pt")
    back = torch.load(tmp_path / "c.pt", weights_only=True)
    assert back["config"] == state["config"] and torch.equal(back["augment_generator"], gen.get_state())


# -- 2. file modes: every writer gives the umask's mode -------------------------------------------
@pytest.mark.parametrize("umask", [0o022, 0o002])
@pytest.mark.parametrize("writer", ["atomic", "cache", "checkpoint", "shard", "results"])
def test_written_files_get_the_umask_mode(tmp_path, umask, writer):
    from datagen.assets.cache import DiskCache
    from training.loop import save_checkpoint
    from training.instance_shards import write_shard

    old = os.umask(umask)
    try:
        if writer == "atomic":
            atomic_write_bytes(tmp_path / "f.bin", b"x")
        elif writer == "cache":
            DiskCache(tmp_path / "cache", "ns").save_npz("ab" * 16, {"a": np.zeros(2)})
        elif writer == "checkpoint":
            save_checkpoint({"x": torch.zeros(2)}, tmp_path / "checkpoint.pt")
        elif writer == "shard":
            write_shard(tmp_path / "shard", {"a": np.zeros(3)}, {"n": 3})
        else:

            atomic_write_bytes(tmp_path / "results_0000.pkl", pickle.dumps({"a": 1}))
    finally:
        os.umask(old)
    written = sorted(tmp_path.rglob("*"))
    assert any(p.is_file() for p in written), f"{writer}: wrote nothing under {tmp_path}"
    for p in written:
        want = (0o777 if p.is_dir() else 0o666) & ~umask
        assert p.stat().st_mode & 0o777 == want, (p, oct(p.stat().st_mode & 0o777))


# -- 3. stale temporaries: only nocsforge's own ---------------------------------------------------
def test_only_own_stale_temporaries_are_removed(tmp_path):
    out, cache = tmp_path / "out", tmp_path / "cache"
    mine = [out / ".notes.tmp", out / "train" / ".draft.swp.tmp", cache / "x" / ".my.tmp"]
    own_out = [out / "train" / "00000" / ".nocsforge-0000_color.png.abc123.tmp", out / ".cache" / ".nocsforge-k.npz.q.tmp"]
    own_cache_old, own_cache_young = cache / "x" / ".nocsforge-a.npz.r1.tmp", cache / "x" / ".nocsforge-b.npz.r2.tmp"
    for p in mine + own_out + [own_cache_old, own_cache_young]:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"data")
    old = time.time() - 2 * 3600
    os.utime(own_cache_old, (old, old))
    assert remove_stale_temporaries(out, cache) == 3
    assert all(p.exists() for p in mine + [own_cache_young])
    assert not any(p.exists() for p in own_out + [own_cache_old])


def test_generate_source_removes_no_user_tmp():
    """The old cleanup (``rglob('.*.tmp')``) is gone from generate."""
    text = (REPO / "datagen" / "generate.py").read_text()
    assert "rglob(\".*.tmp\")" not in text and "remove_stale_temporaries(" in text


# -- 4, 5. refusal to mix ------------------------------------------------------------------------
def test_frames_without_a_manifest_are_refused(tmp_path):
    cfg = load_scene()
    out = tmp_path / "out"
    (out / "train" / "00000").mkdir(parents=True)
    assert frames_without_manifest(out) is None
    (out / "train" / "00000" / "0000_meta.txt").write_text("1 1 a\n")
    with pytest.raises(ValueError, match=r"holds frames \(e.g. train/00000/0000_meta.txt\) but no manifest.json"):
        check_compatible(out, cfg, 0, "nocsforge", False, "d", force=False)
    check_compatible(out, cfg, 0, "nocsforge", False, "d", force=True)


def _mesh_scene(folder: Path):
    return scene_from_dict({"objects": {"source": "folders", "folders": [{"path": str(folder)}]}})


def test_assets_digest_follows_file_contents(tmp_path):
    folder = tmp_path / "meshes" / "bottle"
    folder.mkdir(parents=True)
    (folder / "a.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    cfg = _mesh_scene(tmp_path / "meshes")
    d0 = assets_digest(cfg, tmp_path / "cache")
    os.utime(folder / "a.obj")  # touched, same bytes: same digest
    assert assets_digest(cfg, tmp_path / "cache") == d0
    (folder / "a.obj").write_text("v 0 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\n")
    assert assets_digest(cfg, tmp_path / "cache") != d0
    assert assets_digest(load_scene(), None) == assets_digest(load_scene(), None)


def test_resume_with_other_assets_is_refused(tmp_path):
    cfg = load_scene()
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"scene": cfg.model_dump(mode="json"), "seed": 0,
                                                   "layout": "nocsforge", "float_maps": False,
                                                   "assets_digest": "a" * 64}))
    with pytest.raises(ValueError, match="made from other asset files"):
        check_compatible(out, cfg, 0, "nocsforge", False, "b" * 64)
    check_compatible(out, cfg, 0, "nocsforge", False, "a" * 64)
    check_compatible(out, cfg, 0, "nocsforge", False, "b" * 64, force=True)


# -- 6. inspect reads both label files; readers name the file ---------------------------------------
def _truncate_json(prefix: str):
    p = Path(f"{prefix}_label.json")
    p.write_text(p.read_text()[: len(p.read_text()) // 2])
    return "_label.json: not valid JSON"


def _disagree(prefix: str):
    p = Path(f"{prefix}_label.json")
    d = json.loads(p.read_text())
    d["scales"][0] = d["scales"][0] * 1.5
    p.write_text(json.dumps(d))
    return "does not agree with 0000_label.pkl (keys ['scales'])"


def _json_missing(prefix: str):
    Path(f"{prefix}_label.json").unlink()
    return "_label.json: missing"


def _non_dict_pickle(prefix: str):
    Path(f"{prefix}_label.pkl").write_bytes(pickle.dumps([1, 2, 3]))
    return "_label.pkl: expected a dict of label arrays, got list"


def _bad_meta_line(prefix: str):
    Path(f"{prefix}_meta.txt").write_text("1 bottle\n")
    return "_meta.txt:1: expected 'inst_id cls_id [synset_id] model_id'"


def _label_missing_key(prefix: str):
    for suffix in ("pkl", "json"):
        p = Path(f"{prefix}_label.{suffix}")
        if suffix == "json":
            d = json.loads(p.read_text())
            d.pop("rotations")
            p.write_text(json.dumps(d))
        else:
            d = pickle.loads(p.read_bytes())
            d.pop("rotations")
            p.write_bytes(pickle.dumps(d))
    return "malformed label (KeyError"


@pytest.mark.parametrize("damage", [_truncate_json, _disagree, _json_missing, _non_dict_pickle, _bad_meta_line,
                                    _label_missing_key], ids=lambda f: f.__name__.strip("_"))
def test_inspect_reports_damaged_label_files(dataset, damage):
    expected = damage(str(dataset / "train" / "00000" / "0000"))
    report = inspect_dataset(dataset)
    assert not report.ok
    assert any(expected in f and "train/00000/0000" in f for f in report.failures), report.failures


@pytest.mark.parametrize("text", ["garbage", "[1, 2]", '{"splits": 3}', "\x00\xff"])
def test_inspect_reports_a_garbage_manifest(dataset, text):
    (dataset / "manifest.json").write_bytes(text.encode("latin1"))
    report = inspect_dataset(dataset)
    assert not report.ok and "manifest.json" in report.failures[0]


def test_training_reader_error_names_the_truncated_json(dataset):
    from nocsforge_readers import open_dataset

    _truncate_json(str(dataset / "train" / "00000" / "0000"))
    with pytest.raises(ValueError, match=r"0000_label.json: not valid JSON"):
        open_dataset(dataset, "nocsforge", "train").read(0)


# -- 9, 10. configs: duplicate keys, intrinsics ----------------------------------------------
@pytest.mark.parametrize("kind", ["scene", "training", "study"])
def test_a_duplicate_yaml_key_is_an_error(tmp_path, kind):
    from training.config import load_config
    from studies.config import read_study_yaml

    p = tmp_path / f"{kind}.yaml"
    p.write_text("seed: 1\nobjects:\n  count: [1, 2]\nseed: 2\n")
    load = {"scene": load_scene, "training": load_config, "study": read_study_yaml}[kind]
    with pytest.raises(ConfigError, match=rf"{kind}.yaml:4: duplicate key 'seed' \(first at line 1\)"):
        load(p)


def test_a_duplicate_key_in_an_intrinsics_sidecar_is_an_error(tmp_path):
    from datagen.assets.background_readers import IntrinsicsError, read_intrinsics

    p = tmp_path / "intrinsics.yaml"
    p.write_text("fx: 500\nfy: 500\ncx: 320\ncy: 240\nfx: 600\n")
    with pytest.raises(IntrinsicsError, match="duplicate key 'fx'"):
        read_intrinsics(p)


@pytest.mark.parametrize("k, bad", [
    ({"fx": 0, "fy": 500, "cx": 320, "cy": 240}, "fx=0"),
    ({"fx": 500, "fy": -1, "cx": 320, "cy": 240}, "fy=-1"),
    ({"fx": float("nan"), "fy": 500, "cx": 320, "cy": 240}, "fx=nan"),
    ({"fx": 500, "fy": 500, "cx": float("inf"), "cy": 240}, "cx=inf"),
])
def test_intrinsics_are_validated_at_load_time(k, bad):
    with pytest.raises(ConfigError, match=rf"camera.intrinsics: .*bad: {bad}"):
        scene_from_dict({"camera": {"intrinsics": k}}, "s.yaml")


# -- 11 and the traceback list: generate's argument and input errors ------------------------------
def _binary_scene(tmp: Path) -> list[str]:
    (tmp / "bin.yaml").write_bytes(b"\x00\x01\xff\xfe")
    return ["--scene", str(tmp / "bin.yaml")], "bin.yaml: not a text file"


def _dup_scene(tmp: Path):
    (tmp / "dup.yaml").write_text("seed: 1\nseed: 2\n")
    return ["--scene", str(tmp / "dup.yaml")], "duplicate key 'seed'"


def _missing_mesh_folder(tmp: Path):
    (tmp / "m.yaml").write_text(f"objects: {{source: folders, folders: [{{path: {tmp / 'nope'}}}]}}\n")
    return ["--scene", str(tmp / "m.yaml")], f"mesh folder {tmp / 'nope'} does not exist"


def _empty_background_folder(tmp: Path):
    (tmp / "bg").mkdir()
    (tmp / "b.yaml").write_text(f"backgrounds: {{source: folders, folders: [{{path: {tmp / 'bg'}}}]}}\n")
    return ["--scene", str(tmp / "b.yaml")], f"no RGB-D frames in {tmp / 'bg'}"


def _bad_intrinsics(tmp: Path):
    (tmp / "k.yaml").write_text("camera: {intrinsics: {fx: 0, fy: 1, cx: 1, cy: 1}}\n")
    return ["--scene", str(tmp / "k.yaml")], "fx and fy must be finite and > 0"


@pytest.mark.parametrize("args, message", [
    (["--frames", "0"], "--frames must be >= 1, got 0"),
    (["--workers", "0"], "--workers must be >= 1, got 0"),
    (["--workers", "-3"], "--workers must be >= 1, got -3"),
    (["--val-frames", "5", "--frames", "2"], "--val-frames must lie in 0..2, got 5"),
    (["--shard", "3/2"], "--shard i/n needs 0 <= i < n"),
    (_binary_scene, None), (_dup_scene, None), (_missing_mesh_folder, None), (_empty_background_folder, None),
    (_bad_intrinsics, None),
], ids=["frames0", "workers0", "workers-3", "val-frames", "shard", "binary-scene", "duplicate-key",
        "missing-mesh-folder", "empty-background-folder", "bad-intrinsics"])
def test_generate_input_errors_are_one_line_and_create_nothing(tmp_path, capsys, args, message):
    if callable(args):
        args, message = args(tmp_path)
    out = tmp_path / "out"
    rc, err = cli(["generate", "--out", str(out), "--frames", "1", "--no-progress", *args], capsys)
    assert rc == 2 and message in one_line(err)
    assert not out.exists(), "an argument error left --out behind"


def _out_is_a_file(tmp: Path):
    (tmp / "out").write_text("mine")
    return "exists and is not a folder"


def _garbage_manifest(tmp: Path):
    (tmp / "out").mkdir()
    (tmp / "out" / "manifest.json").write_text("{garbage")
    return "manifest.json: not a readable manifest"


def _list_manifest(tmp: Path):
    (tmp / "out").mkdir()
    (tmp / "out" / "manifest.json").write_text("[1, 2]")
    return "manifest.json: expected a JSON object, got list"


def _frames_no_manifest(tmp: Path):
    (tmp / "out" / "val" / "00000").mkdir(parents=True)
    (tmp / "out" / "val" / "00000" / "0003_meta.txt").write_text("1 1 x\n")
    return "holds frames (e.g. val/00000/0003_meta.txt) but no manifest.json"


def _user_file(rel: str):
    def setup(tmp: Path):
        (tmp / "out" / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp / "out" / rel).write_text("the user's own")
        (tmp / "out" / ".hidden-notes").write_text("hidden files are not looked at")
        return f"holds files nocsforge did not write (e.g. {rel}) but no manifest.json"

    setup.__name__ = f"_user_{rel.replace('/', '_')}"
    return setup


@pytest.mark.parametrize("setup", [_out_is_a_file, _garbage_manifest, _list_manifest, _frames_no_manifest,
                                   _user_file("preview.png"), _user_file("train/00000/0000_color.png"),
                                   _user_file("notes/todo.txt")],
                         ids=lambda f: f.__name__.strip("_"))
def test_generate_refuses_a_bad_out_and_changes_nothing(tmp_path, capsys, setup):
    message = setup(tmp_path)
    out = tmp_path / "out"
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    rc, err = cli(["generate", "--out", str(out), "--frames", "1", "--no-progress"], capsys)
    assert rc == 2 and message in one_line(err) and str(out) in err
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before


def test_force_writes_beside_the_users_files_and_keeps_them(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "preview.png").write_text("the user's own")
    cfg = load_scene()
    with pytest.raises(ValueError, match=r"files nocsforge did not write \(e.g. preview.png\)"):
        check_compatible(out, cfg, 0, "nocsforge", False, "d", force=False)
    check_compatible(out, cfg, 0, "nocsforge", False, "d", force=True)
    assert (out / "preview.png").read_text() == "the user's own"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_generate_refuses_a_read_only_out(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc, err = cli(["generate", "--out", str(ro / "x"), "--frames", "1", "--no-progress"], capsys)
    finally:
        ro.chmod(0o755)
    assert rc == 2 and "is not writable" in one_line(err)


def test_training_with_a_missing_data_root_creates_no_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    cfg = {"out_dir": str(out), "data": {"train": [{"layout": "nocsforge", "root": str(tmp_path / "nope")}]},
           "model": {"name": "baseline", "params": dict(TINY_MODEL)}}
    (tmp_path / "t.yaml").write_text(yaml.safe_dump(cfg))
    rc, err = cli(["train", "--config", str(tmp_path / "t.yaml")], capsys)
    assert rc == 2 and f"data.train[0].root: {tmp_path / 'nope'} is not a folder" in one_line(err)
    assert not out.exists()


def test_inspect_of_a_missing_folder_is_one_line(tmp_path, capsys):
    rc, err = cli(["inspect", str(tmp_path / "nope")], capsys)
    assert rc == 2 and "nope: not a folder" in one_line(err)


def test_asset_skips_go_to_the_manifest():
    from collections import Counter
    from types import SimpleNamespace

    from datagen.generate import _asset_skip_files, _asset_skips

    lib = SimpleNamespace(reports={"meshes": SimpleNamespace(skipped=Counter(too_many_faces=2, degenerate=1)),
                                   "backgrounds": None})
    assert _asset_skips(lib) == {"meshes": {"degenerate": 1, "too_many_faces": 2}}
    lib.reports["meshes"].files = [("/m/a.obj", "degenerate", "no faces")]
    assert _asset_skip_files(lib) == {"meshes": [{"path": "/m/a.obj", "reason": "degenerate", "detail": "no faces"}]}


# -- Ctrl-C -------------------------------------------------------------------------------------
def test_ctrl_c_writes_a_partial_manifest_and_the_summary(tmp_path, monkeypatch):
    import datagen.executors as ex
    import datagen.generate as g
    from datagen.worker import FrameOutcome

    def interrupted(job, tasks, *a, **k):
        yield FrameOutcome("train", 0, "skipped", "nothing_visible", "train/0: nothing")
        raise KeyboardInterrupt

    monkeypatch.setattr(ex, "run_frames", interrupted)
    logged = []
    cfg = load_scene()
    with pytest.raises(KeyboardInterrupt):
        g.generate(cfg, tmp_path / "out", frames=3, progress=False, log=logged.append)
    text = "\n".join(logged)
    assert "status: partial (interrupted" in text and "skipped 1 x nothing_visible" in text
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["status"] == "partial"


def test_ctrl_c_exits_130_without_a_traceback(tmp_path, capsys, monkeypatch):
    import datagen.generate as g

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(g, "generate", interrupt)
    rc, err = cli(["generate", "--out", str(tmp_path / "o"), "--frames", "1"], capsys)
    assert rc == 130 and "interrupted" in one_line(err)


@pytest.mark.slow
def test_ctrl_c_on_a_real_run(tmp_path):
    """SIGINT to a running `nocsforge generate` (pool workers too): exit 130, the summary, no traceback."""
    import signal

    scene = tmp_path / "small.yaml"
    scene.write_text("camera: {width: 96, height: 72}\n")
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "nocsforge.cli", "generate", "--scene", str(scene), "--out",
                          str(tmp_path / "o"), "--frames", "150", "--workers", "2", "--no-progress"],  # < 200: no asset preparation first
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         # A background job (`cmd &`) inherits SIGINT ignored, and Python then
                         # installs no KeyboardInterrupt handler: give the run the default a
                         # terminal would, wherever pytest itself was started.
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # Interrupt once the first frame is on disk: 149 frames are still to come however loaded the
    # machine is (waiting a fixed second after the manifest let a slow start finish the run first).
    deadline = time.time() + 240
    while not any((tmp_path / "o").glob("*/*/*_color.png")) and time.time() < deadline and p.poll() is None:
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before it could be interrupted"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err and "frames written:" in out + err
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["status"] == "partial"


# -- end to end (slow): modes of a generated dataset, digest in the manifest, user tmp kept ---------
@pytest.mark.slow
def test_generated_dataset_files_are_readable_by_others_and_user_files_survive(tmp_path):
    from datagen.generate import generate

    cfg = scene_from_dict({"camera": {"width": 96, "height": 72}})
    out = tmp_path / "out"
    out.mkdir()
    (out / ".my-notes.tmp").write_text("keep me")
    old = os.umask(0o022)
    try:
        generate(cfg, out, frames=2, val_frames=1, seed=0, progress=False, log=lambda s: None)
    finally:
        os.umask(old)
    files = [p for p in out.rglob("*") if p.is_file() and p.name != ".my-notes.tmp"]
    assert files and all(p.stat().st_mode & 0o777 == 0o644 for p in files), \
        [(str(p), oct(p.stat().st_mode)) for p in files if p.stat().st_mode & 0o777 != 0o644][:3]
    assert (out / ".my-notes.tmp").read_text() == "keep me"
    man = json.loads((out / "manifest.json").read_text())
    assert man["assets_digest"] == assets_digest(cfg, out / ".cache") and man["asset_skips"] == {}
    assert inspect_dataset(out).ok


def test_unknown_category_folders_of_a_plain_layout_are_reported(tmp_path):
    from datagen.preflight import ignored_mesh_folders

    for name in ("bottle", "botle", "distractor"):
        (tmp_path / "m" / name).mkdir(parents=True)
        (tmp_path / "m" / name / "a.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert ignored_mesh_folders(_mesh_scene(tmp_path / "m")) == [str(tmp_path / "m" / "botle")]
    assert ignored_mesh_folders(load_scene()) == []


# -- a run that wrote nothing ---------------------------------------------------------------------
# (case, each planned frame's outcome: a skip reason or "written"; manifest status; exit status)
_OUTCOMES = [
    ("every frame skipped", ["render_error", "render_error", "nothing_visible"], "failed", 1),
    ("some frames skipped", ["written", "render_error", "nothing_visible"], "complete", 0),
    ("every frame written", ["written", "written", "written"], "complete", 0),
]


@pytest.mark.parametrize("case,outcomes,status,rc", _OUTCOMES, ids=[c[0] for c in _OUTCOMES])
def test_a_run_that_wrote_nothing_is_not_complete(tmp_path, capsys, monkeypatch, case, outcomes, status, rc):
    import datagen.executors as ex
    from datagen.worker import FrameOutcome
    from nocsforge_core.camera25 import frame_prefix

    def run_frames(job, tasks, *a, **k):
        for (split, i), what in zip(tasks, outcomes, strict=True):
            if what == "written":  # a frame counts as made when its _meta.txt is there
                meta = Path(f"{frame_prefix(job.out, split, i)}_meta.txt")
                meta.parent.mkdir(parents=True, exist_ok=True)
                meta.write_text("1 1 bottle\n")
                yield FrameOutcome(split, i, "written")
            else:
                yield FrameOutcome(split, i, "skipped", what, f"{split}/{i}: {what}")

    monkeypatch.setattr(ex, "run_frames", run_frames)
    out = tmp_path / "o"
    got, err = cli(["generate", "--out", str(out), "--frames", "3", "--val-frames", "0", "--no-progress",
                    "--no-preview"], capsys)
    man = json.loads((out / "manifest.json").read_text())
    assert got == rc and man["status"] == status
    # which frames were skipped and why, for nocsforge view; no key at all when none was
    want = {}
    for i, what in enumerate(outcomes):
        if what != "written":
            want.setdefault(what, []).append({"frame": f"train/00000/{i:04d}", "detail": f"train/{i}: {what}"})
    assert man.get("skipped_frames") == (want or None)
    if rc:
        assert one_line(err) == (f"error: no frame could be made (1 x nothing_visible: e.g. train/2: nothing_visible, "
                                 f"2 x render_error: e.g. train/0: render_error); {out}/manifest.json is "
                                 f"marked failed")
    else:
        assert "error" not in err


def test_generate_refuses_an_out_another_run_is_writing(tmp_path, capsys):
    from nocsforge_core.files import LOCK_NAME, lock_output

    out = tmp_path / "out"
    out.mkdir()
    other = lock_output(out, log=pytest.fail)  # another run, as far as flock can tell (its own open file)
    try:
        rc, err = cli(["generate", "--out", str(out), "--frames", "1", "--no-progress"], capsys)
        assert rc == 2 and one_line(err).startswith(f"error: {out}: another nocsforge run (pid {os.getpid()} on ")
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]
    finally:
        other.release()
    assert not any(out.iterdir())
