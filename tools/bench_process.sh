#!/usr/bin/env bash
# Scale benchmark of `pignav process` (issue 7): process a simulated run three
# times (default the 114 km run of tools/bench_stream.sh, simulated if absent),
# report wall time, CPU time and peak resident memory (/usr/bin/time -v), the
# physical floor (three runs of the hidden `process --decode-only`: one read and
# decode of the navigation topics, plus the index scan; each just before one of
# the process runs, so each pair also gives a ratio), where the time went
# (`--stats` of the last run), and the accuracy of the result against the
# simulator's truth.
#   tools/bench_process.sh [WORKDIR] [LENGTH_KM] [BENCHMARKS.md]
#   (default /tmp/pignav-bench-114 114; with a third argument the medians are also
#   written into that file between <!-- bench_process:begin/end --> markers)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pignav-bench-114}
km=${2:-114}
bench=${3:-}
log="$work.bench.log"
exec > >(tee "$log") 2>&1
command -v /usr/bin/time >/dev/null || { apt-get update -qq && apt-get install -y -qq time >/dev/null; }
cargo build --release --quiet --bin pignav
if [ ! -f "$work/run.mcap" ]; then
  mkdir -p "$(dirname "$work")"
  ./target/release/pignav simulate --length-km "$km" --imu-rate-hz 200 --truth-rate-hz 10 \
    --seed 1 -q --force -o "$work"
fi
ls -l "$work/run.mcap"
# Each process run right after a decode-only run: the machine's speed wanders
# over minutes (15-30 % here), so each pair gives its own ratio too.
for i in 1 2 3; do
  ./target/release/pignav process "$work/run.mcap" --markers "$work/markers.csv" --decode-only
  /usr/bin/time -v ./target/release/pignav process "$work/run.mcap" --markers "$work/markers.csv" \
    -o "$work/out.mcap" --force -q --stats 2> "$work.process.time"
  echo "run $i: $(grep -E 'Elapsed' "$work.process.time" | sed 's/.*: //') wall," \
    "$(grep -E 'User time' "$work.process.time" | sed 's/.*: //') s user," \
    "$(grep -E 'Maximum resident' "$work.process.time" | sed 's/.*: //') KB peak RSS"
done
grep -E '^process --stats' "$work.process.time"
./target/release/pignav evaluate "$work/out.mcap" --truth "$work/truth.mcap" --markers "$work/markers.csv"
rm -f "$work/out.mcap"
if [ -n "$bench" ]; then
  python3 - "$log" "$bench" "$work" "$km" <<'PY'
import re, statistics, subprocess, sys, datetime
from pathlib import Path
sys.path.insert(0, "tools")
from bench_accuracy import cpu_model, git_commit, write_section
log, bench, work, km = Path(sys.argv[1]).read_text(), Path(sys.argv[2]), sys.argv[3], sys.argv[4]
def secs(t):  # /usr/bin/time's h:mm:ss or m:ss.ss
    s = 0.0
    for part in t.split(":"):
        s = s * 60 + float(part)
    return s
runs = re.findall(r"^run \d: (\S+) wall, (\S+) s user, (\d+) KB peak RSS", log, re.M)
dec = [float(x) for x in re.findall(r"^decode-only: \d+ inputs decoded in ([\d.]+) s", log, re.M)]
scan = [float(x) for x in re.findall(r"index scan ([\d.]+) s", log)]
acc = re.search(r"^all\s+\d+\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)", log, re.M)
if len(runs) != 3 or not dec or not acc:
    sys.exit("bench_process: the log lacks the runs, decode-only or accuracy lines")
wall = [secs(r[0]) for r in runs]
rss = [int(r[2]) / 1000 for r in runs]
w, d = statistics.median(wall), statistics.median(dec)
body = "\n".join([
    f"### tools/bench_process.sh {work} {km} (written by the script)",
    "",
    f"- date: {datetime.date.today().isoformat()}; machine: 2 CPUs, {cpu_model()}; commit {git_commit()}",
    f"- process wall: {' / '.join(f'{x:.1f}' for x in wall)} s, median **{w:.1f} s**; "
    f"peak RSS {' / '.join(f'{x:.1f}' for x in rss)} MB, median **{statistics.median(rss):.1f} MB**",
    f"- decode-only (one read and decode of the navigation topics): median {d:.2f} s "
    f"(index scan {statistics.median(scan):.2f} s); process / decode-only = **{w / d:.1f}** "
    f"(target at most 4); each run against the decode-only run just before it: "
    f"{' / '.join(f'{x / y:.2f}' for x, y in zip(wall, dec))}",
    f"- accuracy, all points: H80 {acc.group(2)} m, H95 {acc.group(3)} m, V80 {acc.group(6)} m",
])
write_section(bench, body, "<!-- bench_process:begin -->", "<!-- bench_process:end -->")
print(body)
PY
fi
