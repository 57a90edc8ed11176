#!/usr/bin/env bash
# vcan in a throw-away VM: boots Debian's linux-image-amd64 kernel in qemu-system-x86_64 (software
# emulation, no KVM needed) with an initramfs built here from Debian packages (busybox-static,
# the kernel's can, can-raw, can-isotp, can-dev and vcan modules, iproute2, can-utils) and the
# project's binaries with their shared libraries. Inside, vcan0 and vcan1 are created with the CAN
# FD MTU (72) and the checks below run; their output comes back over the serial console.
#
#   scripts/vcan-qemu.sh [--build-dir DIR] [--keep] [--shell-checks FILE]
#
# --build-dir  where the project's binaries are (default: build)
# --keep       keep the work directory (initramfs, console log) and print its path
# --shell-checks FILE  run FILE (a busybox sh script) inside the VM instead of the built-in checks
# Exits non-zero when the VM cannot boot or any check fails. Needs: qemu-system-x86, linux-image-amd64,
# busybox-static, cpio, iproute2, can-utils (scripts/setup-deps.sh installs them).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="$root/build"
keep=0
checks_file=""
while [ $# -gt 0 ]; do
  case "$1" in
    --build-dir) build_dir="$(cd "$2" && pwd)"; shift 2 ;;
    --keep) keep=1; shift ;;
    --shell-checks) checks_file="$(realpath "$2")"; shift 2 ;;
    -h|--help) sed -n 2,16p "$0"; exit 0 ;;
    *) echo "vcan-qemu: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done

fail() { echo "vcan-qemu: $*" >&2; exit 1; }
need() { command -v "$1" >/dev/null || fail "'$1' not found: run scripts/setup-deps.sh"; }
need qemu-system-x86_64
need cpio
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || fail "busybox not found: run scripts/setup-deps.sh"

# The newest installed Debian kernel and its modules.
kernel="$(ls -1 /boot/vmlinuz-* 2>/dev/null | sort -V | tail -1 || true)"
[ -n "$kernel" ] || fail "no /boot/vmlinuz-*: install linux-image-amd64 (scripts/setup-deps.sh)"
kver="${kernel#/boot/vmlinuz-}"
moddir="/lib/modules/$kver/kernel"
[ -d "$moddir" ] || fail "modules of kernel $kver not found in $moddir"

work="$(mktemp -d /tmp/qlio-vcan.XXXXXX)"
cleanup() { if [ "$keep" = 1 ]; then echo "vcan-qemu: work directory $work"; else rm -rf "$work"; fi; }
trap cleanup EXIT
rootfs="$work/rootfs"
mkdir -p "$rootfs"/{bin,sbin,lib,lib64,proc,sys,dev,tmp,mod,qlio,etc,run}

# Copies a binary and the shared libraries it loads into the rootfs.
copy_with_libs() {
  local bin="$1" dest="$2"
  cp -L "$bin" "$rootfs/$dest/"
  ldd "$bin" 2>/dev/null | awk '$2 == "=>" && $3 ~ /^\// {print $3} $1 ~ /^\// {print $1}' | while read -r lib; do
    mkdir -p "$rootfs$(dirname "$lib")"
    [ -e "$rootfs$lib" ] || cp -L "$lib" "$rootfs$lib"
  done
}

busybox="$(command -v busybox)"
cp "$busybox" "$rootfs/bin/busybox"
for applet in sh mount mkdir cat echo ls sleep poweroff insmod grep wc head tail seq sed tr \
  timeout dd cmp od printf true false test kill date rm env stat; do
  ln -sf busybox "$rootfs/bin/$applet"
done
copy_with_libs "$(command -v ip)" sbin
for tool in candump cansend cangen isotpsend isotprecv isotpdump; do
  if command -v "$tool" >/dev/null; then copy_with_libs "$(command -v "$tool")" bin; fi
done
for mod in net/can/can.ko net/can/can-raw.ko net/can/can-isotp.ko drivers/net/can/dev/can-dev.ko \
  drivers/net/can/vcan.ko; do
  [ -f "$moddir/$mod" ] || fail "kernel module $mod missing in $moddir"
  cp "$moddir/$mod" "$rootfs/mod/"
done
# The project's binaries (whatever is built), run by the checks when present.
for bin in tests/test_link link/qlio-link link/qlio-isotp daemons/qlio-coprocessor daemons/qlio-host; do
  if [ -x "$build_dir/$bin" ]; then copy_with_libs "$build_dir/$bin" qlio; fi
done
# A 3 s Livox bag and the profiles, for a two-process run of the daemons over vcan0.
if [ -x "$build_dir/cli/qlio" ]; then
  "$build_dir/cli/qlio" sim --sequence day02 --sensor livox --duration 3 \
    --out "$rootfs/qlio/data" >"$work/sim.log" 2>&1 || fail "simulating the vcan run's bag failed"
  mkdir -p "$rootfs/qlio/config" && cp "$root"/config/*.yaml "$rootfs/qlio/config/"
  # rosbag_storage finds its encryptor plugin through pluginlib/rospack: its package files and the
  # plugin library (with the libraries it loads) must be there too.
  plugin=/usr/lib/x86_64-linux-gnu/ros/librosbag_default_encryption_plugins.so
  if [ -d /usr/share/rosbag_storage ] && [ -f "$plugin" ]; then
    mkdir -p "$rootfs/usr/share" "$rootfs/usr/lib/x86_64-linux-gnu/ros"
    cp -r /usr/share/rosbag_storage "$rootfs/usr/share/"
    copy_with_libs "$plugin" usr/lib/x86_64-linux-gnu/ros
  fi
fi

if [ -n "$checks_file" ]; then
  cp "$checks_file" "$rootfs/checks.sh"
else
  cat >"$rootfs/checks.sh" <<'CHECKS'
# Built-in checks: each `check NAME CMD...` prints PASS/FAIL; the VM reports the failures.
failures=0
check() {
  name="$1"; shift
  if "$@" >/tmp/check.log 2>&1; then echo "CHECK PASS $name"; else
    echo "CHECK FAIL $name"; sed 's/^/  | /' /tmp/check.log | tail -40; failures=$((failures + 1)); fi
}
check vcan0_fd_mtu grep -qx 72 /sys/class/net/vcan0/mtu
# The kernel's own CAN path: cansend -> candump on vcan0.
kernel_raw() {
  candump -n 1 -L vcan0 >/tmp/raw.log & pid=$!; sleep 0.3
  cansend vcan0 123#DEADBEEF; wait $pid; grep -q "vcan0 123#DEADBEEF" /tmp/raw.log
}
check kernel_can_raw kernel_raw
# The kernel's can-isotp both ends (classic and FD), 1500 bytes.
kernel_isotp() {
  flags="$1"
  seq 1 1500 | tr -d '\n' | head -c 1500 | od -An -tx1 | tr -s ' \n' ' ' | sed 's/^ //' >/tmp/msg.hex
  isotprecv $flags -s 0x701 -d 0x700 vcan0 >/tmp/got.hex & pid=$!; sleep 0.3
  isotpsend $flags -s 0x700 -d 0x701 vcan0 </tmp/msg.hex; sleep 0.5; kill $pid 2>/dev/null
  [ "$(tr -d ' \n' </tmp/got.hex | tr a-f A-F)" = "$(tr -d ' \n' </tmp/msg.hex | tr a-f A-F)" ]
}
check kernel_isotp_classic kernel_isotp ""
check kernel_isotp_fd kernel_isotp "-L 72:64:1"
# The project's transport suite on SocketCAN (the SocketCAN backends skip without vcan).
# A gtest run that must have run at least one test (a filter matching nothing exits 0).
gtest_ran() {
  "$@" >/tmp/gtest.log 2>&1; rc=$?; cat /tmp/gtest.log
  [ $rc = 0 ] && grep -Eq '^\[  PASSED  \] [1-9][0-9]* test' /tmp/gtest.log
}
if [ -x /qlio/test_link ]; then
  check project_socketcan gtest_ran env QLIO_VCAN=vcan0 /qlio/test_link \
    --gtest_filter='*SocketCan*:*socketcan*'
else
  echo "CHECK FAIL project_binaries_missing (build first: scripts/build.sh)"; failures=$((failures + 1))
fi
# The project's ISO-TP against the kernel's can-isotp, both ways, classic and FD.
isotp_interop() {
  direction="$1" size="$2" kflags="$3" qflags="$4"
  head -c "$size" /dev/urandom | od -An -tx1 | tr -s ' \n' ' ' | sed 's/^ //' >/tmp/msg.hex
  if [ "$direction" = kernel_to_qlio ]; then
    qlio-isotp recv --iface vcan0 --tx 0x701 --rx 0x700 $qflags >/tmp/got.hex & pid=$!; sleep 0.3
    isotpsend $kflags -s 0x700 -d 0x701 vcan0 </tmp/msg.hex; wait $pid || return 1
  else
    if [ "$direction" = qlio_to_kernel_socket ]; then
      # The kernel's can-isotp receiving through our tool (isotprecv cannot print 5000 bytes).
      qlio-isotp recv --isotp kernel --iface vcan0 --tx 0x701 --rx 0x700 $qflags >/tmp/got.hex &
    else
      isotprecv $kflags -s 0x701 -d 0x700 vcan0 >/tmp/got.hex &
    fi
    pid=$!; sleep 0.3
    qlio-isotp send --iface vcan0 --tx 0x700 --rx 0x701 $qflags </tmp/msg.hex || { kill $pid; return 1; }
    sleep 0.3; kill $pid 2>/dev/null
  fi
  [ "$(tr -d ' \n' </tmp/got.hex | tr a-f A-F)" = "$(tr -d ' \n' </tmp/msg.hex | tr a-f A-F)" ]
}
if [ -x /qlio/qlio-isotp ]; then
  # 5000 bytes from us to the kernel: Debian 12's isotprecv (can-utils 2020.11) reads into a
  # 5000-byte buffer and prints only reads shorter than it, so a 5000-byte message prints
  # nothing (docs/links.md); 4999 bytes (the >4095 escape as well) go to isotprecv, 5000 to the
  # kernel's can-isotp socket through qlio-isotp --isotp kernel.
  for size in 7 62 1500 4999 5000; do
    for direction in kernel_to_qlio qlio_to_kernel; do
      [ "$size" = 4999 ] && [ "$direction" = kernel_to_qlio ] && continue
      [ "$size" = 5000 ] && [ "$direction" = qlio_to_kernel ] && direction=qlio_to_kernel_socket
      check "isotp_${direction}_classic_$size" isotp_interop $direction $size "" ""
      check "isotp_${direction}_fd_$size" isotp_interop $direction $size "-L 72:64:1" "--fd"
    done
  done
fi
# A number from a daemon's (pretty-printed) JSON report: json_number FILE KEY.
json_number() { sed -n "s/.*\"$2\": \([0-9][0-9]*\).*/\1/p" "$1" | head -1; }
# Every scan the co-processor replayed was answered (fused, or replayed before the link was up).
all_scans_answered() {
  r="$1/coprocessor_report.json"
  replayed=$(json_number "$r" scans_replayed); fused=$(json_number "$r" scans_fused)
  before=$(json_number "$r" scans_before_link)
  echo "scans replayed $replayed fused $fused before the link $before"
  [ -n "$replayed" ] && [ "$replayed" -gt 0 ] && [ $((fused + before)) = "$replayed" ] &&
    grep -q '"timed_out": false' "$r"
}
# The daemons as two processes over vcan0 with ISO-TP on CAN FD, the kernel's candump reading
# the frames they send (ids 0x7E0 co-processor, 0x7E8 host). The host's ISO-TP is the kernel's
# can-isotp (--isotp kernel), the co-processor's the project's.
# 1.5 s of data at a fifth of real time: the VM emulates the CPU in software, several times
# slower than the machine; at half speed the nodes' compute (not the link) fell behind on a loaded
# machine (latency growing ~150 ms per scan) and the co-processor's drain timed out.
args="--source bag:/qlio/data/day02.bag --profile /qlio/config/mcd-livox.yaml --speed 0.2"
args="$args --duration 1.5"
vcan_daemons() {
  candump -L vcan0 >/tmp/candump.log & dump=$!
  qlio-host --link can:vcan0@fd --isotp kernel $args --out /tmp/host >/tmp/host.log 2>&1 & host=$!
  sleep 1
  qlio-coprocessor --link can:vcan0@fd $args --out /tmp/cop >/tmp/cop.log 2>&1; rc=$?
  wait $host; hrc=$?
  kill $dump
  cat /tmp/cop.log /tmp/host.log
  echo "candump: $(grep -c ' 7E0##' /tmp/candump.log) frames 7E0, $(grep -c ' 7E8##' /tmp/candump.log) frames 7E8"
  [ $rc = 0 ] && [ $hrc = 0 ] && grep -q ' 7E0##' /tmp/candump.log && grep -q ' 7E8##' /tmp/candump.log &&
    grep -q "fused" /tmp/cop.log && all_scans_answered /tmp/cop
}
# The two-process HIL run through the link emulator: co-processor on vcan0, host on vcan1,
# qlio-link bridging them as one CAN FD 1M/5M bus with a capture; candump on vcan1.
bridge_daemons() {
  rm -f /tmp/bridge.ready
  qlio-link --link canfd:1M/5M --bridge vcan0,vcan1 --capture /tmp/bridge.pcap \
    --candump /tmp/bridge.log --report /tmp/bridge.json --ready-file /tmp/bridge.ready \
    >/tmp/link.log 2>&1 & link=$!
  for i in $(seq 50); do [ -f /tmp/bridge.ready ] && break; sleep 0.1; done
  candump -L vcan1 >/tmp/candump1.log & dump=$!
  qlio-host --link can:vcan1@fd $args --out /tmp/bhost >/tmp/bhost.log 2>&1 & host=$!
  sleep 1
  qlio-coprocessor --link can:vcan0@fd $args --out /tmp/bcop >/tmp/bcop.log 2>&1; rc=$?
  wait $host; hrc=$?
  sleep 0.2; kill $dump; kill -INT $link; wait $link; lrc=$?
  cat /tmp/link.log /tmp/bcop.log /tmp/bhost.log /tmp/bridge.json
  cop_frames=$(json_number /tmp/bcop/coprocessor_report.json frames_sent)
  host_frames=$(json_number /tmp/bhost/host_report.json frames_sent)
  bridged=$(json_number /tmp/bridge.json frames)
  logged=$(wc -l </tmp/bridge.log); fd=$(grep -c '##' /tmp/bridge.log)
  pcap_bytes=$(stat -c %s /tmp/bridge.pcap)
  pcap_expected=$((24 + fd * 88 + (logged - fd) * 32))
  seen0=$(grep -c ' 7E0##' /tmp/candump1.log); seen8=$(grep -c ' 7E8##' /tmp/candump1.log)
  echo "CHECK INFO frames sent: co-processor $cop_frames host $host_frames; bridge $bridged, candump log $logged, pcap $pcap_bytes bytes (expected $pcap_expected); candump vcan1: $seen0 frames 7E0, $seen8 frames 7E8"
  [ $rc = 0 ] && [ $hrc = 0 ] && [ $lrc = 0 ] && all_scans_answered /tmp/bcop &&
    [ "$bridged" = $((cop_frames + host_frames)) ] && [ "$logged" = "$bridged" ] &&
    [ "$pcap_bytes" = "$pcap_expected" ] && [ "$seen0" = "$cop_frames" ] &&
    [ "$seen8" = "$host_frames" ] && grep -q '"frames_rejected": \[0, 0\]' /tmp/bridge.json
}
if [ -x /qlio/qlio-host ] && [ -f /qlio/data/day02.bag ]; then
  check daemons_over_vcan_with_candump vcan_daemons
  [ -x /qlio/qlio-link ] && check hil_bridge_vcan0_vcan1_with_capture bridge_daemons
fi
echo "QLIO-VCAN-FAILURES $failures"
CHECKS
fi

cat >"$rootfs/init" <<'INIT'
#!/bin/sh
export PATH=/bin:/sbin:/qlio HOME=/tmp ROS_HOME=/tmp/ros
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
mount -t tmpfs tmp /tmp
for m in can can-raw can-isotp can-dev vcan; do insmod /mod/$m.ko || echo "QLIO-VCAN-ERROR insmod $m"; done
ip link set lo up
for i in vcan0 vcan1; do ip link add dev $i type vcan && ip link set $i mtu 72 && ip link set $i up; done
echo "QLIO-VCAN-BOOTED $(cat /proc/sys/kernel/osrelease)"
cd /tmp
sh /checks.sh
echo "QLIO-VCAN-DONE"
poweroff -f
INIT
chmod +x "$rootfs/init"

(cd "$rootfs" && find . -print0 | cpio --null -o -H newc --quiet) | gzip -1 >"$work/initramfs.gz"
echo "vcan-qemu: kernel $kver, initramfs $(du -h "$work/initramfs.gz" | cut -f1); booting"
log="$work/console.log"
start=$(date +%s.%N)
timeout "${QLIO_VCAN_TIMEOUT_S:-900}" qemu-system-x86_64 -m 1024 -smp "${QLIO_VCAN_SMP:-2}" -nographic -no-reboot \
  -kernel "$kernel" -initrd "$work/initramfs.gz" \
  -append "console=ttyS0 quiet panic=-1 rdinit=/init" >"$log" 2>&1 || true
elapsed=$(echo "$(date +%s.%N) - $start" | bc 2>/dev/null || echo "?")
tr -d '\r' <"$log" | grep -E "^(CHECK|  \||QLIO-VCAN)" || true
grep -q "QLIO-VCAN-BOOTED" "$log" || { tail -30 "$log" >&2; fail "the VM did not boot (log above)"; }
grep -q "QLIO-VCAN-DONE" "$log" || fail "the checks did not finish (timeout or crash)"
grep -q "QLIO-VCAN-ERROR" "$log" && fail "setting up CAN in the VM failed"
failures="$(tr -d '\r' <"$log" | sed -n 's/^QLIO-VCAN-FAILURES //p')"
[ "$failures" = 0 ] || fail "$failures check(s) failed"
echo "vcan-qemu: all checks passed (${elapsed} s)"
