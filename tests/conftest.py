"""Shared fixtures and settings of the test suite.

Markers (registered in pyproject.toml): ``slow`` (more than a few seconds: trainings,
multi-process runs, end-to-end generation) and ``integration`` (runs a whole command or
several stages together). ``pytest -m "not slow"`` is the quick loop; the README's plain
``pytest`` runs everything.

Shared constants and fixture-data writers are in the ``nocsforge_testing`` package next to
this file (``from nocsforge_testing import REPO``); this file holds fixtures only.
"""
from __future__ import annotations

import pytest



@pytest.fixture(autouse=True)
def _private_asset_cache(tmp_path_factory, monkeypatch):
    """Runs default to the user's asset cache ($XDG_CACHE_HOME/nocsforge): each test gets its
    own, so no test writes to the real home cache or sees another test's entries."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg-cache")))


@pytest.fixture(autouse=True)
def one_torch_thread():
    """torch on one CPU thread for every test, restored afterwards: the same numbers whatever
    the core count, and far faster on a shared 2-core machine (two threads there made 60
    steps of a tiny autoencoder take 20 s instead of 0.4 s, spinning on the busy cores).
    Training runs set their own ``threads`` from their config."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
