#!/usr/bin/env bash
# Creates the Python environment with PyTorch and pykan that the reference
# scripts in this folder need (not CI: the default torch wheel pulls ~5 GB of
# CUDA libraries even for CPU use). Default location: venv/ in the crate
# root, which `kanodo bench` finds on its own; elsewhere, point
# KANODO_REFERENCE_PYTHON at its bin/python.
#
#   scripts/reference/setup.sh [VENV_DIR]
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
venv="${1:-$root/venv}"
python3 -m venv "$venv"
"$venv/bin/pip" install --upgrade pip
# pykan imports all of these at import time.
"$venv/bin/pip" install torch pykan numpy scikit-learn pyyaml matplotlib tqdm pandas sympy
"$venv/bin/python" -c 'import torch, kan; print("torch", torch.__version__, "pykan ok")'
echo "reference python: $venv/bin/python"
