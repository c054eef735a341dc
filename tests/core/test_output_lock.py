"""One writer per output folder: nocsforge_core.files.lock_output."""
from __future__ import annotations

import os

import pytest

from nocsforge_core.files import LOCK_NAME, lock_output

# (first holder, second comer, does the second get it)
_PAIRS = [("exclusive", "exclusive", False), ("exclusive", "shared", False), ("shared", "exclusive", False),
          ("shared", "shared", True)]


@pytest.mark.parametrize("first,second,ok", _PAIRS, ids=[f"{a}-then-{b}" for a, b, _ in _PAIRS])
def test_one_writer_per_folder(tmp_path, first, second, ok):
    a = lock_output(tmp_path, shared=first == "shared", log=pytest.fail)
    try:
        if ok:
            lock_output(tmp_path, shared=second == "shared", log=pytest.fail).release()
        else:
            with pytest.raises(ValueError) as err:
                lock_output(tmp_path, shared=second == "shared", log=pytest.fail)
            holder = f"pid {os.getpid()} on " if first == "exclusive" else "shards of one run"
            assert str(err.value).startswith(f"{tmp_path}: another nocsforge run ({holder}")
            assert "is writing into this folder" in str(err.value)
    finally:
        a.release()
    assert not (tmp_path / LOCK_NAME).exists()  # the last holder removes it
    lock_output(tmp_path, log=pytest.fail).release()  # and the folder is free again


@pytest.mark.parametrize("shared", [False, True], ids=["exclusive", "shared"])
def test_a_stale_lock_of_a_dead_run_is_reported_and_taken_over(tmp_path, shared):
    (tmp_path / LOCK_NAME).write_text("pid 999999 on elsewhere\n")  # a killed run: no process holds it
    logged = []
    lock = lock_output(tmp_path, shared=shared, log=logged.append)
    assert logged == [f"warning: {tmp_path / LOCK_NAME}: left by a run that ended without releasing it "
                      f"(pid 999999 on elsewhere); taken over"]
    lock.release()
    assert not (tmp_path / LOCK_NAME).exists()
