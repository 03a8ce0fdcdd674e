#!/usr/bin/env bash
# Runs inside the vcan guest (started by tests/vcan/run.sh through scripts/vcan/run-in-guest.sh).
#
# Records the bus with candump, runs plant-emulator + target-rt on socketcan:vcan0 in lockstep
# and in realtime, reads two objects of a running emulated drive by SDO with python canopen,
# and tries the "missing interface" and "interface down" errors. It judges nothing: every step
# leaves its exit code in $OUT/steps.tsv and its files in $OUT; tests/vcan/check.py decides.
#
# Environment (set by run.sh): BIN (folder with the binaries), PY (python with python-can and
# canopen), OUT (writable folder), RIGCAN_TESTS (rig-can's unit test binary, optional),
# VCAN_LOCKSTEP_CYCLES, VCAN_REALTIME_S, VCAN_REALTIME_PERIOD_US.
set -uo pipefail

: "${BIN:?}" "${PY:?}" "${OUT:?}"
LS_CYCLES=${VCAN_LOCKSTEP_CYCLES:-2000}
RT_SECONDS=${VCAN_REALTIME_S:-5}
# The emulated guest needs about 2 ms per lockstep cycle, and target-rt stops after 10 cycles
# without feedback: at 1 ms the realtime run would end on "feedback lost", not on request.
RT_PERIOD_US=${VCAN_REALTIME_PERIOD_US:-10000}
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
PLANT=$BIN/plant-emulator
TARGET=$BIN/target-rt
IF=vcan0
BUS=socketcan:$IF

say() { printf '[guest %6.1fs] %s\n' "$SECONDS" "$*"; }
# step NAME RC: one line per step for the checker.
step() { printf '%s\t%s\n' "$1" "$2" >>"$OUT/steps.tsv"; }
: >"$OUT/steps.tsv"
T0=$(date +%s.%N)
# Durations of the phases, for docs/vcan.md (guest time is emulated: only a rough guide).
mark() { awk -v a="$T0" -v b="$(date +%s.%N)" -v n="$1" 'BEGIN { printf "%s\t%.1f\n", n, b - a }' >>"$OUT/times.tsv"; }
: >"$OUT/times.tsv"

ip -details link show "$IF" >"$OUT/link.txt" 2>&1
step link $?
# Run the binaries from the guest's memory: started from the host's files they page in over
# 9p, which took 20-65 s per start beside two CPU hogs while the guest's nice was lost (see
# run-in-guest.sh, autogroup); from memory the plant starts in 2-4 s there.
LOCAL_BIN=$(mktemp -d /tmp/vcan-bin.XXXXXX)
if cp "$PLANT" "$TARGET" "$LOCAL_BIN/"; then
    PLANT=$LOCAL_BIN/plant-emulator
    TARGET=$LOCAL_BIN/target-rt
fi
mark copy

# candump with every error class enabled (#FFFFFFFF), so that error frames would be logged;
# -d reports frames the recorder itself dropped (the checker fails on any: a gap in the log
# would look like a protocol violation). It logs to the guest's /tmp (memory), not straight
# to the 9p rwdir: writing there is slow enough to make candump drop frames in lockstep runs.
# -r: a 4 MiB receive buffer rides out the slow emulated CPU.
CANDUMP_PID=""
CANDUMP_LOG=""
DUMP_TMP=$(mktemp -d /tmp/vcan-dump.XXXXXX)
dump_start() { # $1 = log name
    CANDUMP_LOG=$1
    candump -L -d -r 4194304 "$IF,0:0,#FFFFFFFF" >"$DUMP_TMP/$1" 2>"$OUT/$1.err" &
    CANDUMP_PID=$!
    # candump needs a moment to bind; frames sent before that would be missing from the log
    # (and the boot-ups that wait_ready looks for). A slow guest can take longer than a fixed
    # sleep to start it: wait for its CAN socket (at most 60 s), then for the bind.
    local i
    for ((i = 0; i < 1200; i++)); do
        ls -l "/proc/$CANDUMP_PID/fd" 2>/dev/null | grep -q 'socket:' && break
        sleep 0.05
    done
    sleep 0.5
}
dump_stop() {
    sleep 0.3
    kill -INT "$CANDUMP_PID" 2>/dev/null
    wait "$CANDUMP_PID" 2>/dev/null
    cp "$DUMP_TMP/$CANDUMP_LOG" "$OUT/$CANDUMP_LOG"
    CANDUMP_PID=""
}

# Emulated nodes: drives 1 and 2, force sensor 0x10 (their boot-ups are 0x701, 0x702, 0x710).
NODES=(1 2 16)
# How long the plant may take from its start to its last boot-up on the bus (guest time, s).
PLANT_READY_BUDGET_S=${VCAN_PLANT_READY_S:-120}
# target-rt's bring-up timeouts at a normal speed (its defaults, ms): boot, SDO, enable.
BOOT_MS=3000 SDO_MS=1000 ENABLE_MS=2000
# Plant start-to-boot-up time (s) of an unloaded guest: the unit of the slowness factor.
QUIET_READY_S=${VCAN_QUIET_READY_S:-1}

# wait_ready NAME PID: waits until the candump log holds every node's boot-up (the plant has
# opened the bus and runs its loop), at most PLANT_READY_BUDGET_S; prints the seconds taken.
# Returns 1 if the plant died or the budget ran out.
wait_ready() {
    local name=$1 pid=$2 t0 id missing
    t0=$(date +%s.%N)
    while :; do
        missing=0
        for id in "${NODES[@]}"; do
            grep -q " $IF $(printf '%03X' $((0x700 + id)))#00\$" "$DUMP_TMP/$CANDUMP_LOG" || missing=1
        done
        [[ $missing -eq 0 ]] && break
        kill -0 "$pid" 2>/dev/null || return 1
        awk -v a="$t0" -v b="$(date +%s.%N)" -v m="$PLANT_READY_BUDGET_S" 'BEGIN { exit !(b - a > m) }' && return 1
        sleep 0.05
    done
    awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.2f", b - a }'
}

# pair MODE NAME PERIOD_US [target-rt args...]: one two-process run.
pair() {
    local mode=$1 name=$2 period=$3 plant_pid rc ready factor plant_args=()
    shift 3
    # Lockstep: the plant's wall-clock master timeout (1 s) would take a guest stall for a
    # lost master; 10 s still ends a plant whose master died.
    [[ $mode == lockstep ]] && plant_args=(--master-timeout-ms 10000)
    say "$name: plant-emulator + target-rt, $mode, $*"
    dump_start "$name.candump.log"
    # --idle-exit-s: a safety net only (SIGTERM below ends the plant when target-rt has left).
    "$PLANT" --bus "$BUS" --mode "$mode" --period-us "$period" --idle-exit-s 300 "${plant_args[@]}" \
        --truth "$OUT/$name.truth.csv" \
        >"$OUT/$name.plant.out" 2>"$OUT/$name.plant.err" &
    plant_pid=$!
    # The master resets the nodes at its first cycle and then waits BOOT_MS for their boot-ups:
    # its clock must not start before the plant runs. On a loaded host the emulated guest took
    # longer than the old fixed 1 s sleep plus the 3 s boot timeout to start the plant.
    if ready=$(wait_ready "$name" "$plant_pid"); then
        step "$name.plant_ready" 0
    else
        step "$name.plant_ready" 1
        ready=$PLANT_READY_BUDGET_S
    fi
    # The same guest that needed `ready` s to start the plant answers the bring-up that much
    # slower: the bring-up timeouts scale by ready / QUIET_READY_S (at least 1, at most 20).
    factor=$(awk -v r="$ready" -v q="$QUIET_READY_S" 'BEGIN { f = r / q; if (f < 1) f = 1; if (f > 20) f = 20; printf "%.0f", f + 0.499 }')
    printf '%s\t%s\t%s\n' "$name" "$ready" "$factor" >>"$OUT/ready.tsv"
    say "$name: plant ready after $ready s; bring-up timeouts x $factor"
    "$TARGET" --bus "$BUS" --mode "$mode" --period-us "$period" "$@" \
        --boot-timeout-ms $((BOOT_MS * factor)) --sdo-timeout-ms $((SDO_MS * factor)) \
        --enable-timeout-ms $((ENABLE_MS * factor)) --report "$OUT/$name.report.json" \
        --capture "$OUT/$name.capture.csv" >"$OUT/$name.target.out" 2>"$OUT/$name.target.err"
    rc=$?
    step "$name.target" "$rc"
    # target-rt has left: the plant has nothing more to answer. Its idle exit (30 s, for a
    # target-rt slow to send its first frame) would only add wall time; SIGTERM ends it in
    # order (truth flushed, exit 0) after a second of free run.
    sleep 1
    kill -TERM "$plant_pid" 2>/dev/null
    for _ in $(seq 300); do
        kill -0 "$plant_pid" 2>/dev/null || break
        sleep 0.1
    done
    if kill -0 "$plant_pid" 2>/dev/null; then
        say "$name: plant-emulator did not leave on SIGTERM; killing it"
        kill -KILL "$plant_pid"
    fi
    wait "$plant_pid"
    step "$name.plant" $?
    dump_stop
    say "$name: target-rt exit $rc"
    mark "$name"
}

pair lockstep lockstep 1000 --cycles "$LS_CYCLES"
# The emulated CPU (no KVM) misses TPDOs whenever the host is busy (measured 1 % on an idle
# host, 18 % with tests running beside it): this run proves the realtime path on SocketCAN,
# not the host's timing, so target-rt's feedback-loss limit (non-zero exit above it) is 50 %.
# Beside two CPU hogs the guest stalled for 100 ms and more (wake latency p99 124 ms at 10 ms,
# before the autogroup fix; p99 13-20 ms after it): the drives' heartbeat consumer (60 ms)
# fired and sent them to PRE-OPERATIONAL. So the
# supervision deadlines, drives' and target-rt's, are sized for stalls of up to about 1 s
# (the order stays: target-rt's stall budget before the drives' SYNC / RPDO timeouts).
pair realtime realtime "$RT_PERIOD_US" --duration "$RT_SECONDS" --set max_feedback_loss_rate=0.5 \
    --set consumer_time_ms=1000 --set sync_timeout_periods=100 --set rpdo_deadline_periods=100 \
    --set stall_budget_periods=50 --set feedback_loss_cycles=50 --set max_consecutive_overruns=1000

# ---- SDO from python canopen, plant-emulator alone (pre-operational) --------------------
say "sdo: plant-emulator alone, python canopen master reads 0x1000 and 0x6041"
"$PLANT" --write-eds "$OUT/eds" >"$OUT/sdo.eds.out" 2>&1
step sdo.eds $?
dump_start sdo.candump.log
"$PLANT" --bus "$BUS" --mode realtime --rt-priority 0 >"$OUT/sdo.plant.out" 2>"$OUT/sdo.plant.err" &
plant_pid=$!
"$PY" "$HERE/sdo_read.py" --channel "$IF" --eds "$OUT/eds/eulrr-drive.eds" --node 1 \
    --out "$OUT/sdo.json" >"$OUT/sdo.py.out" 2>"$OUT/sdo.py.err"
step sdo.python $?
kill "$plant_pid" 2>/dev/null
wait "$plant_pid"
step sdo.plant $?
dump_stop
mark sdo

# ---- rig-can's SocketCAN tests on a real stack (non-blocking reads, kernel stamps, error frames)
if [[ -n ${RIGCAN_TESTS:-} ]]; then
    say "rig-can: unit tests with RIG_CAN_TEST_IFACE=$IF"
    RIG_CAN_TEST_IFACE=$IF "$RIGCAN_TESTS" socketcan:: --test-threads=1 >"$OUT/rigcan.tests.out" 2>&1
    step rigcan.tests $?
fi

# ---- errors a real CAN stack gives -------------------------------------------------------
# expect_fail NAME CMD...: the command must fail; its exit code and stderr are kept.
expect_fail() {
    local name=$1 rc
    shift
    timeout 60 "$@" >"$OUT/$name.out" 2>"$OUT/$name.err"
    rc=$?
    step "$name" "$rc"
    say "$name: exit $rc: $(head -c 300 "$OUT/$name.err" | tr '\n' ' ')"
}
expect_fail missing.target "$TARGET" --bus socketcan:vcan9 --mode lockstep --cycles 10
expect_fail missing.plant "$PLANT" --bus socketcan:vcan9 --mode lockstep --idle-exit-s 1
ip link set "$IF" down
step link.down $?
expect_fail down.target "$TARGET" --bus "$BUS" --mode lockstep --cycles 10
expect_fail down.plant "$PLANT" --bus "$BUS" --mode lockstep --idle-exit-s 1
ip link set "$IF" up
step link.up $?
mark errors
say "done"
exit 0
