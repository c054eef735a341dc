"""What the tests share that is not a fixture: the repository root, the small model settings
of the training tests, and the fixture-data writers of the sub-modules (``synthetic_data``:
datasets in the nocsforge and CAMERA25 layouts; ``mesh_shapes``: meshes in known conventions;
``pose_batches``: pose batches for the augmentation tests; ``compare``: dataset comparisons).

A plain package on the test path (``pythonpath = ["tests"]`` in ``pyproject.toml``), so no test
imports ``conftest`` or another test module.
"""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# The baseline's params for tests that train or run a model: small enough to train in seconds.
TINY_MODEL = {"n_sample": 32, "width": 8, "centres": [8, 4], "neighbours": [8, 4], "embed_dim": 4}
# Twice as wide, for the tests that assert learning within a fixed number of steps
# (training/test_train, training/test_model): their thresholds were set with this capacity.
SMALL_MODEL = {**TINY_MODEL, "n_sample": 64, "width": 16, "centres": [16, 8]}
