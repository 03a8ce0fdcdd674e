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
"$BIN/plant-emulator" --mode realtime --load-x "rope:2=1,4=2,6=0" --truth "$OUT/truth.csv" --idle-exit-s 2 &
PLANT=$!
trap 'kill $PLANT 2>/dev/null || true' EXIT
sleep 0.3
"$BIN/target-rt" --mode realtime --duration "$SECONDS_TO_RUN" --report "$OUT/report.json" --capture "$OUT/capture.csv" \
    --friction-model "$OUT/friction-id/friction-model.json"
wait $PLANT || true
trap - EXIT
echo "plant ground truth: $OUT/truth.csv"
# The estimator against the ground truth, per load window (rows are SYNCs of both sides).
if command -v python3 >/dev/null; then
    python3 - "$OUT/capture.csv" "$OUT/truth.csv" <<'PY'
import csv, sys
cap = list(csv.DictReader(open(sys.argv[1])))
# The truth rows written at a SYNC (the plant also writes rows on its own clock when no
# SYNC comes, e.g. after target-rt ended).
tru = [r for r in csv.DictReader(open(sys.argv[2])) if r.get("sync_event", "1") == "1"]
n = min(len(cap), len(tru))
print("X-axis force, means over each weight plateau (sensorless estimate vs emulated sensor vs truth):")
print("  weight    estimate (RTOB)    sensor    true force")
for kg, t0, t1 in [(0.0, 0.5, 1.9), (1.0, 2.6, 3.9), (2.0, 4.6, 5.9), (0.0, 6.6, 7.9)]:
    rows = [k for k in range(n) if t0 <= float(tru[k]["t_s"]) < t1 and cap[k]["running"] == "1"]
    if not rows:
        continue
    mean = lambda f: sum(f(k) for k in rows) / len(rows)
    est = mean(lambda k: float(cap[k]["x.f_dob_friction"]))
    sen = mean(lambda k: float(cap[k]["x.f_sensor"]))
    ft = mean(lambda k: float(tru[k]["x.force_true_n"]))
    print(f"  {kg:4.1f} kg   {est:9.2f} N        {sen:7.2f} N   {ft:7.2f} N")
PY
fi
