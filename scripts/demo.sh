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
echo "identifying friction (constant-velocity sweeps, lockstep, a plant of its own on a private port)..."
"$BIN/target-rt" experiment friction-id --out "$OUT/friction-id" --plant-bin "$BIN/plant-emulator" >"$OUT/friction-id.txt"
head -1 "$OUT/friction-id.txt"
echo "running both processes in realtime on the default bus for $SECONDS_TO_RUN s, weights on the X axis..."
rm -f "$OUT/plant.err"
"$BIN/plant-emulator" --mode realtime --tuned --load-x "rope:2=1,4=2,6=0" --truth "$OUT/truth.csv" --idle-exit-s 2 \
    2> >(tee "$OUT/plant.err" >&2) &
PLANT=$!
trap 'kill $PLANT 2>/dev/null || true' EXIT
# Ready when the plant says it is on the bus (its nodes boot right after), not after a sleep.
for _ in $(seq 100); do
    grep -q "axes on" "$OUT/plant.err" 2>/dev/null && break
    kill -0 $PLANT 2>/dev/null || { echo "plant-emulator did not start" >&2; exit 1; }
    sleep 0.05
done
rc=0
"$BIN/target-rt" --mode realtime --tuned --duration "$SECONDS_TO_RUN" --report "$OUT/report.json" --capture "$OUT/capture.csv" \
    --friction-model "$OUT/friction-id/friction-model.json" || rc=$?
wait $PLANT || true
trap - EXIT
echo "plant ground truth: $OUT/truth.csv"
# The estimator against the ground truth per load plateau, found in the truth (any load spec).
"$BIN/target-rt" summarize --capture "$OUT/capture.csv" --truth "$OUT/truth.csv" --json "$OUT/summary.json" || true
exit "$rc"
