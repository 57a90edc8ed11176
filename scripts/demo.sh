#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main job on the built-in default data:
# simulate 20 s of the day02 sequence (OS1-128, 1024 columns, VN100 IMU) into an MCD-layout
# ROS1 bag with ground truth, run the central (float, FAST-LIO2-class) odometry on that bag, then
# the QLIO split as a hardware-in-the-loop run (`qlio run --hil`: the link emulator and the two
# daemons as processes over an emulated CAN FD 1M/5M bus, quantized residuals, quantized MAP), and
# print the headline figures: trajectory error against the ground truth (and against the same run
# in virtual time), latency per scan, link utilization and bits per frame, the capture.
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
echo "== qlio run --hil --link canfd:1M/5M --source bag:$out/day02.bag --duration 20 --out $out/hil --report $out/report"
# The main job: qlio-link (a CAN FD 1M/5M bus), qlio-host and qlio-coprocessor as three processes
# replaying the bag in real time, then the same configuration in virtual time for comparison.
# The run report (ATE table, trajectory plot, the capture's figures) goes to $out/report.
"$qlio" run --hil --link canfd:1M/5M --source "bag:$out/day02.bag" --profile mcd-ouster \
  --gt "$out/pose_inW.csv" --duration 20 --out "$out/hil" --report "$out/report"
echo "== qlio capture analyze $out/hil/capture.pcap (bits per LiDAR scan from the capture)"
"$qlio" capture analyze "$out/hil/capture.pcap"
