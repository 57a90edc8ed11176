#!/usr/bin/env bash
# Installs what is missing, builds, and runs every test. Exits non-zero on any failure.
#   scripts/test.sh                 normal build in build/
#   QLIO_SANITIZE=address,undefined scripts/test.sh   the same under ASan/UBSan (build-asan/)
# The normal run ends with 60 s of the decoder's fuzzer (scripts/fuzz.sh, when clang++ is present)
# and scripts/vcan-qemu.sh (SocketCAN and vcan inside a qemu VM).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup-deps.sh"

# Line tables only (-g1, cmake/QlioTargetOptions.cmake): backtraces and sanitizer reports keep
# file:line and the builds are faster; QLIO_DEBUG_INFO=full scripts/test.sh keeps the full -g.
cmake_args=("-DQLIO_DEBUG_INFO=${QLIO_DEBUG_INFO:-lines}")
build_dir="${QLIO_BUILD_DIR:-$root/build}"
if [ -n "${QLIO_SANITIZE:-}" ]; then
  build_dir="${QLIO_BUILD_DIR:-$root/build-asan}"
  cmake_args+=("-DQLIO_SANITIZE=$QLIO_SANITIZE" "-DQLIO_BUILD_BENCH=OFF")
fi
QLIO_BUILD_DIR="$build_dir" "$root/scripts/build.sh" "${cmake_args[@]}"

echo "== ctest ($build_dir)"
ctest --test-dir "$build_dir" --output-on-failure -j "$(nproc)" --timeout 900 -LE realtime
# The tests that measure real time (label realtime, run alone): up to three tries each, since a
# loaded machine can stretch one run past a tolerance, while a wrong model fails every try.
echo "== ctest realtime ($build_dir)"
ctest --test-dir "$build_dir" --output-on-failure -j "$(nproc)" --timeout 900 -L realtime \
  --repeat until-pass:3

# The decoder's libFuzzer target (clang + libFuzzer + ASan in build-fuzz/, from a seed corpus of
# valid messages): a crash or a broken decode property fails the run (normal build only).
if [ -z "${QLIO_SANITIZE:-}" ] && command -v clang++ >/dev/null; then
  echo "== scripts/fuzz.sh 60"
  "$root/scripts/fuzz.sh" 60
fi

# vcan needs a kernel with CAN, which this machine's may not have: the SocketCAN tests, the
# kernel's can-isotp and the daemons over vcan0 run in a qemu VM (normal build only).
if [ -z "${QLIO_SANITIZE:-}" ]; then
  echo "== scripts/vcan-qemu.sh"
  "$root/scripts/vcan-qemu.sh" --build-dir "$build_dir"
fi
