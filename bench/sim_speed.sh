#!/usr/bin/env bash
# Generation speed of the simulator: simulated seconds per wall second for a 60 s sequence,
# for OS1-128 (1024 columns) and Mid-70, streamed (--no-bag) and written as a bag.
#   bench/sim_speed.sh [OUT_DIR]      (default: a temporary directory, removed afterwards)
# Prints one line per case with the ratio, points per scan and bag bytes per second of data.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bench_env.sh"
printf "%-18s %-8s %10s %10s %12s %14s %12s\n" case bag wall_s ratio pts/scan returns/scan bag_MB/s
for sensor in ouster livox; do
  for bag in no yes; do
    flags=(--sequence day02 --sensor "$sensor" --duration "$duration" --out "$out/$sensor" --json)
    [ "$bag" = no ] && flags+=(--no-bag)
    /usr/bin/time -v -o "$out/time.txt" "$qlio" sim "${flags[@]}" >"$out/summary.json" 2>/dev/null
    python3 - "$out/summary.json" "$out/time.txt" "$sensor" "$bag" <<'PY'
import json, sys, re
s = json.load(open(sys.argv[1]))
t = open(sys.argv[2]).read()
rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", t).group(1))
print(f"{sys.argv[3]:<18} {sys.argv[4]:<8} {s['wall_s']:10.2f} {s['speed_ratio']:10.2f} "
      f"{s['points_per_scan_mean']:12.0f} {s['returns_per_scan_mean']:14.0f} "
      f"{s['bag_bytes_per_s'] / 1e6:12.2f}   peak RSS {rss / 1024:.0f} MB")
PY
    rm -f "$out/$sensor"/*.bag
  done
done
[ "$bench_cleanup" = 1 ] && rm -rf "$out"
exit 0
