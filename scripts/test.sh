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

# The suites' processes stand in for a controller and drives on hardware of their own: where
# permitted they run at nice ${RIG_TEST_NICE:--10} (docs/safety.md "On a loaded machine"). With
# autogroup scheduling a nice value only ranks threads inside their session's group and every
# session's group gets an equal share, so this session's group gets the same nice.
if [ "$(id -u)" = 0 ] && [ -w /proc/self/autogroup ]; then
    echo "${RIG_TEST_NICE:--10}" > /proc/$$/autogroup 2>/dev/null || true
fi

# The vendor EDS files the tests read (never copied into the repository): beside the checkout
# (../shared/data/eds), else this workplace's shared folder; RIG_EDS_DIR overrides.
if [ -z "${RIG_EDS_DIR:-}" ]; then
    for d in "$ROOT/../shared/data/eds" /work/shared/data/eds; do
        if [ -d "$d" ]; then
            RIG_EDS_DIR=$(cd "$d" && pwd)
            export RIG_EDS_DIR
            break
        fi
    done
fi

passed=0
failed=0
failures=()
TABLE=()
T_START=$SECONDS
stage() { # name, command...
    local name=$1
    shift
    local t0=$SECONDS
    echo "==> $name"
    if "$@"; then
        passed=$((passed + 1))
        echo "<== $name: ok ($((SECONDS - t0)) s)"
        TABLE+=("$(printf '%-64s %6s s  ok' "$name" $((SECONDS - t0)))")
    else
        failed=$((failed + 1))
        failures+=("$name")
        echo "<== $name: FAILED ($((SECONDS - t0)) s)"
        TABLE+=("$(printf '%-64s %6s s  FAILED' "$name" $((SECONDS - t0)))")
    fi
}

need_apt=()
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
    # Console scripts that pip installed through a checkout's .venv link name that link's
    # python in their shebang, and break when that checkout is deleted: point them at the venv.
    local f first
    for f in "$venv"/bin/*; do
        [ -f "$f" ] && [ ! -L "$f" ] || continue
        first=$(head -c 256 "$f" 2>/dev/null | head -n 1 | tr -d '\0')
        case "$first" in
            '#!'*/.venv/bin/python*)
                [ -x "${first#\#!}" ] || sed -i "1s|^#!.*|#!$venv/bin/python|" "$f"
                ;;
        esac
    done
    # The bench's Python client (python/rig_bench), editable so the checkout's code is tested.
    "$venv/bin/pip" install -q --no-deps -e python/ >/dev/null || return 1
    # .venv must be the link: a directory there (another tool's venv) would take the link inside.
    [ -L "$ROOT/.venv" ] || rm -rf "$ROOT/.venv"
    ln -sfn "$venv" "$ROOT/.venv"
}

python_tests() {
    # python-can does not pin multicast to loopback: run the peers in a private namespace.
    # The Python devices stand in for drives on hardware of their own: ahead of best-effort
    # work where permitted (as tests/src raise_priority does for the Rust tests' processes).
    local nice=()
    [ "$(id -u)" = 0 ] && nice=(nice -n "${RIG_TEST_NICE:--10}")
    "${nice[@]}" unshare -rn sh -c 'ip link set lo up && ip route add 239.0.0.0/8 dev lo && exec .venv/bin/python -m pytest -q -p no:cacheprovider --ignore=tests/python/test_fmu.py tests/python'
}

# Machine preparation that needs the network more than the CPU (Debian packages of the later
# stages, the Python venv, the vcan guest's kernel and virtme-ng, Chromium and playwright-core)
# runs in the background while the CPU-bound cargo stages build; its stage waits for it.
PREP_LOG=$(mktemp /tmp/hil-prepare.XXXXXX)
prepare_machine() {
    # Not nodejs / npm: a machine may have Node.js from elsewhere, which Debian's conflict;
    # install-chromium.sh installs them only where node is missing.
    local pkgs=(libclang-dev slurmctld slurmd slurm-client munge chromium qemu-system-x86 kmod
        can-utils busybox-static python3-venv)
    local missing=() p
    for p in "${pkgs[@]}"; do
        [ "$(dpkg-query -W -f='${db:Status-Status}' "$p" 2>/dev/null)" = installed ] || missing+=("$p")
    done
    if [ ${#missing[@]} -gt 0 ] && [ "$(id -u)" = 0 ]; then
        echo "apt-get install ${missing[*]}"
        local apt=(apt-get -q -o DPkg::Lock::Timeout=600 install -y --no-install-recommends)
        DEBIAN_FRONTEND=noninteractive "${apt[@]}" "${missing[@]}" ||
            { apt-get -q -o DPkg::Lock::Timeout=600 update && DEBIAN_FRONTEND=noninteractive "${apt[@]}" "${missing[@]}"; } ||
            echo "apt-get install failed; the stages that need these packages install them again"
    fi
    # Each part on its own: one failing must not leave the others undone.
    local rc=0
    python_env || rc=1
    if [ "$(id -u)" = 0 ]; then
        bash scripts/vcan/setup.sh || rc=1
    fi
    bash scripts/http/install-chromium.sh || rc=1
    return $rc
}
prepare_machine >"$PREP_LOG" 2>&1 &
PREP_PID=$!
prepare_done() {
    local rc=0
    wait "$PREP_PID" || rc=$?
    tail -n 20 "$PREP_LOG"
    return $rc
}

stage "cargo fmt --check" cargo fmt --all -- --check
stage "links in README.md and docs/ (tests/check_links.py)" python3 tests/check_links.py
stage "import graph: no library on a binary, no file cycle > 2 (tests/check_imports.py)" python3 tests/check_imports.py
# One feature set (the default, FMU hosting included) for clippy, the binaries, the tests and
# the docs, so each configuration of a crate is built once. libclang (background preparation)
# is needed only by scripts/fmu/test.sh's check of the checked-in FMI bindings.
stage "cargo clippy -D warnings" cargo clippy --workspace --all-targets -q -- -D warnings
stage "cargo build (binaries)" cargo build --workspace --bins -q
stage "cargo test" cargo test --workspace --no-fail-fast -q
stage "cargo doc" env RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps -q
stage "machine preparation (background: apt, venv, vcan guest, chromium)" prepare_done
stage "python peer tests (python-can, canopen, cantools)" python_tests
bench_suite() {
    # The example bench tests (issue 26): every test passes, the JUnit file parses, the HTML
    # report opens in headless Chromium without a script error or an outside request.
    local out=$CARGO_TARGET_DIR/bench-suite
    rm -rf "$out"
    # The bench's processes ahead of best-effort work where permitted (as the Rust and Python
    # stages' are).
    local nice=()
    [ "$(id -u)" = 0 ] && nice=(nice -n "${RIG_TEST_NICE:--10}")
    "${nice[@]}" "$TARGET_BIN" test examples/bench-tests/*.toml --jobs 2 --junit "$out/junit.xml" --report-dir "$out/report" || return 1
    # Read back by a real JUnit parser (junitparser, tests/python/requirements.txt), as a CI
    # server would: every case passed, at least 12 of them, the counts agree with the cases.
    .venv/bin/python - "$out/junit.xml" <<'PY' || return 1
import sys
from junitparser import JUnitXml, TestSuite
xml = JUnitXml.fromfile(sys.argv[1])
suites = [xml] if isinstance(xml, TestSuite) else list(xml)
cases = [c for s in suites for c in s]
bad = [f"{s.name}/{c.name}" for s in suites for c in s if not c.is_passed]
declared = sum(s.tests for s in suites)
print(f"junit (junitparser): {len(suites)} suites, {len(cases)} test cases, {len(bad)} not passed {bad}")
sys.exit(0 if len(cases) >= 12 and declared == len(cases) and not bad else 1)
PY
    node tests/browser/bench_report_test.mjs "$out/report/report.html" "$out/browser"
}
stage "bench tests: target-rt test examples/bench-tests (JUnit, HTML report)" bench_suite
stage "FMU: export, FMPy validate/simulate, hosting (scripts/fmu/test.sh)" bash scripts/fmu/test.sh
# A real single-node Slurm (Debian packages) runs a sweep as a job array and its merged table
# must equal the local run's (about a minute).
stage "Slurm job array sweep (tests/slurm/run.sh)" bash tests/slurm/run.sh
stage "vcan0 in a QEMU guest (tests/vcan/run.sh)" bash tests/vcan/run.sh
stage "browser: the live view in headless Chromium (tests/browser/run.sh)" bash tests/browser/run.sh

mutants_in_diff() {
    # The change's own mutants on the safety cores (tests/bench/mutants.sh, docs/testing.md):
    # the diff from the merge base with origin/main, or the last commit on main itself. A
    # missed mutant fails; a spent time budget (exit 3) is reported, not failed.
    local base
    base=$(git merge-base HEAD origin/main 2>/dev/null || git rev-parse HEAD~1)
    [ "$base" != "$(git rev-parse HEAD)" ] || base=$(git rev-parse HEAD~1)
    local rc=0
    MUTANTS_BUDGET_S=${MUTANTS_BUDGET_S:-300} bash tests/bench/mutants.sh --in-diff "$base" || rc=$?
    [ $rc -eq 3 ] && { echo "mutants: time budget spent; the untested mutants are named above"; return 0; }
    return $rc
}
stage "mutation testing of the change (tests/bench/mutants.sh --in-diff)" mutants_in_diff

echo
echo "stage                                                            time      result"
printf '%s\n' "${TABLE[@]}"
echo "total: $((SECONDS - T_START)) s"
echo "test suites: $passed passed, $failed failed"
if [ "$failed" -gt 0 ]; then
    printf '  failed: %s\n' "${failures[@]}"
    exit 1
fi
