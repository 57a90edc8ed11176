#!/usr/bin/env bash
# Installs what is missing, builds, and runs every test. Exits non-zero on any failure.
#   scripts/test.sh                 normal build in build/
#   QLIO_SANITIZE=address,undefined scripts/test.sh   the same under ASan/UBSan (build-asan/)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup-deps.sh"

cmake_args=()
build_dir="${QLIO_BUILD_DIR:-$root/build}"
if [ -n "${QLIO_SANITIZE:-}" ]; then
  build_dir="${QLIO_BUILD_DIR:-$root/build-asan}"
  cmake_args+=("-DQLIO_SANITIZE=$QLIO_SANITIZE" "-DQLIO_BUILD_BENCH=OFF")
fi
QLIO_BUILD_DIR="$build_dir" "$root/scripts/build.sh" "${cmake_args[@]}"

echo "== ctest ($build_dir)"
ctest --test-dir "$build_dir" --output-on-failure -j "$(nproc)" --timeout 900
