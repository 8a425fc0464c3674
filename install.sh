#!/usr/bin/env bash
# Install structprior into ./.venv (Python 3.11). Keeps a torch that is already installed
# (e.g. your CUDA build); otherwise installs torch 2.13.0 (the CPU build on our machines).
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3.11}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/pip install -q "torch==2.13.0"
.venv/bin/pip install -q -e ".[dev]"
echo "installed: $(.venv/bin/python -c 'import torch; print("torch", torch.__version__)')"
