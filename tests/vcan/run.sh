#!/usr/bin/env bash
# The whole two-process test on a real Linux CAN stack (vcan0 in a QEMU guest), one command:
#
#   bash tests/vcan/run.sh
#
# 1. scripts/vcan/setup.sh (idempotent; caches under ${HIL_CACHE:-/var/cache/hil-rig}),
# 2. builds plant-emulator and target-rt on the host (debug; honours CARGO_TARGET_DIR),
# 3. finds or creates a python with python-can 4.6.1 + canopen 2.4.1 ($VCAN_PYTHON, .venv, or
#    a venv it makes in $CARGO_TARGET_DIR/vcan-test-venv; the guest sees host files read-only,
#    so it must exist before the boot),
# 4. boots ONE guest that runs tests/vcan/guest.sh (lockstep run, realtime run, SDO reads,
#    missing/down interface errors), everything recorded under $OUT,
# 5. checks the reports and the candump logs on the host (tests/vcan/check.py), which prints
#    one PASS/FAIL line per check and ends with "N passed, M failed".
# Exits non-zero on any failure. Needs root (the guest tool does).
#
# Knobs: VCAN_OUT (default $CARGO_TARGET_DIR or target, + /vcan-test), VCAN_PYTHON (a python that
# has python-can and canopen), VCAN_TIMEOUT (guest time-out, s, default 600),
# VCAN_LOCKSTEP_CYCLES (2000), VCAN_REALTIME_S (5), VCAN_REALTIME_PERIOD_US (10000); the
# checker's VCAN_EXPECT_* and VCAN_TRACKING_RMS_MAX (see check.py).
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
case $TARGET_DIR in /*) ;; *) TARGET_DIR=$ROOT/$TARGET_DIR ;; esac
OUT=${VCAN_OUT:-$TARGET_DIR/vcan-test}
PY_CAN=4.6.1
PY_CANOPEN=2.4.1

log() { printf '[vcan-test] %s\n' "$*" >&2; }
now() { date +%s.%N; }
T_ALL=$(now)
T_STEP=$T_ALL
TIMES=()
step_done() { # $1 = step name
    local t line
    t=$(now)
    line=$(awk -v a="$T_STEP" -v b="$t" -v n="$1" 'BEGIN { printf "%-8s %6.1f s", n, b - a }')
    log "step $line"
    TIMES+=("$line")
    T_STEP=$t
}

[[ $(id -u) -eq 0 ]] || {
    log "ERROR: run as root (the QEMU guest tool needs it)"
    exit 2
}
cd "$ROOT"

# ---- 1. the guest tool ---------------------------------------------------------------------
bash "$ROOT/scripts/vcan/setup.sh"
step_done setup

# ---- 2. the binaries, on the host (target/ is read-only in the guest) --------------------------
CARGO_TARGET_DIR=$TARGET_DIR cargo build -p plant-emulator -p target-rt
BIN=$TARGET_DIR/debug
[[ -x $BIN/plant-emulator && -x $BIN/target-rt ]] || {
    log "ERROR: no binaries in $BIN"
    exit 2
}
# rig-can's unit tests, run again in the guest where they reach a real CAN stack.
RIGCAN_TESTS=$(CARGO_TARGET_DIR=$TARGET_DIR cargo test -p rig-can --lib --no-run --message-format=json |
    /usr/bin/python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "rig_can":
        print(m["executable"])')
[[ -x $RIGCAN_TESTS ]] || {
    log "ERROR: no rig-can test binary"
    exit 2
}
step_done build

# ---- 3. python with python-can and canopen ------------------------------------------------------
py_ok() { # $1 = python
    [[ -x $1 ]] && "$1" -c "
import sys, can, canopen
sys.exit(0 if (can.__version__, canopen.__version__) == ('$PY_CAN', '$PY_CANOPEN') else 1)" 2>/dev/null
}
PY=""
# Not under $HIL_CACHE (/var/cache): the guest did not see a venv there (a host venv under
# /tmp or the work tree works).
VENV=$TARGET_DIR/vcan-test-venv
for cand in "${VCAN_PYTHON:-}" "$ROOT/.venv/bin/python" "$VENV/bin/python"; do
    if [[ -n $cand ]] && py_ok "$cand"; then
        PY=$cand
        break
    fi
done
if [[ -z $PY ]]; then
    venv=$VENV
    log "creating $venv with python-can==$PY_CAN canopen==$PY_CANOPEN"
    rm -rf "$venv"
    mkdir -p "$TARGET_DIR"
    /usr/bin/python3 -m venv "$venv"
    "$venv/bin/pip" install -q --disable-pip-version-check "python-can==$PY_CAN" "canopen==$PY_CANOPEN"
    PY=$venv/bin/python
    py_ok "$PY" || {
        log "ERROR: $PY lacks python-can $PY_CAN / canopen $PY_CANOPEN"
        exit 2
    }
fi
log "python: $PY"
step_done python

# ---- 4. one guest boot ---------------------------------------------------------------------
rm -rf "$OUT"
mkdir -p "$OUT"
set +e
# The guest stands in for a Linux host of its own: ahead of best-effort work on this one (run.sh
# runs as root), as tests/src raise_priority does for the two-process tests.
nice -n "${RIG_TEST_NICE:--10}" bash "$ROOT/scripts/vcan/run-in-guest.sh" --timeout "${VCAN_TIMEOUT:-600}" --rwdir "$OUT" \
    --env BIN="$BIN" --env PY="$PY" --env OUT="$OUT" --env RIGCAN_TESTS="$RIGCAN_TESTS" \
    --env VCAN_LOCKSTEP_CYCLES="${VCAN_LOCKSTEP_CYCLES:-2000}" \
    --env VCAN_REALTIME_S="${VCAN_REALTIME_S:-5}" \
    --env VCAN_REALTIME_PERIOD_US="${VCAN_REALTIME_PERIOD_US:-10000}" \
    -- bash "$HERE/guest.sh"
guest_rc=$?
set -e
log "guest exit code $guest_rc"
step_done guest

# ---- 5. the checker --------------------------------------------------------------------------
set +e
/usr/bin/python3 "$HERE/check.py" --out "$OUT" --guest-rc "$guest_rc"
check_rc=$?
set -e
step_done check
T_STEP=$T_ALL
step_done total
printf '%s\n' "${TIMES[@]}" >"$OUT/host-times.txt"
exit "$check_rc"
