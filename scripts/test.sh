#!/usr/bin/env bash
# The project's test command (README): installs what the tests need, then runs every suite.
# Idempotent; caches builds and downloads under ${HIL_CACHE:-/var/cache/hil-rig}.
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
export HIL_CACHE=${HIL_CACHE:-/var/cache/hil-rig}
mkdir -p "$HIL_CACHE"
# The build cache lives under /var/lib: the vcan guest mounts a tmpfs over /var/cache and must
# see the binaries.
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/var/lib/hil-rig/target}
export CARGO_TERM_COLOR=never
export PIP_CACHE_DIR=$HIL_CACHE/pip
BIN=$CARGO_TARGET_DIR/debug
export PLANT_BIN=$BIN/plant-emulator TARGET_BIN=$BIN/target-rt RIGCAN_BIN=$BIN/rigcan

passed=0
failed=0
failures=()
stage() { # name, command...
    local name=$1
    shift
    local t0=$SECONDS
    echo "==> $name"
    if "$@"; then
        passed=$((passed + 1))
        echo "<== $name: ok ($((SECONDS - t0)) s)"
    else
        failed=$((failed + 1))
        failures+=("$name")
        echo "<== $name: FAILED ($((SECONDS - t0)) s)"
    fi
}

need_apt=()
dpkg -s libclang-dev >/dev/null 2>&1 || need_apt+=(libclang-dev)
command -v ip >/dev/null 2>&1 || need_apt+=(iproute2)
command -v unshare >/dev/null 2>&1 || need_apt+=(util-linux)
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "==> apt-get install ${need_apt[*]}"
    if [ "$(id -u)" = 0 ]; then
        apt-get install -y --no-install-recommends "${need_apt[@]}" >/dev/null 2>&1 ||
            { apt-get update >/dev/null 2>&1 && apt-get install -y --no-install-recommends "${need_apt[@]}" >/dev/null; }
    else
        echo "warning: not root; please install ${need_apt[*]}" >&2
    fi
fi

python_env() {
    # Under /var/lib, not /var/cache: the vcan guest must see it (tmpfs over /var/cache).
    local venv=/var/lib/hil-rig/venv
    if [ ! -x "$venv/bin/python" ]; then
        python3 -m venv "$venv" || return 1
    fi
    local stamp=$venv/.requirements.sha
    local want
    want=$(cat tests/python/requirements*.txt 2>/dev/null | sha256sum | cut -d' ' -f1)
    if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
        "$venv/bin/pip" install -q --upgrade pip >/dev/null 2>&1
        for r in tests/python/requirements*.txt; do
            "$venv/bin/pip" install -q -r "$r" || return 1
        done
        echo "$want" >"$stamp"
    fi
    ln -sfn "$venv" "$ROOT/.venv"
}

python_tests() {
    # python-can does not pin multicast to loopback: run the peers in a private namespace.
    unshare -rn sh -c 'ip link set lo up && ip route add 239.0.0.0/8 dev lo && exec .venv/bin/python -m pytest -q -p no:cacheprovider --ignore=tests/python/test_fmu.py tests/python'
}

stage "cargo fmt --check" cargo fmt --all -- --check
# The optional FMU hosting (libclang at build time) of plant-emulator (plant FMU) and target-rt
# (controller FMU) is part of what CI checks.
FEATURES=(--features plant-emulator/fmu,target-rt/fmu)
stage "cargo clippy -D warnings" cargo clippy --workspace --all-targets "${FEATURES[@]}" -q -- -D warnings
stage "cargo clippy -D warnings (default features)" cargo clippy -p plant-emulator -p target-rt --all-targets -q -- -D warnings
stage "cargo build (binaries)" cargo build --workspace --bins "${FEATURES[@]}" -q
stage "cargo test" cargo test --workspace "${FEATURES[@]}" -q
stage "cargo doc" env RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps "${FEATURES[@]}" -q
stage "python venv" python_env
stage "python peer tests (python-can, canopen, cantools)" python_tests
stage "FMU: export, FMPy validate/simulate, hosting (scripts/fmu/test.sh)" bash scripts/fmu/test.sh
# A real single-node Slurm (Debian packages, installed once) runs a sweep as a job array and
# its merged table must equal the local run's (about a minute).
stage "Slurm job array sweep (tests/slurm/run.sh)" bash tests/slurm/run.sh
for extra in tests/vcan/run.sh tests/browser/run.sh; do
    if [ -x "$extra" ] || [ -f "$extra" ]; then
        stage "$extra" bash "$extra"
    fi
done

echo
echo "test suites: $passed passed, $failed failed"
if [ "$failed" -gt 0 ]; then
    printf '  failed: %s\n' "${failures[@]}"
    exit 1
fi
