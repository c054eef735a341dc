"""Issue 27: one writer per output folder for every command that writes one.

``generate`` locked its ``--out`` already; ``assets --out`` and ``fit --out`` now do too: a
second command into a folder another one is writing is refused before any work, in one line
naming the holder, and leaves the folder as it was.
"""
from __future__ import annotations

import os

import pytest

from nocsforge_core.files import LOCK_NAME, lock_output


def _assets(tmp_path, out):
    (tmp_path / "meshes" / "mug").mkdir(parents=True, exist_ok=True)
    return ["assets", str(tmp_path / "meshes"), "--out", str(out)]


def _fit(tmp_path, out):
    return ["fit", str(tmp_path / "no-such-target"), "--scene", "scenes/default.yaml", "--out", str(out),
            "--frames", "1", "--budget", "1"]


@pytest.mark.parametrize("command", [_assets, _fit], ids=["assets", "fit"])
def test_a_second_writer_is_refused(tmp_path, capsys, command):
    from nocsforge.cli import main

    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    held = lock_output(out, log=pytest.fail)
    try:
        rc = main(command(tmp_path, out))
    finally:
        held.release()
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0] == (f"error: {out}: another nocsforge run (pid {os.getpid()} on {os.uname().nodename}) is "
                        f"writing into this folder; wait for it to end or choose another --out")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"] and (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("command", [_assets, _fit], ids=["assets", "fit"])
def test_the_lock_goes_with_the_command(tmp_path, capsys, command):
    from nocsforge.cli import main

    out = tmp_path / "new"
    rc = main(command(tmp_path, out))  # assets: an empty folder, a warning; fit: no such target
    assert rc == (0 if command is _assets else 2) and "Traceback" not in capsys.readouterr().err
    assert not (out / LOCK_NAME).exists()
    if rc:  # refused: the folder it made is gone again
        assert not out.exists()


# -- --force writes beside the user's files, never over them -----------------------------------
@pytest.mark.parametrize("users_file", ["preview.png", "train/00000/0001_color.png", "val/00000/0000_depth.png"])
def test_force_never_replaces_a_users_file(tmp_path, capsys, monkeypatch, users_file):
    import datagen.executors as ex
    from nocsforge.cli import main

    monkeypatch.setattr(ex, "run_frames", lambda *a, **k: pytest.fail("a frame was started"))
    out = tmp_path / "o"
    mine = out / users_file
    mine.parent.mkdir(parents=True)
    mine.write_bytes(b"the user's own")
    rc = main(["generate", "--out", str(out), "--frames", "3", "--val-frames", "1", "--force", "--no-progress",
               "--cache", str(tmp_path / "c")])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"error: {mine}: already there, not written by nocsforge, and this run would write it")
    assert mine.read_bytes() == b"the user's own"
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == [users_file]


def test_force_still_writes_beside_a_users_file(tmp_path, capsys, monkeypatch):
    import datagen.executors as ex
    from datagen.worker import FrameOutcome
    from nocsforge.cli import main

    monkeypatch.setattr(ex, "run_frames", lambda job, tasks, *a, **k: iter(
        [FrameOutcome(s, i, "skipped", "nothing_visible", f"{s}/{i}") for s, i in tasks]))
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    main(["generate", "--out", str(out), "--frames", "2", "--val-frames", "0", "--force", "--no-progress",
          "--no-preview", "--cache", str(tmp_path / "c")])
    assert (out / "notes.txt").read_text() == "mine" and (out / "manifest.json").is_file()


# -- a folder with a manifest: only files the manifest names are nocsforge's to replace ----------
def _tiny_run(out, tmp_path, *extra):
    from nocsforge.cli import main

    scene = tmp_path / "tiny.yaml"
    scene.write_text("camera: {width: 64, height: 48}\n")
    return main(["generate", "--scene", str(scene), "--out", str(out), "--frames", "2", "--val-frames", "0",
                 "--no-progress", "--cache", str(tmp_path / "c"), *extra])


@pytest.mark.slow
def test_a_users_preview_in_a_dataset_is_never_replaced(tmp_path, capsys):
    """The manifest names the preview nocsforge wrote (sha256): a rerun may replace that one;
    a preview.png of the user's (the same name, other bytes) is refused, and with --force kept."""
    import json

    out = tmp_path / "o"
    assert _tiny_run(out, tmp_path) == 0
    ours = (out / "preview.png").read_bytes()
    written = json.loads((out / "manifest.json").read_text())["written"]
    assert set(written) == {"preview.png"}
    assert _tiny_run(out, tmp_path) == 0  # its own preview: replaced by the same bytes, record kept
    assert (out / "preview.png").read_bytes() == ours
    assert json.loads((out / "manifest.json").read_text())["written"] == written
    (out / "preview.png").write_bytes(b"my own picture")
    capsys.readouterr()
    assert _tiny_run(out, tmp_path) == 2
    err = capsys.readouterr().err
    assert f"{out / 'preview.png'}: already there and not the preview nocsforge wrote" in err and "Traceback" not in err
    assert _tiny_run(out, tmp_path, "--force") == 0
    assert (out / "preview.png").read_bytes() == b"my own picture"
