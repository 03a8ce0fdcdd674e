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
    # candump needs a moment to bind; frames sent before that would be missing from the log.
    sleep 0.5
}
dump_stop() {
    sleep 0.3
    kill -INT "$CANDUMP_PID" 2>/dev/null
    wait "$CANDUMP_PID" 2>/dev/null
    cp "$DUMP_TMP/$CANDUMP_LOG" "$OUT/$CANDUMP_LOG"
    CANDUMP_PID=""
}

# pair MODE NAME PERIOD_US [target-rt args...]: one two-process run.
pair() {
    local mode=$1 name=$2 period=$3 plant_pid rc
    shift 3
    say "$name: plant-emulator + target-rt, $mode, $*"
    dump_start "$name.candump.log"
    "$PLANT" --bus "$BUS" --mode "$mode" --period-us "$period" --idle-exit-s 30 --truth "$OUT/$name.truth.csv" \
        >"$OUT/$name.plant.out" 2>"$OUT/$name.plant.err" &
    plant_pid=$!
    # Let the plant open the bus and send its boot-ups before the master resets the nodes.
    sleep 1
    "$TARGET" --bus "$BUS" --mode "$mode" --period-us "$period" "$@" --report "$OUT/$name.report.json" \
        --capture "$OUT/$name.capture.csv" >"$OUT/$name.target.out" 2>"$OUT/$name.target.err"
    rc=$?
    step "$name.target" "$rc"
    # The plant leaves by itself 30 s after the last frame (target-rt took more than 10 s to
    # send its first one on the emulated CPU of a loaded host); give it 45 s of emulated time.
    for _ in $(seq 450); do
        kill -0 "$plant_pid" 2>/dev/null || break
        sleep 0.1
    done
    if kill -0 "$plant_pid" 2>/dev/null; then
        say "$name: plant-emulator did not leave on idle; terminating it"
        kill "$plant_pid"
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
pair realtime realtime "$RT_PERIOD_US" --duration "$RT_SECONDS" --set max_feedback_loss_rate=0.5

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
