#!/usr/bin/env bash
# The main job: build, start plant-emulator and target-rt on the default userspace bus
# (UDP multicast pinned to loopback: no root, no setup), run a short closed-loop demo with a
# weight on the X axis, print a summary and where the capture and the report went.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_TO_RUN=${1:-8}
OUT=${OUT:-out/demo}
mkdir -p "$OUT"
echo "building (release)..."
cargo build --release -q -p plant-emulator -p target-rt
BIN=${CARGO_TARGET_DIR:-target}/release
"$BIN/plant-emulator" --mode realtime --load-x "rope:2=1,4=2,6=0" --truth "$OUT/truth.csv" --idle-exit-s 2 &
PLANT=$!
trap 'kill $PLANT 2>/dev/null || true' EXIT
sleep 0.3
"$BIN/target-rt" --mode realtime --duration "$SECONDS_TO_RUN" --report "$OUT/report.json" --capture "$OUT/capture.csv"
wait $PLANT || true
trap - EXIT
echo "plant ground truth: $OUT/truth.csv"
