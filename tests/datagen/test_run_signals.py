"""Issue 27, round two: a run stopped by SIGTERM or SIGHUP, or whose parent dies, ends as Ctrl-C does.

SIGTERM / SIGHUP: the partial manifest, the summary, exit 143 / 129, no traceback, and the
rerun finishes the dataset byte-identical to an uninterrupted run (1 and 2 workers). A local
worker process whose run was killed exits instead of writing frames on its own. Shards of one
--out started with other settings are refused, never mixed.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from nocsforge_testing import REPO

from datagen.config import load_scene


def _stopped_by(signum: int):
    """A fake executor: one frame, then ``signum`` to this process, then frames forever."""
    from datagen.worker import FrameOutcome

    def run_frames(job, tasks, *a, **k):
        yield FrameOutcome("train", 0, "skipped", "nothing_visible", "train/0: nothing")
        os.kill(os.getpid(), signum)
        while True:
            time.sleep(0.01)
            yield FrameOutcome("train", 1, "skipped", "nothing_visible", "train/1: nothing")
    return run_frames


class Unhandled(Exception):
    """SIGTERM reached the test's own handler: the run did not handle it."""


@pytest.fixture(autouse=True)
def sigterm_guard():
    """A SIGTERM or SIGHUP the run leaves unhandled fails the test instead of killing pytest."""
    def unhandled(signum, frame):
        raise Unhandled(f"{signal.Signals(signum).name} was not handled by the run")

    before = {s: signal.signal(s, unhandled) for s in (signal.SIGTERM, signal.SIGHUP)}
    yield unhandled
    for s, h in before.items():
        signal.signal(s, h)


def _during_frames(monkeypatch, signum):
    import datagen.executors as ex

    monkeypatch.setattr(ex, "run_frames", _stopped_by(signum))


def _during_asset_checks(monkeypatch, signum):
    import datagen.generate as g

    def checked(*a, **k):
        os.kill(os.getpid(), signum)
        time.sleep(5)  # the handler raises long before this ends
    monkeypatch.setattr(g, "_checked_assets", checked)


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)], ids=["TERM", "HUP"])
@pytest.mark.parametrize("when, manifest", [(_during_frames, "partial"), (_during_asset_checks, None)])
def test_sigterm_ends_the_run_as_ctrl_c_does_and_exits_143(tmp_path, capsys, monkeypatch, sigterm_guard, when,
                                                           manifest, signum, code):
    from nocsforge.cli import main

    when(monkeypatch, signum)
    rc = main(["generate", "--out", str(tmp_path / "o"), "--frames", "3", "--no-progress", "--no-preview",
               "--cache", str(tmp_path / "c")])
    out, err = capsys.readouterr()
    assert rc == code, err
    assert "interrupted:" in err and "Traceback" not in err
    for s in (signal.SIGTERM, signal.SIGHUP):  # the run's handlers are gone with the run
        assert signal.getsignal(s) is sigterm_guard
    if manifest is None:  # before the first frame: the folder this run made is gone again
        assert not (tmp_path / "o").exists()
        return
    assert "status: partial (interrupted" in out and "skipped 1 x nothing_visible" in out
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["status"] == manifest


def test_generate_raises_run_terminated_a_keyboard_interrupt(tmp_path, monkeypatch):
    import datagen.generate as g

    _during_frames(monkeypatch, signal.SIGTERM)
    with pytest.raises(g.RunTerminated):
        g.generate(load_scene(), tmp_path / "o", frames=3, progress=False, preview=False,
                   cache_dir=tmp_path / "c", log=lambda s: None)
    assert issubclass(g.RunTerminated, KeyboardInterrupt) and g.RunTerminated.exit_code == 143


ORPHAN = r"""
import multiprocessing as mp, os, sys, time
sys.path.insert(0, {repo!r})

def child(parent, ready):
    from datagen.executors import exit_with_parent
    exit_with_parent(parent)
    open(ready, "w").write(str(os.getpid()))
    time.sleep(60)
    open(ready + ".late", "w").write("still running after the parent died")

if __name__ == "__main__":
    p = mp.get_context("spawn").Process(target=child, args=(os.getpid(), sys.argv[1]))
    p.start()
    while not os.path.exists(sys.argv[1]):
        if not p.is_alive():
            sys.exit("the child died before it was ready")
        time.sleep(0.02)
    os._exit(0)  # the parent dies without ending its child (as a SIGKILL would)
"""


def test_a_worker_process_exits_when_its_run_dies(tmp_path):
    script = tmp_path / "orphan.py"
    script.write_text(ORPHAN.format(repo=str(REPO)))
    ready = tmp_path / "ready"
    subprocess.run([sys.executable, str(script), str(ready)], check=True, timeout=60)
    pid = int(ready.read_text())
    deadline = time.time() + 10
    while time.time() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        if open(f"/proc/{pid}/stat").read().split(")")[-1].split()[0] == "Z":
            break  # a zombie: it exited, its new parent has not reaped it yet
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the worker outlived its parent")


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGKILL])
def test_a_real_run_with_two_workers_stopped_by(tmp_path, signum):
    """SIGKILL of the parent: its workers exit too and write no frame after it (SIGTERM and
    SIGHUP: test_a_stopped_run_resumes_to_the_same_bytes)."""
    scene = tmp_path / "small.yaml"
    scene.write_text("camera: {width: 96, height: 72}\n")
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "nocsforge.cli", "generate", "--scene", str(scene), "--out",
                          str(tmp_path / "o"), "--frames", "150", "--workers", "2", "--no-progress"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while not any((tmp_path / "o").glob("*/*/*_color.png")) and time.time() < deadline and p.poll() is None:
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before it could be stopped"
    workers = _children(p.pid)
    assert len(workers) >= 2, workers  # the pool is up (its first frame is on disk)
    p.send_signal(signum)
    p.wait(timeout=120)
    written = len(list((tmp_path / "o").glob("*/*/*_meta.txt")))  # when the parent has gone
    out, err = p.communicate(timeout=120)  # EOF once every process holding its pipes has gone too
    assert "Traceback" not in err, err
    if signum == signal.SIGTERM:
        assert p.returncode == 143, err
        assert "interrupted" in err and "frames written:" in out + err
        assert json.loads((tmp_path / "o" / "manifest.json").read_text())["status"] == "partial"
    deadline = time.time() + 20
    while any(_alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "workers outlived the run"
    assert len(list((tmp_path / "o").glob("*/*/*_meta.txt"))) == written  # no frame finished afterwards


RESUME_FRAMES = 20


def _run(scene, out, cache, workers: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "nocsforge.cli", "generate", "--scene", str(scene), "--out", str(out),
                             "--frames", str(RESUME_FRAMES), "--workers", str(workers), "--no-progress",
                             "--cache", str(cache)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """A small scene, its warm asset cache and the dataset of one uninterrupted run."""
    d = tmp_path_factory.mktemp("resume")
    scene = d / "small.yaml"
    scene.write_text("camera: {width: 64, height: 48}\n")
    p = _run(scene, d / "ref", d / "cache", 1)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    return scene, d / "cache", d / "ref"


@pytest.mark.slow
# Both signals and both worker counts, two runs: the handler is one for TERM and HUP (each is
# checked in-process by test_sigterm_ends_the_run_as_ctrl_c_does_and_exits_143), the pool differs.
@pytest.mark.parametrize("signum, workers", [(signal.SIGHUP, 2), (signal.SIGTERM, 1)], ids=["HUP-2", "TERM-1"])
def test_a_stopped_run_resumes_to_the_same_bytes(tmp_path, uninterrupted, signum, workers):
    """Stopped after its first frame: exit 128 + signal, the summary, a partial manifest, no
    traceback, no worker left; the same command then finishes the dataset byte-identical to
    the uninterrupted run."""
    from nocsforge_testing.compare import assert_same_bytes

    scene, cache, ref = uninterrupted
    out = tmp_path / "o"
    p = _run(scene, out, cache, workers)
    deadline = time.time() + 120
    while not any(out.glob("*/*/*_meta.txt")) and time.time() < deadline and p.poll() is None:
        time.sleep(0.01)
    assert p.poll() is None, "the run ended before it could be stopped"
    pool = _children(p.pid)
    assert workers == 1 or len(pool) >= 2, pool
    p.send_signal(signum)
    sout, err = p.communicate(timeout=120)
    assert p.returncode == 128 + signum, err
    assert "Traceback" not in err and "interrupted" in err and "frames written:" in sout + err, err
    deadline = time.time() + 20
    while any(_alive(w) for w in pool) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in pool), "workers outlived the run"
    assert json.loads((out / "manifest.json").read_text())["status"] == "partial"
    done = len(list(out.glob("*/*/*_meta.txt")))
    assert 0 < done < RESUME_FRAMES
    p = _run(scene, out, cache, workers)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert_same_bytes(ref, out)


def test_shards_with_other_settings_never_mix_in_one_out(tmp_path, monkeypatch):
    """Two shards of one --out started together with seeds 0 and 7: the second, checking while
    the first validates its assets, is refused naming the seed (it used to pass, and the
    manifest ended up naming one seed while the frames came from both)."""
    import datagen.executors as ex
    import datagen.generate as g
    from datagen.worker import FrameOutcome

    out = tmp_path / "o"
    real_checked = g._checked_assets
    second: list = []

    def checked(*a, **k):
        if not second:  # shard 0 is validating its assets: shard 1 starts now
            second.append(None)
            try:
                g.generate(load_scene(), out, frames=4, seed=7, shard="1/2", progress=False, preview=False,
                           cache_dir=tmp_path / "c", log=lambda s: None)
                second[0] = "accepted"
            except ValueError as err:
                second[0] = str(err)
        return real_checked(*a, **k)

    monkeypatch.setattr(g, "_checked_assets", checked)
    monkeypatch.setattr(ex, "run_frames", lambda job, tasks, *a, **k: iter(
        [FrameOutcome(s, i, "skipped", "nothing_visible", f"{s}/{i}") for s, i in tasks]))
    g.generate(load_scene(), out, frames=4, seed=0, shard="0/2", progress=False, preview=False,
               cache_dir=tmp_path / "c", log=lambda s: None)
    assert second[0] != "accepted" and "made with another seed" in second[0], second
    assert "\n" not in second[0]
    assert json.loads((out / "manifest.json").read_text())["seed"] == 0
