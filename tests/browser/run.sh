#!/usr/bin/env bash
# Browser test of the live view at `/` of a real target-rt and a real plant-emulator (each
# the other's --http-peer), in headless Chromium through playwright-core. Installs what it
# needs (scripts/http/install-chromium.sh), builds the binaries unless PLANT_BIN/TARGET_BIN
# are set, runs both processes in lockstep on a private UDP port with HTTP on loopback, and
# prints "N passed, M failed". Exits non-zero on any failure. Screenshots go to
# $BROWSER_ARTIFACTS (default target/browser-artifacts); with RIG_UPDATE_DOCS_IMG=1 also to
# docs/img (the pictures in docs/http-api.md).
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
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
t_port=$(free_port)
p_port=$(free_port)
work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
    wait 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT

# Lockstep: immune to a loaded machine (realtime without RT priority can lose feedback there);
# it runs faster than real time, so the bound is generous. The linger keeps both pages up
# after the drive fault the test injects ends the run. The heartbeat consumer time is long:
# chromium and the builds beside it can starve the processes for a second (wall time).
"$PLANT_BIN" --bus "$bus" --mode lockstep --http "127.0.0.1:$p_port" \
    --load-x paper --load-y force:sine:5:0.2 \
    --http-peer "http://127.0.0.1:$t_port" --http-linger-s 20 --idle-exit-s 5 >"$work/plant.log" 2>&1 &
pids+=($!)
"$TARGET_BIN" --bus "$bus" --mode lockstep --rt-priority 0 --cycles 50000000 \
    --http "127.0.0.1:$t_port" --http-peer "http://127.0.0.1:$p_port" --http-linger-s 20 \
    --set consumer_time_ms=30000 \
    >"$work/target.log" 2>&1 &
pids+=($!)

# Wait for the run phase (boot and enable take about a second).
ok=0
for _ in $(seq 1 100); do
    if curl -fsS "http://127.0.0.1:$t_port/status" 2>/dev/null | grep -q '"phase":"run"'; then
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

artifacts="${BROWSER_ARTIFACTS:-$root/target/browser-artifacts}"
mkdir -p "$artifacts"
docs_img=""
[ "${RIG_UPDATE_DOCS_IMG:-0}" = 1 ] && docs_img="$root/docs/img"
(cd "$here" && node page_test.mjs "http://127.0.0.1:$t_port/" "http://127.0.0.1:$p_port/" "$artifacts" "$docs_img")
rc=$?
[ $rc -eq 0 ] || { echo "--- target-rt log"; cat "$work/target.log"; echo "--- plant log"; cat "$work/plant.log"; }
echo "screenshots: $artifacts"
exit $rc
