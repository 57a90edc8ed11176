# Sourced by the bench runners: the repository root, the qlio binary, the output directory
# ($1 or a temporary one) and the simulated duration. Sets bench_cleanup=1 when the output
# directory is temporary (the runner removes it at the end).
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
qlio="${QLIO_BUILD_DIR:-$root/build}/cli/qlio"
bench_cleanup=0
if [ -n "${1:-}" ]; then out="$1"; else out="$(mktemp -d)"; bench_cleanup=1; fi
duration="${QLIO_BENCH_DURATION:-60}"
[ -x "$qlio" ] || { echo "build first: scripts/build.sh" >&2; exit 1; }
mkdir -p "$out"
