#!/usr/bin/env bash
# Update constraints.txt: resolve the newest versions that pyproject.toml's ranges allow, in a fresh environment
# (torch stays at its pin), and write them. Then run both test suites; tests/walker/test_content_golden.py must
# pass, or the update changes what the generator writes (docs/dataset.md, "Reproducibility").
set -euo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-python3}"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$python" -m venv "$tmp/env"
"$tmp/env/bin/python" -m pip install -q --upgrade pip
"$tmp/env/bin/python" -m pip install -q "torch==2.13.0"
"$tmp/env/bin/python" -m pip install -q -e ".[dev]"
{
  head -3 constraints.txt
  "$tmp/env/bin/python" -m pip freeze --exclude-editable | sed 's/+cpu$//'
} > "$tmp/constraints.txt"
mv "$tmp/constraints.txt" constraints.txt
echo "constraints.txt updated; now run: .venv/bin/python -m pytest && .venv/bin/python -m pytest -m slow"
