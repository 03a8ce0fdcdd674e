#!/usr/bin/env bash
# Benchmark (not a timed test): the rig's hard timing against this machine's own limits, side by
# side in one run, interleaved (rounds alternate the order) so that a neighbour's noise falls on
# both sides alike.
#
#   Realtime (DURATION_S each, ROUNDS times): cyclictest (Debian's rt-tests; SCHED_FIFO PRIO,
#     mlockall, 1 kHz, one thread pinned to CPU) against target-rt + plant-emulator in realtime
#     (cycle thread SCHED_FIFO PRIO pinned to CPU, plant PRIO-10 on the same CPU, both HTTP
#     servers on loopback kept off CPU): wake latency p50/p99/p99.9/max, exec time, missed and
#     late feedback, feedback inside the window, SYNC-to-answer latency.
#   Lockstep (LOCKSTEP_S of ping-pong, LOCKSTEP_CYCLES of rig, PY_CYCLES of python, ROUNDS times):
#     cycles/s of the rig against a C ping-pong of one datagram on the same loopback multicast
#     (tests/bench/pingpong.c, built here with gcc) and a python-can peer with the rig's frame
#     pattern (tests/bench/pycan_peer.py, in a private network namespace: python-can does not
#     pin itself to loopback). All contenders run at the same SCHED_FIFO priority when root.
#   Shared memory, in the same rounds: the rig in lockstep over --bus shm://NAME against its own
#     ceiling, a ping-pong over the same shared-memory bus (crates/rig-can/examples/
#     shm_pingpong.rs: ShmBus alone, 1 and 3 frames each way, busy-polled).
#   Fixed cost per run: wall time of a whole lockstep run of FIXED_CYCLES (10) cycles, process
#     starts, bring-up and enable included, over UDP and over shm (median of FIXED_RUNS, 5), and
#     where it goes (target-rt's report: its loop's wall time, of it the SYNC phase).
#   Short sweep: 8 lockstep runs of 2 s one after another, each its own process pair, as
#     `target-rt test --jobs 1` runs them (a generated suite: observer_g over 8 values); with
#     BEFORE_TARGET_BIN / BEFORE_PLANT_BIN (an older build) that build too, interleaved.
#
#   tests/bench/timing.sh [DURATION_S=10] [ROUNDS=2]
# Env: LOCKSTEP_CYCLES (20000), LOCKSTEP_S (2), PY_CYCLES (3000), PRIO (80), CPU (last CPU),
#   PLANT_CPU (the realtime plant's CPU, default CPU), SPIN_US (target-rt --spin-us, 150), BUSY_POLL_US (lockstep --busy-poll-us of both and of the C
#   ping-pong, 50), OUT (JSON, target/bench/timing.json), PLANT_BIN/TARGET_BIN
#   (else the release build is built), PYTHON (else /var/lib/hil-rig/venv/bin/python).
# Needs root for SCHED_FIFO/mlockall and to install rt-tests; without root it runs, and says so.
# The machines are shared: compare the columns of one run; the JSON records uptime's load.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
duration=${1:-10}
rounds=${2:-2}
cycles=${LOCKSTEP_CYCLES:-20000}
pp_s=${LOCKSTEP_S:-2}
py_cycles=${PY_CYCLES:-3000}
prio=${PRIO:-80}
plant_prio=$(( prio > 10 ? prio - 10 : 1 ))
ncpu=$(nproc)
cpu=${CPU:-$(( ncpu - 1 ))}
spin=${SPIN_US:-150}
# Without CPU / PLANT_CPU / SPIN_US the realtime rig runs with its one documented switch,
# --tuned on both processes (the same placement and spin tail, chosen by the binaries).
if [ -z "${CPU:-}${PLANT_CPU:-}${SPIN_US:-}" ]; then
    plant_place=(--tuned); target_place=(--tuned); placement="--tuned"
else
    plant_place=(--cpu "${PLANT_CPU:-$cpu}"); target_place=(--cpu "$cpu" --spin-us "$spin")
    placement="--cpu $cpu --spin-us $spin, plant --cpu ${PLANT_CPU:-$cpu}"
fi
busy=${BUSY_POLL_US:-50}
out=${OUT:-$root/target/bench/timing.json}
python=${PYTHON:-/var/lib/hil-rig/venv/bin/python}
is_root=0; [ "$(id -u)" = 0 ] && is_root=1

if [ -z "${PLANT_BIN:-}" ] || [ -z "${TARGET_BIN:-}" ]; then
    (cd "$root" && cargo build -q --release -p plant-emulator -p target-rt)
    dir="${CARGO_TARGET_DIR:-$root/target}/release"
    PLANT_BIN="$dir/plant-emulator"
    TARGET_BIN="$dir/target-rt"
fi
if [ -z "${SHM_PINGPONG_BIN:-}" ]; then
    (cd "$root" && cargo build -q --release -p rig-can --example shm_pingpong)
    SHM_PINGPONG_BIN="${CARGO_TARGET_DIR:-$root/target}/release/examples/shm_pingpong"
fi
fixed_cycles=${FIXED_CYCLES:-10}
fixed_runs=${FIXED_RUNS:-5}
before_target=${BEFORE_TARGET_BIN:-}
before_plant=${BEFORE_PLANT_BIN:-}
if ! command -v cyclictest >/dev/null; then
    if [ "$is_root" = 1 ]; then
        echo "installing rt-tests (cyclictest) from Debian ..."
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q rt-tests >/dev/null 2>&1 ||
            { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q rt-tests >/dev/null; }
    else
        echo "cyclictest missing and not root: install Debian's rt-tests" >&2; exit 1
    fi
fi
if ! "$python" -c 'import can' 2>/dev/null; then
    # A fresh machine: a venv of its own with the tests' python-can pin (cached).
    venv="${HIL_CACHE:-/var/cache/hil-rig}/bench-venv"
    if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import can' 2>/dev/null; then
        echo "creating $venv with python-can ..."
        mkdir -p "$(dirname "$venv")"
        python3 -m venv "$venv"
        pin=$(grep -i '^python-can' "$root/tests/python/requirements.txt" || echo python-can)
        "$venv/bin/pip" install -q "$pin" msgpack
    fi
    python="$venv/bin/python"
fi
command -v gcc >/dev/null || { echo "gcc missing" >&2; exit 1; }

work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    rm -rf "$work"
}
trap cleanup EXIT
gcc -O2 -Wall -o "$work/pingpong" "$here/pingpong.c"
mkdir -p "$(dirname "$out")"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
bus_port() { echo $(( 46000 + RANDOM % 900 )); }
# Same scheduling for every lockstep contender (target-rt sets its own cycle thread to it too).
fifo() { if [ "$is_root" = 1 ]; then chrt -f "$prio" "$@"; else "$@"; fi; }
rt_prio=$([ "$is_root" = 1 ] && echo "$prio" || echo 0)
rt_plant=$([ "$is_root" = 1 ] && echo "$plant_prio" || echo 0)

uptime_before=$(uptime)
echo "machine: $(nproc) CPUs, $(uname -r); load before: ${uptime_before##*load average: }"
echo "realtime ${duration} s x ${rounds} rounds ($placement; cyclictest on CPU $cpu), SCHED_FIFO $prio; lockstep rig ${cycles} cycles, C ${pp_s} s, python ${py_cycles} cycles"

cyclic() { # ROUND
    local h="$work/cyclic$1.hist"
    local args=(-m -p "$prio" -i 1000 -D "${duration}s" -t 1 -a "$cpu" -q -h 20000 --histfile="$h")
    [ "$is_root" = 1 ] || args=(-i 1000 -D "${duration}s" -t 1 -a "$cpu" -q -h 20000 --histfile="$h")
    cyclictest "${args[@]}" >"$work/cyclic$1.log" 2>&1
}

rig_rt() { # ROUND
    local bus="udp://239.74.163.2:$(bus_port)"
    local hp tp
    hp=$(free_port); tp=$(free_port)
    "$PLANT_BIN" --bus "$bus" --mode realtime --rt-priority "$rt_plant" "${plant_place[@]}" \
        --http "127.0.0.1:$hp" --idle-exit-s 2 >"$work/rt$1.plant.log" 2>&1 &
    local plant=$!
    pids+=("$plant")
    "$TARGET_BIN" --bus "$bus" --mode realtime --rt-priority "$rt_prio" "${target_place[@]}" \
        --duration "$duration" --http "127.0.0.1:$tp" --report "$work/rt$1.json" \
        >"$work/rt$1.target.log" 2>&1 || true
    wait "$plant" || true
    [ -s "$work/rt$1.json" ] || { echo "target-rt gave no report:" >&2; cat "$work/rt$1.target.log" "$work/rt$1.plant.log" >&2; exit 1; }
}

shm_bus() { echo "shm://timing-$$-$RANDOM"; }
rig_lockstep() { # NAME BUSY_POLL_US [BUS]
    local bus="${3:-udp://239.74.163.2:$(bus_port)}"
    fifo "$PLANT_BIN" --bus "$bus" --mode lockstep --http off --idle-exit-s 2 --busy-poll-us "$2" \
        >"$work/$1.plant.log" 2>&1 &
    local plant=$!
    pids+=("$plant")
    "$TARGET_BIN" --bus "$bus" --mode lockstep --rt-priority "$rt_prio" --http off --busy-poll-us "$2" \
        --cycles "$cycles" --report "$work/$1.json" >"$work/$1.target.log" 2>&1 || true
    wait "$plant" || true
    [ -s "$work/$1.json" ] || { echo "lockstep target-rt gave no report:" >&2; cat "$work/$1.target.log" >&2; exit 1; }
}
rigs() { # ROUND
    rig_lockstep "ls$1" "$busy"
    rig_lockstep "lsb$1" 0
    rig_lockstep "lsm$1" "$busy" "$(shm_bus)"
    fifo "$SHM_PINGPONG_BIN" "timing-pp-$$" "$pp_s" "$busy" 1 >"$work/ppm$1.json"
    fifo "$SHM_PINGPONG_BIN" "timing-pp-$$" "$pp_s" "$busy" 3 >"$work/ppm3$1.json"
}

# Wall time (ms) of whole short lockstep runs: both processes started, bring-up, enable, the
# cycles, the exit of target-rt (the plant exits on its own later and is not waited for).
fixed_cost() { # ROUND
    local i bus t0 t1
    for kind in udp shm; do
        : >"$work/fixed-$kind$1.txt"
        for i in $(seq 1 "$fixed_runs"); do
            if [ "$kind" = udp ]; then bus="udp://239.74.163.2:$(bus_port)"; else bus=$(shm_bus); fi
            t0=$(date +%s%N)
            "$PLANT_BIN" --bus "$bus" --mode lockstep --http off --idle-exit-s 1 --busy-poll-us "$busy" \
                >/dev/null 2>&1 &
            local plant=$!
            pids+=("$plant")
            "$TARGET_BIN" --bus "$bus" --mode lockstep --rt-priority 0 --http off --busy-poll-us "$busy" \
                --cycles "$fixed_cycles" --report "$work/fixed-$kind$1-$i.json" >/dev/null 2>&1 || true
            t1=$(date +%s%N)
            echo "$(( (t1 - t0) / 1000 )) $work/fixed-$kind$1-$i.json" >>"$work/fixed-$kind$1.txt"
            wait "$plant" || true
        done
    done
}

# 8 lockstep runs of 2 s, one after another, as `target-rt test --jobs 1` runs a suite: the
# fixed cost per run (process starts, bring-up, the plant's exit) against the runs themselves.
python3 - "$work/sweep2s.toml" <<'PY'
import sys
out = ['description = "timing.sh: 8 lockstep runs of 2 s (observer_g over 8 values)"']
for g in (20, 31, 48, 74, 115, 178, 276, 428):
    out += ["", "[[test]]", f'name = "g{g}"', "duration_s = 2.0", "", "[test.controller]",
            f"set = {{ observer_g = {g} }}", "", "[[test.assess]]", 'name = "runs to the end"',
            'kind = "bound"', 'signal = "running"', "min = 1", "during = [0.5, 1.9]"]
open(sys.argv[1], "w").write("\n".join(out) + "\n")
PY
sweep_one() { # ROUND TAG TARGET PLANT
    local t0 t1
    rm -rf "$work/sweep-$2$1"
    t0=$(date +%s%N)
    "$3" test "$work/sweep2s.toml" --jobs 1 --report-dir "$work/sweep-$2$1" --plant-bin "$4" \
        >"$work/sweep-$2$1.log" 2>&1 || { echo "short sweep ($2) failed:" >&2; tail "$work/sweep-$2$1.log" >&2; exit 1; }
    t1=$(date +%s%N)
    echo $(( (t1 - t0) / 1000 )) >"$work/sweep-$2$1.txt"
}
short_sweep() { # ROUND
    if [ -n "$before_target" ] && [ $(( $1 % 2 )) = 0 ]; then
        sweep_one "$1" before "$before_target" "$before_plant"
    fi
    sweep_one "$1" now "$TARGET_BIN" "$PLANT_BIN"
    if [ -n "$before_target" ] && [ $(( $1 % 2 )) = 1 ]; then
        sweep_one "$1" before "$before_target" "$before_plant"
    fi
}

# The C ping-pong three ways: one datagram each way with blocking receives, the same with the
# busy poll the rig uses in lockstep, and the rig's pattern (3 datagrams out, 3 back) busy-polled.
pingpong() { # ROUND
    fifo "$work/pingpong" 239.74.163.2 "$(bus_port)" "$pp_s" 0 1 >"$work/pp$1.json"
    fifo "$work/pingpong" 239.74.163.2 "$(bus_port)" "$pp_s" "$busy" 1 >"$work/pps$1.json"
    fifo "$work/pingpong" 239.74.163.2 "$(bus_port)" "$pp_s" "$busy" 3 >"$work/pp3$1.json"
}

pycan() { # ROUND
    local port; port=$(bus_port)
    local f=""; [ "$is_root" = 1 ] && f="chrt -f $prio"
    # Inside the namespace the user is root of a user namespace only: no SCHED_FIFO there, so
    # chrt is applied outside, and unshare's children inherit it.
    $f unshare -rn sh -c "ip link set lo up; ip route add 239.0.0.0/8 dev lo;
        '$python' '$here/pycan_peer.py' plant $port & sleep 0.5;
        '$python' '$here/pycan_peer.py' master $port $py_cycles; wait" >"$work/py$1.json" 2>"$work/py$1.log"
}

for r in $(seq 1 "$rounds"); do
    echo "round $r/$rounds ..."
    if [ $(( r % 2 )) = 1 ]; then cyclic "$r"; rig_rt "$r"; else rig_rt "$r"; cyclic "$r"; fi
    case $(( r % 3 )) in
        1) pingpong "$r"; rigs "$r"; pycan "$r" ;;
        2) rigs "$r"; pycan "$r"; pingpong "$r" ;;
        0) pycan "$r"; pingpong "$r"; rigs "$r" ;;
    esac
    fixed_cost "$r"
    short_sweep "$r"
done
uptime_after=$(uptime)

"$python" - "$work" "$rounds" "$out" "$duration" "$cpu" "$prio" "$spin" "$is_root" \
    "$uptime_before" "$uptime_after" "$cycles" "$fixed_cycles" <<'PY'
import json, platform, statistics, subprocess, sys
work, rounds, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
duration, cpu, prio, spin, is_root = float(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]), int(sys.argv[7]), sys.argv[8] == "1"
up_before, up_after, cycles = sys.argv[9], sys.argv[10], int(sys.argv[11])

def cyclic(r):
    counts, mx = {}, None
    for line in open(f"{work}/cyclic{r}.hist"):
        if line.startswith("# Max Latencies:"):
            mx = float(line.split(":")[1].split()[0])
        elif line[:1].isdigit():
            us, n = line.split()[:2]
            counts[int(us)] = int(n)
    total = sum(counts.values())
    def q(p):
        rank, seen = max(1, int(-(-p * total // 1))), 0
        for us in sorted(counts):
            seen += counts[us]
            if seen >= rank:
                return float(us)
        return mx
    return {"p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": mx, "count": total}

rt, cy, ls, lsb, pp, pps, pp3, py = [], [], [], [], [], [], [], []
lsm, ppm, ppm3, fixed_udp, fixed_shm = [], [], [], [], []
sweep_now, sweep_before = [], []
for r in range(1, rounds + 1):
    rep = json.load(open(f"{work}/rt{r}.json"))
    t = rep["timing"]
    rt.append({
        "wake_latency_us": rep["wake_latency_us"], "exec_us": rep["exec_us"],
        "feedback_latency_us": t["feedback_latency_us"], "missed_feedback": rep["missed_feedback"],
        "late_feedback": rep["late_feedback"], "overruns": rep["overruns"],
        "run_cycles": rep["run_cycles"], "feedback_on_time_share": t["feedback_on_time_share"],
        "late_kernel_wakes": t["late_kernel_wakes"], "spun_wakes": t["spun_wakes"],
        "outcome": rep["outcome"], "rt": rep["rt"],
    })
    cy.append(cyclic(r))
    ppm.append(json.load(open(f"{work}/ppm{r}.json")))
    ppm3.append(json.load(open(f"{work}/ppm3{r}.json")))
    for kind, rows in (("udp", fixed_udp), ("shm", fixed_shm)):
        for line in open(f"{work}/fixed-{kind}{r}.txt"):
            us, rep_path = line.split()
            try:
                rep = json.load(open(rep_path))
                loop_ms, sync_ms = 1e3 * rep["wall_time_s"], 1e3 * rep["timing"]["sync_wall_time_s"]
            except (OSError, ValueError, KeyError):
                loop_ms = sync_ms = float("nan")
            rows.append({"total": int(us) / 1000, "loop": loop_ms, "sync": sync_ms})
    sweep_now.append(int(open(f"{work}/sweep-now{r}.txt").read()) / 1e6)
    try:
        sweep_before.append(int(open(f"{work}/sweep-before{r}.txt").read()) / 1e6)
    except OSError:
        pass
    for name, rows in (("ls", ls), ("lsb", lsb), ("lsm", lsm)):
        l = json.load(open(f"{work}/{name}{r}.json"))
        rows.append({"cycles_per_s": l["timing"]["cycles_per_s"], "cycles": l["cycles"],
                     "feedback_latency_us": l["timing"]["feedback_latency_us"],
                     "missed_feedback": l["missed_feedback"], "outcome": l["outcome"]})
    pp.append(json.load(open(f"{work}/pp{r}.json")))
    pps.append(json.load(open(f"{work}/pps{r}.json")))
    pp3.append(json.load(open(f"{work}/pp3{r}.json")))
    try:
        py.append(json.loads(open(f"{work}/py{r}.json").read().strip().splitlines()[-1]))
    except Exception:
        sys.exit("python-can peer failed:\n" + open(f"{work}/py{r}.log").read())

med = statistics.median
def m(rows, *path):
    vals = []
    for row in rows:
        v = row
        for k in path:
            v = v[k]
        vals.append(v)
    return med(vals)

def worst(rows, *path):
    vals = []
    for row in rows:
        v = row
        for k in path:
            v = v[k]
        vals.append(v)
    return max(vals)

def ratio(a, b):
    return a / b if b else float("nan")

res = {"rounds": rounds, "realtime": {}, "lockstep": {}}
print()
print(f"Realtime, 1 kHz, {duration:g} s x {rounds} rounds, CPU {cpu}, SCHED_FIFO {prio}"
      f"{'' if is_root else ' (NOT ROOT: SCHED_OTHER)'}, spin tail {spin} us; median over rounds, max = worst round")
print(f"{'wake latency (us)':28}{'cyclictest':>12}{'target-rt':>12}{'rig/cyclic':>12}")
for k, agg in [("p50", m), ("p99", m), ("p999", m), ("max", worst)]:
    c = agg(cy, k)
    t = agg(rt, "wake_latency_us", k)
    res["realtime"][f"wake_{k}_us"] = {"cyclictest": c, "target_rt": t, "ratio": ratio(t, c)}
    print(f"{k:28}{c:12.1f}{t:12.1f}{ratio(t, c):12.2f}")
fb = {k: m(rt, "feedback_latency_us", k) for k in ("p50", "p99", "p999")}
fb["max"] = worst(rt, "feedback_latency_us", "max")
ex = {k: m(rt, "exec_us", k) for k in ("p50", "p99", "p999")}
ex["max"] = worst(rt, "exec_us", "max")
share = min(r["feedback_on_time_share"] for r in rt)
res["realtime"].update({
    "exec_us": ex, "sync_to_answer_us": fb, "feedback_on_time_share_min": share,
    "missed_feedback": sum(r["missed_feedback"] for r in rt),
    "late_feedback": sum(r["late_feedback"] for r in rt),
    "overruns": sum(r["overruns"] for r in rt),
    "run_cycles": sum(r["run_cycles"] for r in rt),
    "late_kernel_wakes": sum(r["late_kernel_wakes"] for r in rt),
    "outcomes": [r["outcome"] for r in rt], "rt_setup": rt[0]["rt"],
    "per_round": {"cyclictest": cy, "target_rt": rt},
})
print(f"{'exec (us) p50/p99/p99.9/max':28}{ex['p50']:8.1f}{ex['p99']:8.1f}{ex['p999']:8.1f}{ex['max']:8.1f}")
print(f"{'SYNC->answer (us) same':28}{fb['p50']:8.1f}{fb['p99']:8.1f}{fb['p999']:8.1f}{fb['max']:8.1f}")
print(f"feedback inside the window: {100 * share:.3f} % of run cycles (worst round); "
      f"missed {res['realtime']['missed_feedback']}, late {res['realtime']['late_feedback']}, "
      f"overruns {res['realtime']['overruns']}, kernel wakes past the spin tail {res['realtime']['late_kernel_wakes']}")

c_pp, c_pps, c_pp3 = m(pp, "per_s"), m(pps, "per_s"), m(pp3, "per_s")
c_rig, c_rigb, c_py = m(ls, "cycles_per_s"), m(lsb, "cycles_per_s"), m(py, "per_s")
# The ceiling is the fastest one-datagram ping-pong of this run.
ceiling = max(c_pp, c_pps)
res["lockstep"] = {
    "c_pingpong_blocking_per_s": c_pp, "c_pingpong_busy_poll_per_s": c_pps,
    "c_pingpong_3x3_busy_poll_per_s": c_pp3, "c_ceiling_per_s": ceiling,
    "rig_cycles_per_s": c_rig, "rig_no_busy_poll_cycles_per_s": c_rigb,
    "python_can_cycles_per_s": c_py,
    "rig_over_c": ratio(c_rig, ceiling), "rig_over_c_blocking": ratio(c_rig, c_pp),
    "rig_over_c_3x3": ratio(c_rig, c_pp3), "rig_over_python": ratio(c_rig, c_py),
    "rig_sync_to_answer_us": {k: m(ls, "feedback_latency_us", k) for k in ("p50", "p99", "max")},
    "per_round": {"c_blocking": pp, "c_busy_poll": pps, "c_3x3": pp3, "rig": ls, "rig_no_busy_poll": lsb, "python": py},
}
print()
print(f"Lockstep, median of {rounds} rounds (rig: {cycles} cycles each; a cycle = 2 RPDOs + SYNC out, 2 TPDOs + sensor back)")
print(f"{'':46}{'per s':>10}{'rig / it':>10}")
print(f"{'C ping-pong, 1 datagram each way, blocking':46}{c_pp:10.0f}{ratio(c_rig, c_pp):10.2f}")
print(f"{'C ping-pong, 1 datagram each way, busy poll':46}{c_pps:10.0f}{ratio(c_rig, c_pps):10.2f}")
print(f"{'C ping-pong, 3 datagrams each way, busy poll':46}{c_pp3:10.0f}{ratio(c_rig, c_pp3):10.2f}")
print(f"{'python-can peer, rig pattern':46}{c_py:10.0f}{ratio(c_rig, c_py):10.2f}")
print(f"{'rig without busy poll':46}{c_rigb:10.0f}{ratio(c_rig, c_rigb):10.2f}")
print(f"{'rig (target-rt + plant-emulator)':46}{c_rig:10.0f}")

c_rigm, c_ppm, c_ppm3 = m(lsm, "cycles_per_s"), m(ppm, "per_s"), m(ppm3, "per_s")
res["shm"] = {
    "rig_cycles_per_s": c_rigm, "pingpong_per_s": c_ppm, "pingpong_3x3_per_s": c_ppm3,
    "rig_over_pingpong": ratio(c_rigm, c_ppm), "rig_over_pingpong_3x3": ratio(c_rigm, c_ppm3),
    "rig_over_udp_rig": ratio(c_rigm, c_rig),
    "rig_sync_to_answer_us": {k: m(lsm, "feedback_latency_us", k) for k in ("p50", "p99", "max")},
    "per_round": {"rig": lsm, "pingpong": ppm, "pingpong_3x3": ppm3},
}
print()
print(f"Shared memory (--bus shm://NAME), median of {rounds} rounds, same busy poll as the UDP rows")
print(f"{'':46}{'per s':>10}{'rig / it':>10}")
print(f"{'shm ping-pong, 1 frame each way, busy poll':46}{c_ppm:10.0f}{ratio(c_rigm, c_ppm):10.2f}")
print(f"{'shm ping-pong, 3 frames each way, busy poll':46}{c_ppm3:10.0f}{ratio(c_rigm, c_ppm3):10.2f}")
print(f"{'rig over UDP (above)':46}{c_rig:10.0f}{ratio(c_rigm, c_rig):10.2f}")
print(f"{'rig over shm (target-rt + plant-emulator)':46}{c_rigm:10.0f}")

fixed_cycles = int(sys.argv[12])
def parts(rows):
    tot = [r["total"] for r in rows]
    return {"median": med(tot), "min": min(tot), "max": max(tot), "runs": tot,
            # Medians of each part over the runs: they need not add up to the total's median.
            "start_exit_median": med([r["total"] - r["loop"] for r in rows]),
            "bringup_median": med([r["loop"] - r["sync"] for r in rows]),
            "sync_phase_median": med([r["sync"] for r in rows])}
res["fixed_cost_ms"] = {"cycles": fixed_cycles, "udp": parts(fixed_udp), "shm": parts(fixed_shm)}
print()
print(f"Fixed cost: wall time of a whole lockstep run of {fixed_cycles} cycles (process starts, bring-up, enable)")
for k in ("udp", "shm"):
    v = res["fixed_cost_ms"][k]
    print(f"{k:46}median {v['median']:8.1f} ms  min {v['min']:8.1f}  max {v['max']:8.1f}  ({len(v['runs'])} runs)")
    print(f"{'  of it (medians): start + exit / bring-up / SYNC phase':46}"
          f"{v['start_exit_median']:8.1f} {v['bringup_median']:8.1f} {v['sync_phase_median']:8.1f} ms")
res["short_sweep_s"] = {"runs": 8, "run_s": 2.0, "now": sweep_now, "now_median": med(sweep_now)}
print()
print(f"Short sweep: 8 lockstep runs of 2 s one after another (target-rt test --jobs 1), median of {len(sweep_now)}")
print(f"{'this build':46}{med(sweep_now):8.2f} s")
if sweep_before:
    res["short_sweep_s"].update({"before": sweep_before, "before_median": med(sweep_before),
                                 "now_over_before": ratio(med(sweep_now), med(sweep_before))})
    print(f"{'BEFORE_TARGET_BIN build':46}{med(sweep_before):8.2f} s   now / before {ratio(med(sweep_now), med(sweep_before)):.2f}")

def run(cmd):
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return ""
res["machine"] = {
    "kernel": platform.release(), "cpus": int(run(["nproc"]) or 0),
    "lscpu": run(["lscpu"]), "load_before": up_before.strip(), "load_after": up_after.strip(),
    "root": is_root,
}
res["targets"] = {
    "wake_p99_at_or_below_cyclictest": res["realtime"]["wake_p99_us"]["target_rt"] <= res["realtime"]["wake_p99_us"]["cyclictest"],
    "wake_max_at_or_below_cyclictest": res["realtime"]["wake_max_us"]["target_rt"] <= res["realtime"]["wake_max_us"]["cyclictest"],
    "feedback_on_time_999": share >= 0.999,
    "lockstep_half_of_c": res["lockstep"]["rig_over_c"] >= 0.5,
    "lockstep_5x_python": res["lockstep"]["rig_over_python"] >= 5.0,
    "shm_lockstep_100k": c_rigm >= 100_000,
    "shm_lockstep_half_of_shm_pingpong": res["shm"]["rig_over_pingpong"] >= 0.5,
    "fixed_cost_50ms": res["fixed_cost_ms"]["shm"]["median"] <= 50,
}
if sweep_before:
    res["targets"]["short_sweep_third_of_before"] = res["short_sweep_s"]["now_over_before"] <= 1 / 3
print()
print("targets:", ", ".join(f"{k} {'MET' if v else 'MISSED'}" for k, v in res["targets"].items()))
print(f"load before: {up_before.split('load average:')[-1].strip()}; after: {up_after.split('load average:')[-1].strip()}")
json.dump(res, open(out, "w"), indent=1)
print(f"JSON: {out}")
PY
