#!/usr/bin/env bash
# One-step install for a fresh Debian machine: off-screen GL libraries, a C++ compiler (torch.compile builds
# its CPU kernels with it: mcloc-train --compile, the generative plugins' "compile" option), a virtual
# environment in .venv, PyTorch (CPU, pinned), the project with its test and lint tools, bubblewrap (the
# sandbox of mcloc-bench run --sandbox), then a real off-screen render as a check.
set -euo pipefail
cd "$(dirname "$0")/.."

sudo_cmd=""
if [ "$(id -u)" -ne 0 ]; then sudo_cmd="sudo"; fi
python="${PYTHON:-python3}"
pkgs="libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglx-mesa0 g++ bubblewrap"
py_include=$("$python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
[ -f "$py_include/Python.h" ] || pkgs="$pkgs python3-dev"  # compiled kernels include Python.h
missing=""
for p in $pkgs; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends $missing
fi

[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -c constraints.txt "torch==2.13.0"
.venv/bin/python -m pip install -q -c constraints.txt -e ".[dev]"  # exact, tested versions (scripts/lock.sh updates them)
.venv/bin/python -m worldgen.glcheck
# torch.compile end to end (it needs the compiler and Python.h above)
.venv/bin/python -c "import torch; f = torch.compile(lambda x: x * 2 + 1); assert float(f(torch.ones(4)).sum()) == 12.0; print('torch.compile: ok')"
