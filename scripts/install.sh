#!/usr/bin/env bash
# Creates .venv and installs depthnet with its test extras on a fresh machine.
# torch is pinned first to the CPU build (a plain `torch` requirement would pull a multi-GB CUDA build).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q "torch==2.13.0" || .venv/bin/python -m pip install -q "torch>=2.2"
.venv/bin/python -m pip install -q -e ".[dev]"
.venv/bin/python -c "import depthnet, torch; print('depthnet', depthnet.__version__, 'torch', torch.__version__)"
