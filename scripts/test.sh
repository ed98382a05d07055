#!/usr/bin/env bash
# The README's test command (after scripts/install.sh): the whole suite on CPU, slow tests
# included, as two pytest processes side by side. With arguments, one pytest run of exactly
# those arguments (`bash scripts/test.sh tests/test_safety.py -x`).
#
# Why two: run alone, the suite keeps about one of two cores busy (most tests wait on a child
# process, a socket or a real-time loop), so the long compute-bound files (HEAVY: the quickstart
# training, the bench smoke runs, the NNCF quantisations, the exporters) run in a second process
# beside the rest. Each process has its own temporary folder (--basetemp) and its own report;
# the status is 0 only when both are 0 (pytest's 5, "no tests collected", fails). One process
# per group is safe because the package keeps one OpenVINO Core per process
# (depthnet.runtime.openvino_runtime.shared_core; tests/test_signals_openvino.py covers the
# signal stack). A test file not named in HEAVY runs in the second group.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
if [ "$#" -gt 0 ]; then
  exec "$PY" -m pytest -q "$@"
fi

HEAVY=(
  tests/test_train_convergence.py
  tests/test_bench_cpu_class.py
  tests/test_bench_scripts.py
  tests/test_openvino.py
  tests/test_export.py
  tests/test_train.py
  tests/test_train_cli.py
  tests/test_api.py
)
REST=()
for f in tests/test_*.py; do
  case " ${HEAVY[*]} " in *" $f "*) ;; *) REST+=("$f") ;; esac
done
for f in "${HEAVY[@]}"; do
  [ -f "$f" ] || { echo "scripts/test.sh: HEAVY names $f, which does not exist" >&2; exit 2; }
done

TMP=$(mktemp -d "${TMPDIR:-/tmp}/depthnet-tests.XXXXXX")
HEAVY_LOG="$TMP/heavy.log"
# job control: the background group is its own process group, so SIGINT is not ignored in it
# (a non-interactive shell starts background jobs with SIGINT ignored; the signal tests need it)
set -m
"$PY" -m pytest -q --durations=10 --basetemp="$TMP/heavy" -p no:cacheprovider "${HEAVY[@]}" \
  >"$HEAVY_LOG" 2>&1 &
HEAVY_PID=$!
stop_heavy() { kill -INT -- "-$HEAVY_PID" 2>/dev/null; wait "$HEAVY_PID" 2>/dev/null; }
trap 'stop_heavy; exit 130' INT
trap 'stop_heavy; exit 143' TERM
set +m
echo "== tests, group 1 of 2 (${#REST[@]} files; group 2, ${#HEAVY[@]} long files, runs beside it: $HEAVY_LOG) =="
"$PY" -m pytest -q --durations=10 --basetemp="$TMP/rest" "${REST[@]}"
rest_rc=$?
echo "== tests, group 2 of 2 (${HEAVY[*]}) =="
wait "$HEAVY_PID"
heavy_rc=$?
trap - INT TERM
cat "$HEAVY_LOG"
echo "== tests: group 1 exit $rest_rc, group 2 exit $heavy_rc =="
if [ "$rest_rc" -eq 0 ] && [ "$heavy_rc" -eq 0 ]; then rm -rf "$TMP"; fi  # kept for a look after a failure
if [ "$rest_rc" -ne 0 ]; then exit "$rest_rc"; fi
exit "$heavy_rc"
