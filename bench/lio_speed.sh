#!/usr/bin/env bash
# Per-scan time of the central LIO (single thread and two association threads) on 60 s of
# simulated day02, OS1-128 (1024 columns) and Mid-70: median and p99 per scan, per-stage medians,
# peak memory of the whole process (/usr/bin/time) and of the local map.
#   bench/lio_speed.sh [OUT_DIR]   (default: a temporary directory, removed afterwards)
# Stage times come from the pipeline's own clock (scans.csv / summary.json); the simulator's
# ray casting runs in the same process but outside the timed stages.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bench_env.sh"
sequence="${QLIO_BENCH_SEQUENCE:-day02}"
repeat="${QLIO_BENCH_REPEAT:-3}"
printf "%-8s %3s %8s %8s | %9s %9s %9s %9s %9s %9s | %8s %8s\n" sensor thr median p99 \
  preproc undist downs assoc solve insert RSS_MiB map_MiB
for profile in mcd-ouster mcd-livox; do
  # Repeats alternate between thread counts so that a noisy neighbour hits both alike.
  for rep in $(seq 1 "$repeat"); do
  for threads in 1 2; do
    name="$profile-t$threads-r$rep"
    /usr/bin/time -v -o "$out/$name.time" "$qlio" run --source "sim:$sequence" \
      --profile "$profile" --duration "$duration" --threads "$threads" --out "$out/$name" \
      --quiet --json >"$out/$name.json"
    python3 - "$out/$name.json" "$out/$name.time" "$profile" "$threads" <<'PY'
import json, re, sys
s = json.load(open(sys.argv[1]))
rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", open(sys.argv[2]).read()).group(1))
st = s["stages"]
m = lambda k: st[k]["median_ms"]
sensor = "OS1-128" if sys.argv[3] == "mcd-ouster" else "Mid-70"
print(f"{sensor:<8} {sys.argv[4]:>3} {m('total'):8.2f} {st['total']['p99_ms']:8.2f} | "
      f"{m('preprocess'):9.2f} {m('undistort'):9.2f} {m('downsample'):9.2f} {m('association'):9.2f} "
      f"{m('solve'):9.2f} {m('map_insert'):9.2f} | {rss / 1024:8.1f} {s['map_bytes'] / 2**20:8.1f}")
PY
  done
  done
done
echo
echo "median over $repeat runs of each run's median / p99 per scan [ms]:"
python3 - "$out" "$repeat" <<'PY'
import json, statistics, sys
out, repeat = sys.argv[1], int(sys.argv[2])
for profile, sensor in (("mcd-ouster", "OS1-128"), ("mcd-livox", "Mid-70")):
    row = []
    for threads in (1, 2):
        runs = [json.load(open(f"{out}/{profile}-t{threads}-r{r}.json")) for r in range(1, repeat + 1)]
        med = statistics.median(r["stages"]["total"]["median_ms"] for r in runs)
        p99 = statistics.median(r["stages"]["total"]["p99_ms"] for r in runs)
        row.append((med, p99))
    print(f"{sensor:<8} 1 thread {row[0][0]:6.2f} / {row[0][1]:6.2f}   2 threads {row[1][0]:6.2f} / "
          f"{row[1][1]:6.2f}   ratio 1t/2t {row[0][0] / row[1][0]:.2f}")
PY
[ "$bench_cleanup" = 1 ] && rm -rf "$out"
exit 0
