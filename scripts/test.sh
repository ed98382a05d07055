#!/usr/bin/env bash
# The README's test command (after scripts/install.sh): the whole suite on CPU, slow tests included.
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m pytest -q --durations=15 "$@"
