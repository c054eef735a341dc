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
