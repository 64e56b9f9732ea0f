#!/usr/bin/env bash
# Issue 8: loads the layout of `pignav layout` with the processed fixture in
# Foxglove Studio 1.48 (the prebuilt bundle in @foxglove/studio-base, MPL-2.0,
# installed by npm into tools/check_layout/node_modules, never committed) in
# headless Chromium, and checks that every panel shows data; then, as a
# control, the same layout with the unprocessed input (no /nav/* topics), on
# which every panel must be empty.
#   tools/check_layout.sh [WORKDIR]   (default /tmp/pignav-check-layout)
# Needs node + npm (the npm registry) and Debian's chromium (installed if absent).
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/pignav-check-layout}
mkdir -p "$work"
command -v chromium >/dev/null || { apt-get update -qq && apt-get install -y -qq chromium >/dev/null; }
cargo build --release --quiet --bin pignav
./target/release/pignav layout -o "$work/layout.json" --force
./target/release/pignav process fixtures/demo/run.mcap --markers fixtures/demo/markers.csv \
  -q --force -o "$work/demo.nav.mcap"
cp fixtures/demo/run.mcap "$work/run.mcap"
cd tools/check_layout
[ -d node_modules/@foxglove/studio-base ] || npm install --no-audit --no-fund --ignore-scripts --loglevel=error
port=8765
node server.mjs "$port" "$work" > "$work/server.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
sleep 1
echo "== the processed fixture (every panel must show data)"
node check.mjs "$port" layout.json demo.nav.mcap 1970-01-01T00:25:00.000000000Z "$work/layout.png"
echo "== control: the unprocessed input (every panel must be empty)"
if node check.mjs "$port" layout.json run.mcap 1970-01-01T00:25:00.000000000Z "$work/control.png" \
  > "$work/control.txt"; then
  cat "$work/control.txt"
  echo "the control shows data: the check cannot tell an empty panel" >&2
  exit 1
fi
cat "$work/control.txt"
if grep -q '^data ' "$work/control.txt"; then
  echo "some panel shows data without /nav/* topics: the check cannot tell an empty panel" >&2
  exit 1
fi
echo "== layout check passed (screenshot $work/layout.png)"
