#!/usr/bin/env bash
# Browser test of the web page at `/` on a real target-rt (with a real plant-emulator), in
# headless Chromium through playwright-core. Installs what it needs (scripts/http/
# install-chromium.sh), builds the binaries unless PLANT_BIN/TARGET_BIN are set, runs both
# processes in lockstep on a private UDP port with HTTP on loopback, and prints
# "N passed, M failed". Exits non-zero on any failure.
set -uo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"

bash "$root/scripts/http/install-chromium.sh" >/dev/null || { echo "0 passed, 1 failed"; exit 1; }

if [ -z "${PLANT_BIN:-}" ] || [ -z "${TARGET_BIN:-}" ]; then
    (cd "$root" && cargo build -q -p plant-emulator -p target-rt) || { echo "0 passed, 1 failed"; exit 1; }
    dir="${CARGO_TARGET_DIR:-$root/target}/debug"
    PLANT_BIN="$dir/plant-emulator"
    TARGET_BIN="$dir/target-rt"
fi

port=$((45500 + RANDOM % 400))
bus="udp://239.74.163.2:$port"
http_port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
    wait 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT

# Lockstep: immune to a loaded machine (realtime without RT priority can lose feedback there);
# it runs faster than real time, so the bound is generous.
"$PLANT_BIN" --bus "$bus" --mode lockstep --http off --idle-exit-s 5 >"$work/plant.log" 2>&1 &
pids+=($!)
"$TARGET_BIN" --bus "$bus" --mode lockstep --rt-priority 0 --cycles 5000000 \
    --http "127.0.0.1:$http_port" >"$work/target.log" 2>&1 &
pids+=($!)

# Wait for the run phase (boot and enable take about a second).
ok=0
for _ in $(seq 1 100); do
    if curl -fsS "http://127.0.0.1:$http_port/status" 2>/dev/null | grep -q '"phase":"run"'; then
        ok=1
        break
    fi
    sleep 0.1
done
if [ $ok -ne 1 ]; then
    echo "target-rt did not reach the run phase:"
    cat "$work/target.log" "$work/plant.log"
    echo "0 passed, 1 failed"
    exit 1
fi

(cd "$here" && node page_test.mjs "http://127.0.0.1:$http_port/")
rc=$?
[ $rc -eq 0 ] || { echo "--- target-rt log"; cat "$work/target.log"; }
exit $rc
