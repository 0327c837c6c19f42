#!/usr/bin/env bash
# One-step install for a fresh Debian machine: off-screen GL libraries, a virtual environment in .venv,
# PyTorch (CPU, pinned), the project with its test and lint tools, then a real off-screen render as a check.
set -euo pipefail
cd "$(dirname "$0")/.."

sudo_cmd=""
if [ "$(id -u)" -ne 0 ]; then sudo_cmd="sudo"; fi
gl_pkgs="libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglx-mesa0"
missing=""
for p in $gl_pkgs; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends $missing
fi

python="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[dev]"
.venv/bin/python -m worldgen.glcheck
