#!/usr/bin/env bash
# Bounded mutation-fuzzing campaign of the input paths (issue 9 item 7):
# survey parser, message decoders, MCAP readers, and the whole `process`.
#   tools/fuzz.sh [SECONDS_PER_TARGET] [WORKDIR]   (default 600 s, /tmp/pignav-fuzz)
# Exits 1 if any target found a panic (inputs kept in the temp directory).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
work=${2:-/tmp/pignav-fuzz}
cargo build --release --quiet --bin pignav --example fuzz
mkdir -p "$work"
if [ ! -f "$work/small/run.mcap" ]; then
  ./target/release/pignav simulate --length-km 0.3 --imu-rate-hz 100 --truth-rate-hz 10 \
    --warmup-s 10 --vibration-s 10 --quiet-s 620 --seed 3 -q --force -o "$work/small"
fi
fz=./target/release/examples/fuzz
status=0
$fz survey "$secs" fixtures/demo/markers.csv || status=1
$fz decode "$secs" "$work/small/run.mcap" || status=1
$fz mcap "$secs" "$work/small/run.mcap" 2> "$work/mcap.stderr" || status=1
grep -h "PANIC\|input kept" "$work/mcap.stderr" || true
# process prints its warnings about the damaged inputs on stderr: kept in a log.
$fz process "$secs" "$work/small/run.mcap" "$work/small/markers.csv" 2> "$work/process.stderr" || status=1
grep -h "PANIC\|input kept" "$work/process.stderr" || true
grep -h "^fuzz" "$work/process.stderr" || true
exit $status
