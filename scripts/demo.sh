#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main job on the built-in default data:
# simulate 20 s of the day02 sequence (OS1-128, 1024 columns, VN100 IMU) into an MCD-layout
# ROS1 bag with ground truth, then print its summary and check the ground truth with qlio eval.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${QLIO_DEMO_OUT:-$root/out/demo}"
"$root/scripts/setup-deps.sh"
"$root/scripts/build.sh"
qlio="${QLIO_BUILD_DIR:-$root/build}/cli/qlio"

echo "== qlio sim --sequence day02 --sensor ouster --duration 20 --out $out"
"$qlio" sim --sequence day02 --sensor ouster --duration 20 --out "$out"
echo "== qlio inspect --bag $out/day02.bag --profile mcd-ouster"
"$qlio" inspect --bag "$out/day02.bag" --profile mcd-ouster
echo "== qlio eval --gt $out/pose_inW.csv --est $out/groundtruth.tum (ground truth against itself)"
"$qlio" eval --gt "$out/pose_inW.csv" --est "$out/groundtruth.tum"
