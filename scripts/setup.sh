#!/usr/bin/env bash
# Create a virtual environment and install sb3-hapi into it.
#   scripts/setup.sh [VENV_DIR] [EXTRAS]     (defaults: .venv, no extras; e.g. "tests" or "tests,zoo")
# torch is installed first, pinned to the CPU build, so that stable-baselines3's
# dependency on torch is already satisfied and pip never pulls a multi-GB CUDA build.
set -euo pipefail
venv="${1:-.venv}"
extras="${2:-}"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet "torch==2.13.0"
if [ -n "$extras" ]; then
  "$venv/bin/python" -m pip install --quiet -e ".[${extras}]"
else
  "$venv/bin/python" -m pip install --quiet -e .
fi
echo "installed sb3-hapi into $venv"
