#!/usr/bin/env bash
# The QLIO split against the central float baseline on the six simulated sequences, OS1-128
# (1024 columns) and Mid-70: ATE (RMSE after SE(3) alignment) of both, their ratio, and what the
# split sent (MEASUREMENTS bytes per scan mean/max, measurements per scan, bits per measurement
# counted from the encoded messages next to the paper's accounting).
#   bench/qlio_accuracy.sh [OUT_DIR]   (default: a temporary directory, removed afterwards)
# Environment:
#   QLIO_BENCH_DURATION     simulated seconds per run (default 60)
#   QLIO_BENCH_JOBS         parallel runs (default 2)
#   QLIO_BENCH_LINK         the split's link (default spi:10M)
#   QLIO_BENCH_ARGS         extra `qlio run` arguments for the split, e.g. "--estimator qmap --newton-steps 3"
#   QLIO_BENCH_NOISE_SEEDS  sensor-noise realizations of every sequence (`qlio run --noise-seed`;
#                           default "0", the sequence's own; e.g. "0 1 2 3 4")
#   QLIO_BENCH_SENSORS      profiles, names or YAML paths (default "mcd-ouster mcd-livox")
#   QLIO_BENCH_REUSE=1      reuse the split runs already in OUT_DIR (central runs always are)
# With more than one realization a second table gives, per sequence, the mean ATE of each side
# over the realizations and how many realizations are within 1.05x.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bench_env.sh"
jobs="${QLIO_BENCH_JOBS:-2}"
link="${QLIO_BENCH_LINK:-spi:10M}"
extra="${QLIO_BENCH_ARGS:-}"
read -r -a noise_seeds <<<"${QLIO_BENCH_NOISE_SEEDS:-0}"
read -r -a profiles <<<"${QLIO_BENCH_SENSORS:-mcd-ouster mcd-livox}"
sequences=(day01 day02 day10 night04 night08 night13)
# A run's name: MODE-SEQ-PROFILE (a profile path: its file name without .yaml), with -nN for
# noise realization N > 0.
run_name() {
  local tag
  tag="$(basename "${3%.yaml}")"
  echo "$1-$2-$tag$([ "$4" = 0 ] || echo "-n$4")"
}
cases=()
for noise in "${noise_seeds[@]}"; do
  for seq in "${sequences[@]}"; do
    for profile in "${profiles[@]}"; do
      [ -f "$out/$(run_name central "$seq" "$profile" "$noise").json" ] ||
        cases+=("central:$seq:$profile:$noise")
      if [ "${QLIO_BENCH_REUSE:-0}" != 1 ] ||
        [ ! -f "$out/$(run_name qlio "$seq" "$profile" "$noise").json" ]; then
        cases+=("qlio:$seq:$profile:$noise")
      fi
    done
  done
done
run_case() {
  IFS=: read -r mode seq profile noise <<<"$1"
  local name
  name="$(run_name "$mode" "$seq" "$profile" "$noise")"
  local args=(--mode "$mode" --source "sim:$seq" --profile "$profile" --duration "$duration"
    --noise-seed "$noise" --out "$out/$name" --quiet --json)
  # shellcheck disable=SC2206
  [ "$mode" = qlio ] && args+=(--link "$link" --zero-compute $extra)
  "$qlio" run "${args[@]}" >"$out/$name.json" 2>"$out/$name.err" ||
    echo "run $name failed (exit $?), see $out/$name.err" >&2
}
export -f run_case run_name
export qlio out duration link extra
if [ "${#cases[@]}" -gt 0 ]; then
  echo "qlio_accuracy: ${#cases[@]} runs of ${duration} s, $jobs at a time, in $out" >&2
  printf "%s\n" "${cases[@]}" | xargs -P "$jobs" -I{} bash -c 'run_case "$@"' _ {}
fi
python3 - "$out" "${noise_seeds[*]}" "${profiles[*]}" "${sequences[@]}" <<'PY'
import json, math, os, sys
out, noises, profiles, seqs = sys.argv[1], sys.argv[2].split(), sys.argv[3].split(), sys.argv[4:]
sensors = {"mcd-ouster": "OS1-128", "mcd-livox": "Mid-70"}
def load(mode, seq, profile, noise="0"):
    tag = os.path.basename(profile).removesuffix(".yaml")
    name = f"{mode}-{seq}-{tag}" + ("" if noise == "0" else f"-n{noise}")
    try:
        return json.load(open(os.path.join(out, f"{name}.json")))
    except Exception:
        return None
def cases():
    for seq in seqs:
        for profile in profiles:
            yield seq, profile, sensors.get(profile, profile)
def summarize(by_sensor, what, of):
    for sensor, rs in by_sensor.items():
        print(f"\n{sensor}: {what} max {max(rs):.2f}, mean {sum(rs) / len(rs):.2f}, "
              f"{sum(1 for r in rs if r <= 1.05)} of {len(rs)} {of}within 1.05x")
print(f"Noise realization {noises[0]} (0: the sequence's own).\n")
print("| sequence | sensor | central ATE m/deg | QLIO ATE m/deg | ratio | bytes/scan mean/max | "
      "meas./scan | bits/meas. (ours) | bits/meas. (paper's count) |")
print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
ratios = {}
for seq, profile, sensor in cases():
    c, q = load("central", seq, profile, noises[0]), load("qlio", seq, profile, noises[0])
    ca = (c or {}).get("accuracy", {})
    qa = (q or {}).get("accuracy", {})
    if not ca or not qa or q.get("diverged"):
        print(f"| {seq} | {sensor} | {'X' if not ca else ca['ate_trans_rmse_m']} | X | - | - | - | - | - |")
        ratios.setdefault(sensor, []).append(float("inf"))
        continue
    r = qa["ate_trans_rmse_m"] / ca["ate_trans_rmse_m"]
    ratios.setdefault(sensor, []).append(r)
    print(f"| {seq} | {sensor} | {ca['ate_trans_rmse_m']:.4f}/{ca['ate_rot_rmse_deg']:.3f} | "
          f"{qa['ate_trans_rmse_m']:.4f}/{qa['ate_rot_rmse_deg']:.3f} | {r:.2f} | "
          f"{q['bytes_per_scan_mean']:.0f}/{q['bytes_per_scan_max']:.0f} | "
          f"{q['measurements_per_scan_mean']:.1f} | {q['bits_per_measurement']:.2f} | "
          f"{q['paper_bits_per_measurement']:.2f} |")
summarize(ratios, "ATE ratio QLIO/central", "")
if len(noises) > 1:
    def ate(run):
        if not run or run.get("diverged") or not run.get("accuracy"):
            return float("inf")
        return run["accuracy"]["ate_trans_rmse_m"]
    def spread(c, q):
        # One standard error of the ratio of the means, as a factor (delta method on the log,
        # with the pairing: both sides of a realization share its noise).
        n = len(c)
        if n < 2 or not all(map(math.isfinite, c + q)):
            return float("nan")
        mc, mq = sum(c) / n, sum(q) / n
        var = lambda a, b, ma, mb: sum((x - ma) * (y - mb) for x, y in zip(a, b)) / (n - 1)
        v = var(q, q, mq, mq) / mq**2 + var(c, c, mc, mc) / mc**2 - 2 * var(c, q, mc, mq) / (mc * mq)
        return math.exp(math.sqrt(max(v, 0.0) / n))
    print(f"\nOver the noise realizations {' '.join(noises)}: mean ATE of each side, the ratio "
          "of the means with one standard error (x/ a factor), and the realizations whose own "
          "ratio is within 1.05x.\n")
    print("| sequence | sensor | central mean ATE m | QLIO mean ATE m | ratio of means | x/ 1 SE | "
          "ratio per realization | within 1.05x |")
    print("|---|---|---:|---:|---:|---:|---|---:|")
    means = {}
    for seq, profile, sensor in cases():
        c = [ate(load("central", seq, profile, n)) for n in noises]
        q = [ate(load("qlio", seq, profile, n)) for n in noises]
        rs = [b / a for a, b in zip(c, q)]
        r = (sum(q) / len(q)) / (sum(c) / len(c))
        means.setdefault(sensor, []).append(r)
        print(f"| {seq} | {sensor} | {sum(c) / len(c):.4f} | {sum(q) / len(q):.4f} | {r:.2f} | "
              f"{spread(c, q):.2f} | {' '.join(f'{x:.2f}' for x in rs)} | "
              f"{sum(1 for x in rs if x <= 1.05)}/{len(rs)} |")
    summarize(means, "ratio of mean ATE", "sequences ")
PY
[ "$bench_cleanup" = 1 ] && rm -rf "$out"
exit 0
