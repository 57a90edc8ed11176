#!/usr/bin/env bash
# Fuzzes the QLIO protocol decoder (protocol/codec.hpp) with libFuzzer + ASan.
# Usage: scripts/fuzz.sh [seconds=60] [extra libFuzzer flags...]
# Configures a separate clang build in build-fuzz/ (coverage-instrumented libraries), builds
# fuzz_decode, writes a seed corpus of valid messages (fuzz/write_seeds.cpp) and runs the fuzzer.
# Crashes are written to build-fuzz/artifacts/; the grown corpus is kept in build-fuzz/corpus/.
set -euo pipefail

seconds=${1:-60}
shift || true
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
build=$root/build-fuzz

CXX=clang++ cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DQLIO_BUILD_TESTS=OFF -DQLIO_BUILD_BENCH=OFF -DQLIO_DEBUG_INFO=lines \
  -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link,address -fno-omit-frame-pointer" >/dev/null
cmake --build "$build" -j2 --target fuzz_decode fuzz_write_seeds

seeds=$build/seeds
rm -rf "$seeds"
mkdir -p "$seeds" "$build/corpus" "$build/artifacts"
"$build/fuzz/fuzz_write_seeds" "$seeds"

"$build/fuzz/fuzz_decode" -max_total_time="$seconds" -print_final_stats=1 \
  -artifact_prefix="$build/artifacts/" "$@" "$build/corpus" "$seeds"
