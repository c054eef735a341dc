"""The architecture holds: layers, no import cycles, module sizes, packaging.

Layers (pyproject.toml ``[tool.importlinter]``): the ``nocsforge`` core at the bottom,
``augment`` on it, ``datagen`` on augment, ``training`` on datagen, ``nocsforge.cli`` on top.
"""
from __future__ import annotations

import ast
import filecmp
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import grimp
import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from conftest import REPO

PACKAGES = ("nocsforge", "augment", "datagen", "training")
MAX_LINES = 500  # a longer module must say why at its top


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_import_linter_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    r = subprocess.run([str(exe), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_every_core_module_is_under_the_core_contract():
    contract = next(c for c in _pyproject()["tool"]["importlinter"]["contracts"] if c["type"] == "forbidden")
    core = {f"nocsforge.{p.stem}" for p in (REPO / "nocsforge").glob("*.py") if p.stem not in ("__init__", "cli")}
    assert core == set(contract["source_modules"]), "add new core modules to the forbidden contract"


def test_no_import_cycles_counting_function_level_imports():
    graph = grimp.build_graph(*PACKAGES)
    mods = sorted(m for m in graph.modules if not m.endswith(".__init__"))
    index = {m: i for i, m in enumerate(mods)}
    rows, cols = [], []
    for m in mods:
        for dep in graph.find_modules_directly_imported_by(m):
            # An import of a package means its __init__, which re-exports only: skip the
            # edge from a package's own modules back to it (not a cycle of code).
            if dep in index and not m.startswith(dep + "."):
                rows.append(index[m])
                cols.append(index[dep])
    adj = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(mods), len(mods)))
    n, labels = connected_components(adj, directed=True, connection="strong")
    cycles = [sorted(mods[i] for i in np.flatnonzero(labels == c)) for c in range(n) if (labels == c).sum() > 1]
    assert not cycles, f"import cycles: {cycles}"


def _modules():
    for pkg in PACKAGES:
        yield from sorted((REPO / pkg).rglob("*.py"))


def test_long_modules_state_why():
    offenders = []
    for path in _modules():
        n = len(path.read_text().splitlines())
        if n > MAX_LINES:
            doc = ast.get_docstring(ast.parse(path.read_text())) or ""
            if "lines" not in doc.lower():
                offenders.append(f"{path.relative_to(REPO)} ({n} lines)")
    assert not offenders, f"modules over {MAX_LINES} lines without a reason at the top: {offenders}"


def test_no_code_points_outside_the_repository():
    bad = [str(p.relative_to(REPO)) for p in _modules() if "../shared" in p.read_text()]
    assert not bad, f"references to files outside the repository: {bad}"


def test_builtin_resources_are_the_user_facing_files():
    """``nocsforge/builtin`` ships in the wheel; ``scenes/`` and ``configs/`` are the copies a
    user edits. They must not drift apart."""
    for name in ("scenes", "configs"):
        top, builtin = REPO / name, REPO / "nocsforge" / "builtin" / name
        top_files = sorted(p.relative_to(top) for p in top.rglob("*.yaml"))
        assert top_files == sorted(p.relative_to(builtin) for p in builtin.rglob("*.yaml"))
        for rel in top_files:
            assert filecmp.cmp(top / rel, builtin / rel, shallow=False), f"{name}/{rel} differs from its built-in copy"


@pytest.mark.slow
@pytest.mark.integration
def test_an_installed_wheel_generates_from_another_directory(tmp_path):
    """Built as a wheel and installed elsewhere, ``nocsforge generate`` finds its built-in
    scene, and only our four package names land in site-packages."""
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", ".venv", "out", "build", "*.egg-info",
                                                             "__pycache__", ".pytest_cache", ".hypothesis"))
    wheels = tmp_path / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(wheels), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    site = tmp_path / "site"
    (wheel,) = wheels.glob("nocsforge-*.whl")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    top = {p.name for p in site.iterdir() if not p.name.endswith((".dist-info", ".data")) and p.name != "bin"}
    assert top == set(PACKAGES), top
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = "import sys, nocsforge.cli; sys.exit(nocsforge.cli.main(sys.argv[1:]))"
    r = subprocess.run([sys.executable, "-c", code, "generate", "--out", "d", "--frames", "2", "--no-progress",
                        "--no-preview"], cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert (work / "d" / "train" / "00000" / "0000_meta.txt").is_file()
    r = subprocess.run([sys.executable, "-c", "import datagen; print(datagen.__file__)"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.strip().startswith(str(site)), "the installed copy, not the source tree, was imported"
