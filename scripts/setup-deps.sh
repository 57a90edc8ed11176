#!/usr/bin/env bash
# Installs every Debian 12 package qlio builds, tests or runs with.
# Non-interactive and idempotent: packages already installed are skipped.
set -euo pipefail

PACKAGES=(
  # toolchain
  build-essential cmake ninja-build pkg-config git clang-format clang libclang-rt-14-dev
  # core libraries
  libeigen3-dev libyaml-cpp-dev libcli11-dev libspdlog-dev libfmt-dev nlohmann-json3-dev
  # ROS1 bags (C++ reader/writer and the Python peer used as a test oracle)
  librosbag-storage-dev libsensor-msgs-dev libstd-msgs-dev
  python3-rosbag python3-genpy python3-genmsg python3-numpy python3-sensor-msgs
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev time
  # point-cloud compression baseline, and the sweep runner
  libdraco-dev parallel
  # links and captures: Asio, libpcap, the peer tools the capture tests check against
  libboost-dev libpcap-dev tshark can-utils python3-can
  # plots of capture analyses and run reports (PNG through the pngcairo terminal)
  gnuplot-nox
  # vcan in a VM (scripts/vcan-qemu.sh): qemu, Debian's kernel with its CAN modules, busybox
  qemu-system-x86 linux-image-amd64 busybox-static cpio iproute2 bc
)

missing=()
for pkg in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$pkg")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "setup-deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi

echo "setup-deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
# tshark's package asks whether non-root users may capture; answer no without a prompt.
echo "wireshark-common wireshark-common/install-setuid boolean false" | $SUDO debconf-set-selections
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
