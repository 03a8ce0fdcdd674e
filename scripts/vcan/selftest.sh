#!/usr/bin/env bash
# Smoke test of the vcan guest tool: boots one guest and checks, inside it, that
#   1. vcan0 exists, is a CAN link and is up       (ip -details link show vcan0)
#   2. can-utils work: cansend -> candump -L        (grep for the frame)
#   3. python3's socket.AF_CAN raw sockets send and receive a frame
#   4. a venv made on the host runs in the guest (read-only) and has AF_CAN
# Prints PASS/FAIL per check and "N passed, N failed"; exits 0 only when all pass.
#
#   scripts/vcan/selftest.sh [--timeout S]     (default 180)
#
# Needs scripts/vcan/setup.sh to have run. The same file is the guest-side script
# (called with --in-guest), so host and guest halves cannot drift apart.
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

if [[ ${1:-} != --in-guest ]]; then
    timeout=180
    if [[ ${1:-} == --timeout ]]; then
        [[ ${2:-} =~ ^[0-9]+$ ]] || {
            echo "usage: $0 [--timeout S]" >&2
            exit 2
        }
        timeout=$2
    elif [[ $# -gt 0 ]]; then
        echo "usage: $0 [--timeout S]" >&2
        exit 2
    fi
    # The venv for check 4 lives on the host; the guest only reads it.
    work=$(mktemp -d "${TMPDIR:-/tmp}/vcan-selftest.XXXXXX")
    trap 'rm -rf "$work"' EXIT
    /usr/bin/python3 -m venv --without-pip "$work/venv"
    start=$(date +%s.%N)
    rc=0
    "$HERE/run-in-guest.sh" --timeout "$timeout" --env "SELFTEST_VENV=$work/venv" \
        -- bash "$HERE/selftest.sh" --in-guest || rc=$?
    took=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
    if [[ $rc -eq 0 ]]; then
        echo "vcan selftest: OK (${took}s including boot)"
    else
        echo "vcan selftest: FAILED with exit code $rc (${took}s)" >&2
    fi
    exit "$rc"
fi

# ---------------------------------------------------------------- in the guest
passed=0
failed=0
check() { # $1 = name, rest = command; the command's output is shown indented
    local name=$1 out
    shift
    if out=$("$@" 2>&1); then
        passed=$((passed + 1))
        echo "PASS $name"
    else
        failed=$((failed + 1))
        echo "FAIL $name"
    fi
    [[ -z $out ]] || printf '%s\n' "$out" | sed 's/^/    /'
}

link_is_up_vcan() {
    local out
    out=$(ip -details link show vcan0) || return 1
    printf '%s\n' "$out"
    grep -q 'link/can' <<<"$out" && grep -q '[<,]UP[,>]' <<<"$out" && grep -qw vcan <<<"$out"
}

candump_roundtrip() {
    local log pid i ok=1
    log=$(mktemp)
    candump -L vcan0 >"$log" 2>&1 &
    pid=$!
    # candump may not have bound yet when the first frame goes out (the guest is
    # emulated and slow), so resend until it shows up or we give up.
    for ((i = 0; i < 20; i++)); do
        cansend vcan0 123#DEADBEEF || break
        sleep 0.3
        if grep -q ' vcan0 123#DEADBEEF$' "$log"; then
            ok=0
            break
        fi
    done
    kill "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || true
    head -n 3 "$log"
    rm -f "$log"
    return "$ok"
}

# Two raw sockets on vcan0: vcan echoes a frame to every other socket on the link.
AF_CAN_PY='
import socket, struct, sys
fmt = "=IB3x8s"  # struct can_frame: id, len, pad, data
rx = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
tx = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
rx.bind(("vcan0",)); tx.bind(("vcan0",)); rx.settimeout(10)
tx.send(struct.pack(fmt, 0x321, 3, bytes([1, 2, 3]).ljust(8, b"\0")))
can_id, dlc, data = struct.unpack(fmt, rx.recv(16))
print("python %s: got id=0x%x dlc=%d data=%s" % (sys.version.split()[0], can_id, dlc, data[:dlc].hex()))
sys.exit(0 if (can_id, data[:dlc]) == (0x321, bytes([1, 2, 3])) else 1)
'

host_venv() {
    [[ -n ${SELFTEST_VENV:-} ]] || {
        echo "SELFTEST_VENV not passed in"
        return 1
    }
    "$SELFTEST_VENV/bin/python" -c '
import os, socket, sys
assert sys.prefix == os.environ["SELFTEST_VENV"], (sys.prefix, os.environ["SELFTEST_VENV"])
print("venv", sys.prefix, "AF_CAN =", int(socket.AF_CAN))
'
}

check "ip -details link show vcan0" link_is_up_vcan
check "cansend -> candump round trip" candump_roundtrip
check "python3 AF_CAN raw send/recv" python3 -c "$AF_CAN_PY"
check "host venv python in guest" host_venv

echo "$passed passed, $failed failed"
[[ $failed -eq 0 ]]
