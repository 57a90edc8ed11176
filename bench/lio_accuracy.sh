#!/usr/bin/env bash
# Accuracy of the central (float) LIO on the six simulated sequences, OS1-128 (1024 columns) and
# Mid-70: path length, ATE translation (RMSE, m and % of path) and rotation (RMSE, deg) per run.
#   bench/lio_accuracy.sh [OUT_DIR]   (default: a temporary directory, removed afterwards)
# Environment: QLIO_BENCH_DURATION (default 60 s), QLIO_BENCH_JOBS (parallel runs, default 2),
# QLIO_BENCH_MODE (default central).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bench_env.sh"
jobs="${QLIO_BENCH_JOBS:-2}"
mode="${QLIO_BENCH_MODE:-central}"
sequences=(day01 day02 day10 night04 night08 night13)
cases=()
for seq in "${sequences[@]}"; do
  for profile in mcd-ouster mcd-livox; do cases+=("$seq:$profile"); done
done
run_case() {
  local seq="${1%%:*}" profile="${1##*:}"
  "$qlio" run --mode "$mode" --source "sim:$seq" --profile "$profile" --duration "$duration" \
    --out "$out/$seq-$profile" --quiet --json >"$out/$seq-$profile.json" 2>"$out/$seq-$profile.err" ||
    echo "run $seq $profile failed (exit $?), see $out/$seq-$profile.err" >&2
}
export -f run_case
export qlio out duration mode
printf "%s\n" "${cases[@]}" | xargs -P "$jobs" -I{} bash -c 'run_case "$@"' _ {}
python3 - "$out" "${sequences[@]}" <<'PY'
import json, os, sys
out, seqs = sys.argv[1], sys.argv[2:]
print(f"| sequence | sensor | path m | ATE m | ATE % path | ATE deg | scans | diverged |")
print(f"|---|---|---:|---:|---:|---:|---:|---|")
agg = {}
for seq in seqs:
    for profile, sensor in (("mcd-ouster", "OS1-128"), ("mcd-livox", "Mid-70")):
        path = os.path.join(out, f"{seq}-{profile}.json")
        try:
            s = json.load(open(path))
        except Exception:
            print(f"| {seq} | {sensor} | - | - | - | - | - | FAILED |")
            agg.setdefault(sensor, []).append(None)
            continue
        a = s.get("accuracy", {})
        pct = a.get("ate_trans_percent_of_path", float("nan"))
        print(f"| {seq} | {sensor} | {a.get('path_length_m', 0):.1f} | "
              f"{a.get('ate_trans_rmse_m', float('nan')):.3f} | {pct:.3f} | "
              f"{a.get('ate_rot_rmse_deg', float('nan')):.3f} | {s['scans']} | "
              f"{'yes' if s['diverged'] else 'no'} |")
        agg.setdefault(sensor, []).append((pct, a.get("ate_rot_rmse_deg", float("nan"))))
for sensor, rows in agg.items():
    ok = [r for r in rows if r]
    if ok:
        print(f"\n{sensor}: mean ATE {sum(r[0] for r in ok) / len(ok):.3f}% of path, "
              f"max {max(r[0] for r in ok):.3f}%, max rotation {max(r[1] for r in ok):.3f} deg, "
              f"{len(rows) - len(ok)} failed")
PY
[ "$bench_cleanup" = 1 ] && rm -rf "$out"
exit 0
