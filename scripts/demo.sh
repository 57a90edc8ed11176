#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main job on the built-in default data:
# simulate 20 s of the day02 sequence (OS1-128, 1024 columns, VN100 IMU) into an MCD-layout
# ROS1 bag with ground truth, run the central (float, FAST-LIO2-class) odometry on that bag, then
# the QLIO split (co-processor and host over a virtual SPI 10 MHz link, quantized residuals,
# quantized MAP), and print the headline figures: trajectory error against the ground truth,
# bytes and bits per measurement that crossed the link, encode/decode time and latency per scan.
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
echo "== qlio run --mode central --source bag:$out/day02.bag --gt $out/pose_inW.csv --out $out/central"
"$qlio" run --mode central --source "bag:$out/day02.bag" --profile mcd-ouster \
  --gt "$out/pose_inW.csv" --out "$out/central"
echo "== qlio eval --gt $out/pose_inW.csv --est $out/central/trajectory.tum"
"$qlio" eval --gt "$out/pose_inW.csv" --est "$out/central/trajectory.tum"
echo "== qlio run --mode qlio --link spi:10M --source bag:$out/day02.bag --gt $out/pose_inW.csv --out $out/qlio"
"$qlio" run --mode qlio --link spi:10M --source "bag:$out/day02.bag" --profile mcd-ouster \
  --gt "$out/pose_inW.csv" --out "$out/qlio"
