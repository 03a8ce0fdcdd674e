#!/usr/bin/env bash
# Benchmark (not a timed test): what --record costs the cycle. target-rt + plant-emulator in
# realtime at 1 kHz, ROUNDS rounds of DURATION_S each without and with recording (both
# processes: MCAP + MF4, target-rt also candump + ASC), interleaved (the order alternates) so
# that a neighbour's noise falls on both sides alike. Prints target-rt's exec-time p50 / p99 /
# max, missed feedback and overruns per run and the medians per side.
#
#   tests/bench/recording.sh [DURATION_S=10] [ROUNDS=3]
# Env: PLANT_BIN / TARGET_BIN (else the release build is built), PRIO (SCHED_FIFO of the cycle,
#   80; the plant PRIO-10; needs root), PORT (UDP port, 45990), OUT (folder, a temp dir).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
duration=${1:-10}
rounds=${2:-3}
prio=${PRIO:-80}
port=${PORT:-45990}
out=${OUT:-$(mktemp -d /tmp/rec-bench.XXXXXX)}
mkdir -p "$out"
if [ -z "${PLANT_BIN:-}" ] || [ -z "${TARGET_BIN:-}" ]; then
    (cd "$root" && cargo build -q --release -p plant-emulator -p target-rt)
    dir="${CARGO_TARGET_DIR:-$root/target}/release"
    PLANT_BIN="$dir/plant-emulator"
    TARGET_BIN="$dir/target-rt"
fi
bus="udp://239.74.163.2:$port"
cycles=$(( duration * 1000 ))

one() { # $1 = side (plain|record), $2 = round
    local d="$out/$1-$2"; mkdir -p "$d"
    local prec=() trec=()
    if [ "$1" = record ]; then
        prec=(--record "$d/plant.mcap" --record "$d/plant.mf4")
        trec=(--record "$d/target.mcap" --record "$d/target.mf4" --record "$d/target.log" --record "$d/target.asc")
    fi
    "$PLANT_BIN" --bus "$bus" --mode realtime --idle-exit-s 3 --rt-priority $(( prio - 10 )) \
        --truth "$d/truth.csv" "${prec[@]}" >"$d/plant.out" 2>&1 &
    local pp=$!
    sleep 0.5
    "$TARGET_BIN" --bus "$bus" --mode realtime --cycles "$cycles" --rt-priority "$prio" \
        --capture "$d/capture.csv" --report "$d/report.json" "${trec[@]}" >"$d/target.out" 2>&1 || true
    kill -TERM "$pp" 2>/dev/null || true
    wait "$pp" 2>/dev/null || true
    python3 - "$d/report.json" "$1" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
e = r["exec_us"]
rec = r.get("record") or {}
print(f'{sys.argv[2]:<7} exec_us p50 {e["p50"]:7.1f} p99 {e["p99"]:7.1f} max {e["max"]:8.1f}  '
      f'missed_feedback {r["missed_feedback"]:4d} overruns {r["overruns"]:3d}  '
      f'record drops {rec.get("dropped_rows", "-")}/{rec.get("dropped_frames", "-")}')
PY
}

echo "recording cost: $rounds rounds x ${duration}s, realtime 1 kHz, load: $(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq 1 "$rounds"); do
    if [ $(( r % 2 )) = 1 ]; then one plain "$r"; one record "$r"; else one record "$r"; one plain "$r"; fi
done | tee "$out/runs.txt"
python3 - "$out/runs.txt" <<'PY'
import re, statistics, sys
rows = {}
for line in open(sys.argv[1]):
    side = line.split()[0]
    p99 = float(re.search(r"p99 +([\d.]+)", line).group(1))
    missed = int(re.search(r"missed_feedback +(\d+)", line).group(1))
    rows.setdefault(side, []).append((p99, missed))
for side, v in rows.items():
    print(f"median {side:<7} exec p99 {statistics.median(p for p, _ in v):7.1f} us, "
          f"missed feedback {statistics.median(m for _, m in v)}")
PY
echo "runs in $out"
