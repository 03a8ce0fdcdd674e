#!/usr/bin/env bash
# Benchmark (not a timed test): does HTTP load disturb the cycle? Runs target-rt in realtime
# against a realtime plant-emulator twice, for DURATION seconds each, with its HTTP server on
# loopback both times: once idle, once under a bounded load (GET /status at RATE req/s on one
# keep-alive connection plus one SSE stream of every signal at full rate). Prints the cycle's
# wake-up latency p99 and max (from the run reports) side by side and their ratios.
#
#   tests/bench/http_load.sh [DURATION_S=5] [RATE=200]
# Env: PLANT_BIN/TARGET_BIN (else the debug build is built), RT_PRIORITY (target-rt's
# SCHED_FIFO priority, default 80; the plant uses RT_PRIORITY-10; 0 = none).
# The machines are shared and noisy: compare the two columns of one run, not absolute times.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
duration=${1:-5}
rate=${2:-200}
prio=${RT_PRIORITY:-80}
plant_prio=$(( prio > 10 ? prio - 10 : 0 ))

if [ -z "${PLANT_BIN:-}" ] || [ -z "${TARGET_BIN:-}" ]; then
    (cd "$root" && cargo build -q -p plant-emulator -p target-rt)
    dir="${CARGO_TARGET_DIR:-$root/target}/debug"
    PLANT_BIN="$dir/plant-emulator"
    TARGET_BIN="$dir/target-rt"
fi
work=$(mktemp -d)
pids=()
# CPU=N: pin both cycles to CPU N and keep their HTTP runtimes, writers and the load off it.
# SOFTIRQ_PRIO=N (root): run the kernel's softirq threads (ksoftirqd) at SCHED_FIFO N for the
# benchmark and restore them afterwards. On a stock kernel the UDP bus's packets are delivered in
# softirq context; under load that work moves to ksoftirqd, a SCHED_OTHER thread that the HTTP
# server and the load generator then delay. A PREEMPT_RT setup prioritizes these threads.
softirq_saved=()
restore_softirq() {
    local entry
    for entry in "${softirq_saved[@]}"; do
        # pid:policy-flag:priority
        IFS=: read -r pid flag prio <<<"$entry"
        chrt "$flag" -p "$prio" "$pid" 2>/dev/null || true
    done
}
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    restore_softirq
    rm -rf "$work"
}
trap cleanup EXIT
if [ -n "${SOFTIRQ_PRIO:-}" ]; then
    for pid in $(pgrep -x 'ksoftirqd/[0-9]+' || true); do
        policy=$(chrt -p "$pid" | sed -n 's/.*policy: SCHED_\([A-Z]*\).*/\1/p')
        prio_now=$(chrt -p "$pid" | sed -n 's/.*priority: \([0-9]*\).*/\1/p')
        case $policy in FIFO) flag=-f ;; RR) flag=-r ;; BATCH) flag=-b ;; IDLE) flag=-i ;; *) flag=-o ;; esac
        softirq_saved+=("$pid:$flag:${prio_now:-0}")
        chrt -f -p "$SOFTIRQ_PRIO" "$pid"
    done
    echo "ksoftirqd threads at SCHED_FIFO $SOFTIRQ_PRIO for this benchmark (${#softirq_saved[@]} threads)"
fi

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# run NAME LOAD(0|1): one realtime run; leaves $work/NAME.json (report) and NAME.load.json.
run() {
    local name=$1 load=$2
    local bus="udp://239.74.163.2:$((46000 + RANDOM % 400))"
    local port
    port=$(free_port)
    "$PLANT_BIN" --bus "$bus" --mode realtime --rt-priority "$plant_prio" --http off ${CPU:+--cpu "$CPU"} \
        --idle-exit-s 2 >"$work/$name.plant.log" 2>&1 &
    local plant=$!
    pids+=($plant)
    "$TARGET_BIN" --bus "$bus" --mode realtime --rt-priority "$prio" --duration "$duration" ${CPU:+--cpu "$CPU"} \
        --http "127.0.0.1:$port" --report "$work/$name.json" >"$work/$name.target.log" 2>&1 &
    local target=$!
    pids+=($target)
    if [ "$load" = 1 ]; then
        for _ in $(seq 1 50); do
            curl -fsS "http://127.0.0.1:$port/status" >/dev/null 2>&1 && break
            sleep 0.05
        done
        # Stops a little before the run ends (target-rt serves only while it runs).
        local load_s
        load_s=$(python3 -c "print(max(0.5, $duration - 0.7))")
        python3 "$here/load.py" "http://127.0.0.1:$port" "$rate" "$load_s" >"$work/$name.load.json" &
        pids+=($!)
    fi
    if ! wait "$target"; then
        echo "target-rt failed in run $name:" >&2
        cat "$work/$name.target.log" "$work/$name.plant.log" >&2
        exit 1
    fi
    wait "$plant" || true
    [ "$load" = 1 ] && wait
    return 0
}

# REPEAT=N alternates N idle/loaded pairs and compares medians: on a shared machine a
# neighbour's burst then hits one pair, not the verdict.
repeat=${REPEAT:-1}
for i in $(seq 1 "$repeat"); do
    run "idle$i" 0
    run "loaded$i" 1
done

python3 - "$work" "$rate" "$duration" "$repeat" <<'PY'
import json, statistics, sys
work, rate, duration, repeat = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
idle = [json.load(open(f"{work}/idle{i}.json")) for i in range(1, repeat + 1)]
loaded = [json.load(open(f"{work}/loaded{i}.json")) for i in range(1, repeat + 1)]
loads = [json.load(open(f"{work}/loaded{i}.load.json")) for i in range(1, repeat + 1)]
def med(runs, key, field):
    return statistics.median(r[key][field] for r in runs)
def ratio(x, y):
    return f"{y / x:.2f}" if x > 0 else "n/a"
print(f"target-rt realtime, {idle[0]['period_us']} us period, {duration} s per run, {repeat} idle/loaded pair(s); "
      f"load: GET /status at {rate}/s + 1 SSE stream (all signals, every cycle)")
print(f"load done (last pair): {loads[-1]}")
if repeat > 1:
    print("per pair, wake latency p99 us idle -> loaded:",
          ", ".join(f"{a['wake_latency_us']['p99']:.0f}->{b['wake_latency_us']['p99']:.0f}" for a, b in zip(idle, loaded)))
label = "median " if repeat > 1 else ""
print(f"{'':26}{'idle':>10}{'loaded':>10}{'ratio':>8}")
for name, key, field in [
    ("wake latency p99 us", "wake_latency_us", "p99"),
    ("wake latency max us", "wake_latency_us", "max"),
    ("exec p99 us", "exec_us", "p99"),
    ("exec max us", "exec_us", "max"),
]:
    x, y = med(idle, key, field), med(loaded, key, field)
    print(f"{label + name:26}{x:10.1f}{y:10.1f}{ratio(x, y):>8}")
for name in ["overruns", "missed_feedback"]:
    print(f"{'total ' + name:26}{sum(r[name] for r in idle):10d}{sum(r[name] for r in loaded):10d}")
PY
