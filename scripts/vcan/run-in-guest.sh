#!/usr/bin/env bash
# Run a command as root inside a throw-away QEMU guest that has SocketCAN and vcan0.
#
#   scripts/vcan/run-in-guest.sh [options] -- <command...>
#
# The guest (virtme-ng, software emulation) sees the host's file system read-only
# at the same paths (/etc, /usr, /var, /home, /tmp get a throw-away overlay), so
# host binaries and host venvs run unchanged. The command starts in the host's
# current directory. Its stdout/stderr are streamed to the host's stdout/stderr
# and its exit code becomes this script's exit code.
#
# Options:
#   --timeout S     kill the guest after S seconds (default $HIL_VCAN_TIMEOUT or 300)
#   --rwdir DIR     make host DIR writable in the guest (repeatable)
#   --vcan1         also create and up vcan1
#   --env NAME[=V]  pass a variable into the guest (repeatable; PATH, VIRTUAL_ENV,
#                   PYTHONPATH, RUST_LOG, RUST_BACKTRACE, CI, LANG are passed anyway)
#   --cpus N, --memory M   guest size (vng defaults: host cores, 1G)
#   -v, --verbose   also stream the guest console (kernel log) to stderr
#   -h, --help
#
# Exit codes: the command's own; 124 on time-out; 125 when the guest tool itself
# failed (setup missing, vcan setup failed, guest died without a result).
#
# Why the detours: vng's own exit code is 255 even on success, and the command's
# console output is interleaved with kernel messages. So the command writes its
# stdout, stderr and exit code into a private rwdir that the host tails.
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
CACHE="${HIL_CACHE:-/var/cache/hil-rig}/vcan"
TIMEOUT="${HIL_VCAN_TIMEOUT:-300}"
RWDIRS=()
VCAN1=0
VERBOSE=0
ENV_NAMES=(PATH VIRTUAL_ENV PYTHONPATH RUST_LOG RUST_BACKTRACE CI LANG)
ENV_SET=()
VNG_EXTRA=()
EX_TIMEOUT=124
EX_TOOL=125

log() { printf '[vcan-guest] %s\n' "$*" >&2; }
fail() {
    log "ERROR: $*"
    exit "$EX_TOOL"
}
usage() {
    sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"
}

while [[ $# -gt 0 ]]; do
    case $1 in
    --timeout)
        [[ ${2:-} =~ ^[0-9]+$ && $2 -gt 0 ]] || fail "--timeout wants a positive number of seconds"
        TIMEOUT=$2
        shift 2
        ;;
    --rwdir)
        [[ -d ${2:-} ]] || fail "--rwdir: '${2:-}' is not a directory"
        # vng would read "a=b" as guestpath=hostpath.
        [[ $2 != *=* ]] || fail "--rwdir: no '=' in the path, please"
        RWDIRS+=("$(cd "$2" && pwd)")
        shift 2
        ;;
    --vcan1)
        VCAN1=1
        shift
        ;;
    --env)
        [[ ${2:-} =~ ^[A-Za-z_][A-Za-z0-9_]*(=.*)?$ ]] || fail "--env wants NAME or NAME=VALUE"
        if [[ $2 == *=* ]]; then ENV_SET+=("$2"); else ENV_NAMES+=("$2"); fi
        shift 2
        ;;
    --cpus | --memory)
        [[ -n ${2:-} ]] || fail "$1 wants a value"
        VNG_EXTRA+=("$1" "$2")
        shift 2
        ;;
    -v | --verbose)
        VERBOSE=1
        shift
        ;;
    -h | --help)
        usage
        exit 0
        ;;
    --)
        shift
        break
        ;;
    *) fail "unknown option '$1' (the command goes after --; see --help)" ;;
    esac
done
[[ $TIMEOUT =~ ^[0-9]+$ && $TIMEOUT -gt 0 ]] || fail "time-out '$TIMEOUT' is not a positive number of seconds"
[[ $# -gt 0 ]] || fail "no command given (usage: run-in-guest.sh [options] -- <command...>)"
[[ $(id -u) -eq 0 ]] || fail "run as root (the guest needs /lib/modules and qemu)"

[[ -f "$CACHE/env" ]] || fail "not set up: run scripts/vcan/setup.sh first ($HERE/setup.sh)"
# shellcheck source=/dev/null
. "$CACHE/env"
[[ -x ${VNG:-} && -f ${VMLINUZ:-} && -f "/lib/modules/${KVER:-}/modules.dep" ]] ||
    fail "setup in $CACHE is incomplete: run $HERE/setup.sh again"
# vng starts virtme-run through PATH.
PATH="$(dirname "$VNG"):$PATH"
export PATH

# ---- private transport dir, shared read-write with the guest ------------------
T=$(mktemp -d "${TMPDIR:-/tmp}/vcan-guest.XXXXXX")
GUEST_PID=""
TAIL_PIDS=()
# Kill the guest's whole process group (vng, virtme-run, qemu) and wait until
# none of it is left, so no guest outlives this script.
kill_guest() {
    local pg=$1 i
    kill -TERM -- "-$pg" 2>/dev/null || return 0
    for ((i = 0; i < 25; i++)); do
        kill -0 -- "-$pg" 2>/dev/null || return 0
        sleep 0.2
    done
    kill -KILL -- "-$pg" 2>/dev/null || true
    for ((i = 0; i < 25; i++)); do
        kill -0 -- "-$pg" 2>/dev/null || return 0
        sleep 0.2
    done
    log "WARNING: process group $pg is still alive"
}
# shellcheck disable=SC2317 # called by the EXIT trap
cleanup() {
    if [[ -n $GUEST_PID ]]; then kill_guest "$GUEST_PID"; fi
    for p in "${TAIL_PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
    rm -rf "$T"
}
trap cleanup EXIT
trap 'log "interrupted"; exit 130' INT TERM

: >"$T/stdout"
: >"$T/stderr"
: >"$T/console"

# Environment for the guest, quoted by bash itself so any value survives.
{
    for n in "${ENV_NAMES[@]}"; do
        if [[ -v $n ]]; then printf 'export %s=%q\n' "$n" "${!n}"; fi
    done
    for kv in "${ENV_SET[@]}"; do
        printf 'export %s=%q\n' "${kv%%=*}" "${kv#*=}"
    done
    # The host's PATH (if passed) replaced the guest's: make sure the system
    # dirs are still on it.
    # shellcheck disable=SC2016 # $PATH is expanded in the guest
    printf 'export PATH="$PATH:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"\n'
    # The root file system is read-only: no point trying to write .pyc files.
    printf 'export PYTHONDONTWRITEBYTECODE=1\n'
} >"$T/env.sh"

cmd=("$@")
{
    printf '#!/bin/bash\n'
    printf 'T=%q\nHOST_CWD=%q\nVCAN1=%d\nTIMEOUT=%d\n' "$T" "$PWD" "$VCAN1" "$TIMEOUT"
    declare -p cmd
    cat <<'GUEST'
finish() { # $1 = exit code; written atomically so the host never reads half of it
    echo "$1" >"$T/rc.tmp" && mv "$T/rc.tmp" "$T/rc"
    sync
    echo "VCAN-GUEST-RC=$1"
    exit "$1"
}
# Keep late kernel messages off the console we may show.
dmesg -n 1 2>/dev/null
{
    modprobe vcan &&
        ip link add dev vcan0 type vcan && ip link set up vcan0 &&
        if [[ $VCAN1 -eq 1 ]]; then ip link add dev vcan1 type vcan && ip link set up vcan1; fi
} >"$T/setup.log" 2>&1 || {
    echo "vcan setup failed" >>"$T/setup.log"
    echo 125 >"$T/setup-failed"
    finish 125
}
. "$T/env.sh"
cd "$HOST_CWD" || finish 125
# The host enforces the time-out; this one only matters if the host script was
# killed outright, so that an orphaned guest still ends.
timeout --kill-after=5 "$TIMEOUT" "${cmd[@]}" </dev/null >>"$T/stdout" 2>>"$T/stderr"
finish $?
GUEST
} >"$T/guest.sh"
chmod +x "$T/guest.sh"

vng_args=(-v --run "$VMLINUZ" --disable-kvm --force-9p --rwdir="$T")
for d in "${RWDIRS[@]}"; do vng_args+=(--rwdir="$d"); done
vng_args+=("${VNG_EXTRA[@]}" --exec "/bin/bash $(printf %q "$T/guest.sh")")

start=$(date +%s)
# Own session => own process group, so a time-out can kill vng, virtme-run and
# qemu together (a background job of a script is no group leader, so setsid
# does not fork and $! is the group id).
setsid "$VNG" "${vng_args[@]}" </dev/null >>"$T/console" 2>&1 &
GUEST_PID=$!
# setsid gives the guest a session of its own, and with autogroup scheduling
# (/proc/sys/kernel/sched_autogroup_enabled = 1) each session's processes share one group that
# competes with every other session's at the group's nice (0), whatever their own nice: the
# caller's `nice -n -10` was lost, and beside two CPU hogs the emulated guest got a fraction
# of a core. So the guest's group gets this script's nice (once setsid has made the session,
# or this would renice the caller's group).
if [[ -w /proc/$GUEST_PID/autogroup ]]; then
    for ((i = 0; i < 100; i++)); do
        if [[ $(ps -o sid= -p "$GUEST_PID" 2>/dev/null | tr -d ' ') == "$GUEST_PID" ]]; then
            echo "$(nice)" >"/proc/$GUEST_PID/autogroup" 2>/dev/null ||
                log "WARNING: could not set the guest's autogroup nice"
            break
        fi
        sleep 0.01
    done
fi

# GNU tail --pid reads what is left after the guest has gone, then exits.
tail -s 0.2 -c +1 -f --pid="$GUEST_PID" "$T/stdout" &
TAIL_PIDS+=($!)
tail -s 0.2 -c +1 -f --pid="$GUEST_PID" "$T/stderr" >&2 &
TAIL_PIDS+=($!)
if [[ $VERBOSE -eq 1 ]]; then
    tail -s 0.2 -c +1 -f --pid="$GUEST_PID" "$T/console" >&2 &
    TAIL_PIDS+=($!)
fi

timed_out=0
while kill -0 "$GUEST_PID" 2>/dev/null; do
    if (($(date +%s) - start >= TIMEOUT)); then
        timed_out=1
        log "time-out after ${TIMEOUT}s: killing the guest"
        kill_guest "$GUEST_PID"
        break
    fi
    sleep 0.2
done
wait "$GUEST_PID" 2>/dev/null || true
# Anything of the group that outlived vng itself (qemu) goes too.
kill_guest "$GUEST_PID"
GUEST_PID=""
for p in "${TAIL_PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
TAIL_PIDS=()

show_console_tail() {
    [[ $VERBOSE -eq 1 ]] && return 0
    log "last lines of the guest console:"
    tail -n 25 "$T/console" | sed 's/^/[vcan-guest]   /' >&2
}

if [[ $timed_out -eq 1 ]]; then
    show_console_tail
    exit "$EX_TIMEOUT"
fi
if [[ -f "$T/setup-failed" ]]; then
    log "creating vcan0 in the guest failed:"
    sed 's/^/[vcan-guest]   /' "$T/setup.log" >&2
    exit "$EX_TOOL"
fi
rc=""
[[ -f "$T/rc" ]] && rc=$(<"$T/rc")
if [[ ! $rc =~ ^[0-9]+$ ]]; then
    # Fallback: the marker line on the console (the rc file can be lost if the
    # guest dies between writing and syncing it).
    rc=$(sed -n 's/^.*VCAN-GUEST-RC=\([0-9][0-9]*\).*$/\1/p' "$T/console" | tail -n 1)
fi
if [[ ! $rc =~ ^[0-9]+$ ]]; then
    log "the guest ended without reporting the command's exit code"
    show_console_tail
    exit "$EX_TOOL"
fi
exit "$rc"
