"""Issue 27, round two: ``audit --executor ray`` with no cluster reachable is one line, up front.

Each row is an address no Ray cluster answers at; the check must fail before any data is
generated or extracted, within a few seconds, naming the address and what to do.
"""
from __future__ import annotations

import socket
import time
import warnings

import pytest

from nocsforge_testing import REPO

from studies.config import AuditError, load_audit_config


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # free once closed: nothing listens there


PORT = _closed_port()


@pytest.mark.parametrize("address, named", [
    ("auto", "--address auto finds no running Ray cluster"),
    (f"127.0.0.1:{PORT}", f"no Ray cluster answers at 127.0.0.1:{PORT}"),
    (f"ray://127.0.0.1:{PORT}", f"no Ray cluster answers at ray://127.0.0.1:{PORT}"),
    ("127.0.0.1:port", "port 'port' is no number"),
])
def test_an_unreachable_ray_cluster_is_one_line_before_any_work(tmp_path, monkeypatch, address, named):
    import studies.audit as audit

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path / "ray"))  # no cluster of this machine's is found

    def work(*a, **k):
        raise AssertionError("work started before the executor was checked")

    monkeypatch.setattr(audit, "ensure_data", work)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the smoke config's one seed
        cfg = load_audit_config(REPO / "configs" / "studies" / "study_smoke.yaml")
    cfg = cfg.model_copy(update={"executor": "ray", "address": address, "out": tmp_path / "out"})
    t0 = time.perf_counter()
    with pytest.raises(AuditError) as err:
        audit.execute_audit(cfg, log=lambda s: None)
    text = str(err.value)
    assert named in text and "ray start --head" in text and "\n" not in text
    assert time.perf_counter() - t0 < 10 and not (tmp_path / "out").exists()


def test_a_local_executor_or_a_local_ray_needs_no_cluster():
    from studies.runs import check_executor

    check_executor("local", "127.0.0.1:1")
    check_executor("ray", None)
    check_executor("ray", "local")


ORPHANED_POOL = r"""
import os, sys, time
sys.path.insert(0, {repo!r})

def work(ready):
    open(ready, "w").write(str(os.getpid()))
    time.sleep(60)
    open(ready + ".late", "w").write("still training after the study died")

if __name__ == "__main__":
    from studies.runs import training_pool
    pool = training_pool(1)
    pool.submit(work, sys.argv[1])
    while not os.path.exists(sys.argv[1]):
        time.sleep(0.02)
    os._exit(0)  # the study dies without ending its pool (as a SIGKILL would)
"""


def test_a_killed_study_leaves_no_training_running(tmp_path):
    """The study's training processes (studies.runs.training_pool) end with the study: a study
    killed once left its two trainings running, orphaned, until they finished."""
    import os
    import subprocess
    import sys

    script = tmp_path / "pool.py"
    script.write_text(ORPHANED_POOL.format(repo=str(REPO)))
    ready = tmp_path / "ready"
    subprocess.run([sys.executable, str(script), str(ready)], check=True, timeout=120)
    pid = int(ready.read_text())
    for _ in range(200):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"training process {pid} outlived the study")
    assert not (tmp_path / "ready.late").exists()
