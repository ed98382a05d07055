#!/usr/bin/env bash
# The README's test command (after scripts/install.sh): the whole suite on CPU, slow tests included,
# as one pytest process. With arguments, one pytest run of exactly those arguments.
# One process is safe because the package keeps one OpenVINO Core per process
# (depthnet.runtime.openvino_runtime.shared_core; tests/test_signals_openvino.py covers the signal
# stack). Splitting the suite (`scripts/test.sh tests/test_[a-l]*.py` and the rest) is a choice
# for speed only. Exit status: pytest's (5, "no tests collected", included: it is not 0).
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
if [ "$#" -gt 0 ]; then
  exec "$PY" -m pytest -q "$@"
fi
exec "$PY" -m pytest -q --durations=10 tests
