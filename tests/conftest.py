"""Shared fixtures and settings of the test suite.

Markers (registered in pyproject.toml): ``slow`` (more than a few seconds: trainings,
multi-process runs, end-to-end generation) and ``integration`` (runs a whole command or
several stages together). ``pytest -m "not slow"`` is the quick loop; the README's plain
``pytest`` runs everything.
"""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
