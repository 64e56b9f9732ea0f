#!/usr/bin/env bash
# Benchmark of `pignav report`: wall time and peak resident memory
# (/usr/bin/time -v) over 5 runs, medians, and the size of the HTML, for each
# processed output given.
#   tools/bench_report.sh OUT.mcap [OUT2.mcap ...]
# The binary is $CARGO_TARGET_DIR/release/pignav (else target/release/pignav),
# built here.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { echo "usage: $0 OUT.mcap [OUT2.mcap ...]" >&2; exit 2; }
command -v /usr/bin/time >/dev/null || { apt-get update -qq && apt-get install -y -qq time >/dev/null; }
cargo build --release --quiet --bin pignav
bin=${CARGO_TARGET_DIR:-target}/release/pignav
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
median() { sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
for out in "$@"; do
  walls=() ; rss=()
  for i in 1 2 3 4 5; do
    /usr/bin/time -f "%e %M" -o "$tmp/t" "$bin" report "$out" -o "$tmp/r.html" --force -q
    read -r w m < "$tmp/t"
    walls+=("$w"); rss+=("$m")
  done
  size=$(stat -c %s "$tmp/r.html")
  km=$("$bin" report "$out" -o "$tmp/r.html" --force 2>&1 | sed -n 's/^report: \([0-9.]*\) km.*/\1/p')
  echo "$out: ${km} km; wall ${walls[*]} s, median $(printf '%s\n' "${walls[@]}" | median) s;" \
    "peak RSS ${rss[*]} KB, median $(printf '%s\n' "${rss[@]}" | median) KB; HTML $size bytes"
done
