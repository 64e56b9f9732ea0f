#!/usr/bin/env bash
# Robustness benchmark: data unlike the accuracy benchmark's. Simulates one
# 10 km run at 1000 m marker spacing per variant (IMU and odometer rates,
# launch-trap phases, IMU error scale, number of odometer wheels, another
# seed), processes it with the defaults and evaluates it against truth.
# Prints one Markdown table row per variant; the inputs are deleted after
# use (about 100 MB each).
#
#   tools/bench_robustness.sh [WORKDIR] [PIGNAV]
#     WORKDIR  default /tmp/pignav-bench-robustness
#     PIGNAV   default target/release/pignav (build it first)
set -euo pipefail
work=${1:-/tmp/pignav-bench-robustness}
bin=$(realpath "${2:-target/release/pignav}")
mkdir -p "$work"

variants=(
  "reference|"
  "IMU 100 Hz|--imu-rate-hz 100"
  "IMU 400 Hz|--imu-rate-hz 400"
  "odometer 50 Hz|--odometer-rate-hz 50"
  "odometer 200 Hz|--odometer-rate-hz 200"
  "quiet interval 300 s|--quiet-s 300"
  "no vibration phase|--vibration-s 0"
  "no warm-up|--warmup-s 0"
  "IMU errors x2|--imu-error-scale 2"
  "1 wheel|--odometer-wheels 1"
  "2 wheels|--odometer-wheels 2"
  "4 wheels|--odometer-wheels 4"
  "8 wheels|--odometer-wheels 8"
  "seed 11|--seed 11"
)

echo "| variant | simulate options | exit | H80 m | H95 m | V80 m | all-points H95 / max m | inside 80 % bound H/V | markers used | process s | peak RSS MB |"
echo "|---|---|---|---|---|---|---|---|---|---|---|"
i=0
for v in "${variants[@]}"; do
  name=${v%%|*}
  opts=${v#*|}
  d="$work/v$i"
  i=$((i + 1))
  # shellcheck disable=SC2086
  "$bin" simulate --length-km 10 --marker-spacing-m 1000 --truth-rate-hz 10 $opts \
    --quiet --force -o "$d"
  set +e
  /usr/bin/time -f "%e %M" -o "$d/time" "$bin" process "$d/run.mcap" \
    --markers "$d/markers.csv" -o "$d/out.mcap" --force --quiet 2> "$d/process.err"
  rc=$?
  set -e
  if [ "$rc" -eq 0 ]; then
    "$bin" evaluate "$d/out.mcap" --truth "$d/truth.mcap" --markers "$d/markers.csv" \
      --json > "$d/eval.json"
  fi
  python3 - "$name" "$opts" "$rc" "$d" <<'PY'
import json, sys
name, opts, rc, d = sys.argv[1:5]
if rc != "0":
    err = open(d + "/process.err").read().strip().splitlines()
    print(f"| {name} | `{opts}` | {rc} | {err[-1] if err else ''} | | | | | | | |")
    sys.exit()
e = json.load(open(d + "/eval.json"))
c = [k for k in e["classes"] if k["max_spacing_m"] == 1100.0]
w = e["within_80_bound"] or {"horizontal": float("nan"), "vertical": float("nan")}
used = e["used_markers"]
t, rss = open(d + "/time").read().split()
h = c[0]["horizontal_m"] if c else {"p80": float("nan"), "p95": float("nan")}
vv = c[0]["vertical_m"] if c else {"p80": float("nan")}
print(f"| {name} | `{opts or '(defaults)'}` | {rc} | {h['p80']:.3f} | {h['p95']:.3f} | {vv['p80']:.3f} | "
      f"{e['horizontal_m']['p95']:.3f} / {e['horizontal_m']['max']:.2f} | "
      f"{100 * w['horizontal']:.0f} / {100 * w['vertical']:.0f} % | {used} | {float(t):.1f} | {int(rss) / 1024:.0f} |")
PY
  rm -rf "$d"
done
