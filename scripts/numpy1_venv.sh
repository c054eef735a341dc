#!/usr/bin/env bash
# Make (once) and print the path of a tiny venv holding numpy 1.23.5, the numpy the field's
# training code (SPD, HS-Pose, GPV-Pose) runs on: tests load our label pickles there to prove
# numpy 1.x reads them. Cached under .cache/ (git-ignored); set NOCSFORGE_NUMPY1_VENV to
# choose another folder. Exits 3 when PyPI cannot be reached, so callers can tell it apart.
#   usage: scripts/numpy1_venv.sh [PYTHON]   (default: the python3 on PATH)
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
venv="${NOCSFORGE_NUMPY1_VENV:-$here/.cache/numpy1-venv}"
py="${1:-python3}"
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import numpy, sys; sys.exit(numpy.__version__ != '1.23.5')" 2>/dev/null; then
    echo "$venv/bin/python"
    exit 0
fi
rm -rf "$venv.tmp"
"$py" -m venv "$venv.tmp" >&2
# a wheel only: building numpy 1.23 from source needs a compiler and minutes
if ! "$venv.tmp/bin/python" -m pip install --quiet --disable-pip-version-check --only-binary=:all: "numpy==1.23.5" >&2; then
    rm -rf "$venv.tmp"
    echo "numpy1_venv: cannot install numpy==1.23.5 from PyPI (offline, or no wheel for $("$py" --version 2>&1))" >&2
    exit 3
fi
rm -rf "$venv"
mv "$venv.tmp" "$venv"
# a venv's scripts name their own folder: rewrite after the move
sed -i "s#$venv.tmp#$venv#g" "$venv/bin/activate" "$venv/bin/pip"* 2>/dev/null || true
echo "$venv/bin/python"
