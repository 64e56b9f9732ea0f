#!/usr/bin/env bash
# Streaming benchmark of the foundation: simulate a 114 km run (or reuse one),
# then copy it through the pipeline's read and write stages, measuring wall
# time and peak resident memory with /usr/bin/time -v.
#   tools/bench_stream.sh [WORKDIR]   (default /tmp/pignav-bench-114)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pignav-bench-114}
command -v /usr/bin/time >/dev/null || { apt-get update -qq && apt-get install -y -qq time >/dev/null; }
cargo build --release --quiet --bin pignav --example stream_copy
if [ ! -f "$work/run.mcap" ]; then
  /usr/bin/time -v ./target/release/pignav simulate --length-km 114 --imu-rate-hz 200 \
    --truth-rate-hz 10 --seed 1 -q -o "$work" 2> "$work.sim.time" || { cat "$work.sim.time"; exit 1; }
  grep -E "Elapsed|Maximum resident" "$work.sim.time"
fi
ls -l "$work/run.mcap"
for i in 1 2 3; do
  rm -f "$work/copy.mcap"
  /usr/bin/time -v ./target/release/examples/stream_copy "$work/run.mcap" "$work/copy.mcap" 2> "$work.copy.time"
  grep -E "Elapsed|Maximum resident" "$work.copy.time"
done
