#!/usr/bin/env bash
# Set up hricell on a fresh Debian machine: system packages, .venv, Python packages.
# Called by `make demo`, `make test` and `make bench`; safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=$(grep -v '^\s*#' scripts/apt-packages.txt | xargs)
missing=()
for pkg in $APT_PACKAGES; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${missing[*]}"
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# A Python >= 3.11 with venv support: the one on PATH if it qualifies, else Debian's.
PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys, venv, ensurepip; assert sys.version_info >= (3, 11)' 2>/dev/null; then
  PY=/usr/bin/python3
fi
"$PY" -c 'import sys; assert sys.version_info >= (3, 11), sys.version' || {
  echo "setup: hricell needs Python >= 3.11; found $("$PY" --version)" >&2; exit 1; }

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $("$PY" --version)"
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# A venv made before hricell moved to opencv-python-headless still has the contrib
# build: both install the module cv2, so the old one goes first.
if .venv/bin/python -m pip show -q opencv-contrib-python-headless >/dev/null 2>&1; then
  .venv/bin/python -m pip uninstall -y -q opencv-contrib-python-headless
fi
.venv/bin/python -m pip install -q -c constraints.txt -e '.[dev]'
# The compiled kernels are not made here: `hricell demo` and `hricell launch` compile
# theirs before any service starts (the warm-up), `make test` into a cache of its own.
echo "setup: ready ($(.venv/bin/python --version), hricell $(.venv/bin/python -c 'import importlib.metadata as m; print(m.version("hricell"))'))"
