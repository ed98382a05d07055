#!/usr/bin/env bash
# Runs a command as on an AVX2-only x86 CPU (AVX2 and FMA; no AVX-512, no VNNI, no AMX): every
# Python process the command starts runs under qemu-user with that CPU model, and, in a private
# mount namespace, /proc/cpuinfo lists only the flags such a CPU has. py-cpuinfo, OpenVINO and
# PyTorch then report that CPU, and their kernels take its code paths.
#
# For the arithmetic and the behaviour of that CPU class (int8 saturation in 16-bit sums, the
# `auto` choice, the runtimes' reports), never for its speed: emulated code runs 100-1000x slower.
#
#   bash bench/emulate_avx2.sh [--cpu EPYC-Rome] -- .venv/bin/python -m depthnet info
#
# Needs root (unshare, mount --bind), x86_64, and qemu-user 7.2 or newer (AVX2 in its TCG;
# Debian: apt-get install qemu-user). The interpreter is .venv/bin/python's (or $PYTHON's).
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=EPYC-Rome
while [ $# -gt 0 ]; do
  case "$1" in
    --cpu) MODEL=$2; shift 2 ;;
    --) shift; break ;;
    *) break ;;
  esac
done
if [ $# -eq 0 ]; then
  echo "usage: bash bench/emulate_avx2.sh [--cpu MODEL] -- COMMAND [ARGS...]" >&2
  exit 2
fi
command -v qemu-x86_64 >/dev/null || { echo "emulate_avx2: qemu-x86_64 not found (apt-get install qemu-user)" >&2; exit 3; }
[ "$(uname -m)" = x86_64 ] || { echo "emulate_avx2: needs an x86_64 host" >&2; exit 3; }
[ "$(id -u)" = 0 ] || { echo "emulate_avx2: needs root (unshare -m, mount --bind)" >&2; exit 3; }
PY=$(realpath "${PYTHON:-.venv/bin/python}")
LIBDIR=$(dirname "$(dirname "$PY")")/lib
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
cp "$PY" "$TMP/python-real"
# the flags an AVX2-only CPU lacks, as /proc/cpuinfo spells them
sed -E '/^flags/ s/ (avx512[a-z0-9_]*|amx[a-z0-9_]*|avx_vnni[a-z0-9_]*|avx_ifma|avx_ne_convert|vaes|vpclmulqdq|gfni|movdiri|movdir64b)\b//g' \
  /proc/cpuinfo > "$TMP/cpuinfo"
cat > "$TMP/python" <<EOF
#!/usr/bin/env bash
# the interpreter under qemu-user's $MODEL; \$0 keeps the path it was called by (its venv)
export LD_LIBRARY_PATH="$LIBDIR\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
exec qemu-x86_64 -cpu "$MODEL" -0 "\$0" "$TMP/python-real" "\$@" 2> >(grep -v "TCG doesn't support requested feature" >&2)
EOF
chmod +x "$TMP/python"
echo "emulate_avx2: $MODEL under qemu-user (for arithmetic and behaviour, not speed)" >&2
unshare -m bash -c 'mount --bind "$1" /proc/cpuinfo && mount --bind "$2" "$3" && shift 3 && "$@"' \
  emulate_avx2 "$TMP/cpuinfo" "$TMP/python" "$PY" "$@"
