#!/usr/bin/env bash
# The realtime suites beside two CPU hogs (issue 24 item 9; docs/safety.md "On a loaded
# machine"): two `yes > /dev/null` at normal priority, as the developers' guide asks realtime
# tests to withstand, then every two-process test file that runs a realtime case and the
# Python realtime peers. Prints one line per suite (passed / failed, seconds) and a total.
#
#   bash tests/bench/loaded.sh [ROUNDS]     (default 1; needs the debug binaries built)
#
# The tests run their processes at nice -10 where permitted (tests/src raise_priority; the
# Python stage likewise), as a deployment gives the controller and the drives priority over
# best-effort work; RIG_TEST_NICE=0 runs them at the hogs' priority for comparison.
#
# Exit 1 if any suite failed in any round.
set -uo pipefail
cd "$(dirname "$0")/../.."
ROUNDS=${1:-1}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/var/lib/hil-rig/target}
BIN=$CARGO_TARGET_DIR/debug
export PLANT_BIN=${PLANT_BIN:-$BIN/plant-emulator} TARGET_BIN=${TARGET_BIN:-$BIN/target-rt}
SUITES=(drive_failsafe target_failsafe plant_stall safe_starts fault_matrix intruders
    two_process http_isolation)

hogs=()
for _ in 1 2; do
    yes >/dev/null &
    hogs+=($!)
done
trap 'kill "${hogs[@]}" 2>/dev/null' EXIT
echo "loaded.sh: two CPU hogs (pids ${hogs[*]}), load average $(cut -d' ' -f1-3 /proc/loadavg)"

failed=0
results=()
for round in $(seq 1 "$ROUNDS"); do
    for s in "${SUITES[@]}"; do
        t0=$SECONDS
        if cargo test -q -p rig-tests --test "$s" >"/tmp/loaded-$s.log" 2>&1; then
            r=passed
        else
            r=FAILED
            failed=$((failed + 1))
            tail -n 30 "/tmp/loaded-$s.log"
        fi
        results+=("$(printf 'round %d  %-18s %-7s %4d s' "$round" "$s" "$r" $((SECONDS - t0)))")
        echo "${results[-1]}"
    done
    t0=$SECONDS
    nice=()
    [ "$(id -u)" = 0 ] && nice=(nice -n "${RIG_TEST_NICE:--10}")
    if "${nice[@]}" unshare -rn sh -c 'ip link set lo up && ip route add 239.0.0.0/8 dev lo && exec .venv/bin/python -m pytest -q -p no:cacheprovider tests/python/test_vendor_drive.py tests/python/test_third_party_master.py' >/tmp/loaded-python.log 2>&1; then
        r=passed
    else
        r=FAILED
        failed=$((failed + 1))
        tail -n 30 /tmp/loaded-python.log
    fi
    results+=("$(printf 'round %d  %-18s %-7s %4d s' "$round" "python realtime" "$r" $((SECONDS - t0)))")
    echo "${results[-1]}"
done
echo
printf '%s\n' "${results[@]}"
echo "loaded.sh: $failed failed, load average at the end $(cut -d' ' -f1-3 /proc/loadavg)"
[ "$failed" -eq 0 ]
