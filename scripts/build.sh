#!/usr/bin/env bash
# Configures and builds qlio into build/ (or $QLIO_BUILD_DIR). Extra arguments go to CMake,
# e.g. scripts/build.sh -DQLIO_SANITIZE=address,undefined
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="${QLIO_BUILD_DIR:-$root/build}"
jobs="${QLIO_JOBS:-$(nproc)}"
cmake -S "$root" -B "$build_dir" -DCMAKE_BUILD_TYPE="${QLIO_BUILD_TYPE:-RelWithDebInfo}" "$@" >/dev/null
cmake --build "$build_dir" -j "$jobs"
