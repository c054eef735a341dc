#!/usr/bin/env bash
# Installs everything nocsforge needs on a fresh Debian machine, idempotently:
# the Debian GL libraries for headless pyrender (EGL on Mesa llvmpipe) and Chromium (the headless
# render check of the HTML reports, scripts/screenshot_report.py), a venv in .venv,
# the pinned CPU build of torch first (a bare `torch` requirement would pull a multi-GB
# CUDA build), then the project in editable mode with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
SUDO=""
if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null; then SUDO=sudo; fi
need_pkgs=""
for p in libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libxrender1 libosmesa6; do
  dpkg -s "$p" >/dev/null 2>&1 || need_pkgs="$need_pkgs $p"
done
if [ -n "$need_pkgs" ]; then
  echo "[setup] installing Debian packages:$need_pkgs"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $need_pkgs >/dev/null
fi
# Chromium only renders the HTML reports in a check (its test skips without it): a failed
# install is a warning, never a failed setup.
if ! dpkg -s chromium >/dev/null 2>&1; then
  echo "[setup] installing Debian package: chromium"
  { [ -n "$need_pkgs" ] || $SUDO apt-get update -qq; } &&
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null ||
    echo "[setup] warning: chromium not installed; the headless report check will skip"
fi
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi
VPY=.venv/bin/python
if ! $VPY -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null; then
  echo "[setup] installing torch==2.13.0 (CPU)"
  $VPY -m pip install -q --upgrade pip
  $VPY -m pip install -q torch==2.13.0
fi
echo "[setup] installing nocsforge"
$VPY -m pip install -q -e '.[test,tensorboard]'
# The compatibility tests load our CAMERA25 label pickles under numpy 1.23 (the numpy of SPD,
# HS-Pose and GPV-Pose): make that small venv now, once (cached in .cache/numpy1-venv).
if ! bash scripts/numpy1_venv.sh "$VPY" >/dev/null; then
  echo "[setup] warning: no numpy 1.23 venv (PyPI unreachable?); the numpy-1.x pickle test will skip"
fi
echo "[setup] done: .venv/bin/nocsforge is ready"
