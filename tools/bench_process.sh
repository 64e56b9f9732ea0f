#!/usr/bin/env bash
# Scale benchmark of `pignav process` (issue 7): process a simulated run three
# times (default the 114 km run of tools/bench_stream.sh, simulated if absent),
# report wall time, CPU time and peak resident memory (/usr/bin/time -v), the
# physical floor (three runs of the hidden `process --decode-only`: one read and
# decode of the navigation topics, plus the index scan), where the time went
# (`--stats` of the last run), and the accuracy of the result against the
# simulator's truth.
#   tools/bench_process.sh [WORKDIR] [LENGTH_KM]   (default /tmp/pignav-bench-114 114)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pignav-bench-114}
km=${2:-114}
command -v /usr/bin/time >/dev/null || { apt-get update -qq && apt-get install -y -qq time >/dev/null; }
cargo build --release --quiet --bin pignav
if [ ! -f "$work/run.mcap" ]; then
  mkdir -p "$(dirname "$work")"
  ./target/release/pignav simulate --length-km "$km" --imu-rate-hz 200 --truth-rate-hz 10 \
    --seed 1 -q --force -o "$work"
fi
ls -l "$work/run.mcap"
for i in 1 2 3; do
  ./target/release/pignav process "$work/run.mcap" --markers "$work/markers.csv" --decode-only
done
for i in 1 2 3; do
  /usr/bin/time -v ./target/release/pignav process "$work/run.mcap" --markers "$work/markers.csv" \
    -o "$work/out.mcap" --force -q --stats 2> "$work.process.time"
  echo "run $i: $(grep -E 'Elapsed' "$work.process.time" | sed 's/.*: //') wall," \
    "$(grep -E 'User time' "$work.process.time" | sed 's/.*: //') s user," \
    "$(grep -E 'Maximum resident' "$work.process.time" | sed 's/.*: //') KB peak RSS"
done
grep -E '^process --stats' "$work.process.time"
./target/release/pignav evaluate "$work/out.mcap" --truth "$work/truth.mcap" --markers "$work/markers.csv"
rm -f "$work/out.mcap"
