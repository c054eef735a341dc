"""The architecture holds: layers, no import cycles, module sizes, thin faces, packaging, and a
test tree that mirrors the packages.

Layers (pyproject.toml ``[tool.importlinter]``), bottom to top: ``nocsforge_core``, ``augment``,
``nocsforge_readers``, ``datagen``, ``training`` (which does not import datagen), ``studies``,
``nocsforge`` (the CLI and the Python API).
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

from nocsforge_testing import REPO

PACKAGES = ("nocsforge_core", "augment", "nocsforge_readers", "datagen", "training", "studies", "nocsforge")
MAX_LINES = 500  # a longer module must say why at its top


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_import_linter_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    r = subprocess.run([str(exe), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_the_layer_contract_names_every_package_in_order():
    contracts = _pyproject()["tool"]["importlinter"]["contracts"]
    layers = next(c for c in contracts if c["type"] == "layers")["layers"]
    assert layers == list(reversed(PACKAGES))
    assert set(_pyproject()["tool"]["importlinter"]["root_packages"]) == set(PACKAGES)
    forbidden = next(c for c in contracts if c["type"] == "forbidden")
    assert forbidden["source_modules"] == ["training"] and forbidden["forbidden_modules"] == ["datagen"]


def test_every_package_folder_is_a_layer():
    """A new top-level package must join the layers (and the wheel)."""
    ours = {p.parent.name for p in REPO.glob("*/__init__.py")}
    assert ours == set(PACKAGES), ours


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
    """``nocsforge_core/builtin`` ships in the wheel; ``scenes/`` and ``configs/`` are the copies a
    user edits. They must not drift apart."""
    for name in ("scenes", "configs"):
        top, builtin = REPO / name, REPO / "nocsforge_core" / "builtin" / name
        top_files = sorted(p.relative_to(top) for p in top.rglob("*.yaml"))
        assert top_files, f"no {name}/*.yaml"
        assert top_files == sorted(p.relative_to(builtin) for p in builtin.rglob("*.yaml"))
        for rel in top_files:
            assert filecmp.cmp(top / rel, builtin / rel, shallow=False), f"{name}/{rel} differs from its built-in copy"


@pytest.mark.slow
@pytest.mark.integration
def test_an_installed_wheel_generates_from_another_directory(tmp_path):
    """Built as a wheel and installed elsewhere, ``nocsforge generate`` finds its built-in
    scene, and only our own package names land in site-packages."""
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


def _imports_in_fresh_process(code: str) -> set[str]:
    r = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(' '.join(sorted(sys.modules)))"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return set(r.stdout.split())


FACES = (
    "nocsforge",          # the face resolves its names on first use
    "nocsforge.cli",      # `nocsforge generate` does not pay for torch
    "studies",
    "studies.gap",        # the face of the gap report: no torch, no models
    "studies.fit",
    "nocsforge_readers",  # reading a dataset needs neither models nor the loop
    "datagen",
)


def test_package_faces_are_thin():
    """Importing every face together (one fresh interpreter: if the union is light, each is)
    imports neither torch nor pyrender nor the models and the training loop."""
    mods = _imports_in_fresh_process("\n".join(f"import {face}" for face in FACES))
    heavy = sorted(m for m in mods if m in ("torch", "pyrender") or m.startswith(("training.models", "training.loop")))
    assert not heavy, f"importing {', '.join(FACES)} imports {heavy}"


def test_no_test_imports_conftest_or_another_test_module():
    bad = []
    for path in sorted((REPO / "tests").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            bad += [f"{path.relative_to(REPO)}: {n}" for n in names if n.split(".")[0] == "conftest" or
                    n.split(".")[-1].startswith("test_")]
    assert not bad, bad


def test_the_test_tree_mirrors_the_packages():
    folders = {p.name for p in (REPO / "tests").iterdir() if p.is_dir() and not p.name.startswith((".", "_"))}
    mirrors = {"core": "nocsforge_core", "readers": "nocsforge_readers"}
    assert {mirrors.get(f, f) for f in folders - {"nocsforge_testing"}} <= set(PACKAGES), folders
    loose = sorted(p.name for p in (REPO / "tests").glob("test_*.py"))
    assert not loose, f"tests outside a package folder: {loose}"
