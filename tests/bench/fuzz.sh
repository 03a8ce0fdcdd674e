#!/usr/bin/env bash
# Coverage-guided fuzzing of every input from outside (cargo-fuzz / libFuzzer, nightly).
#
# Usage: bash tests/bench/fuzz.sh [SECONDS] [TARGET...]
#   SECONDS  time per target (default 60); env RUNS caps the executions per target as well
#            (e.g. RUNS=10000000 stops a fast target at 10^7).
#   TARGET   default: every target in fuzz/fuzz_targets/.
# Env: HIL_CACHE (default /var/cache/hil-rig; cargo-fuzz is installed under it if missing),
#      FUZZ_WORK (default fuzz/corpus-run: the growing working corpora, not committed),
#      FUZZ_LOGS (default /tmp/fuzz-logs),
#      NO_CMP_TARGETS (default "master emulator"): targets built without libFuzzer's
#      trace-compares instrumentation (cargo fuzz --no-trace-compares, in fuzz/target-nocmp):
#      the stateful targets spend most of their time in the emulator's per-cycle code, where
#      the compare callbacks take half of it (docs/fuzzing.md); "" builds every target with it.
#
# One target at a time, under nice -n 19. Each starts from its committed seeds
# (fuzz/corpus/<t>) and regression inputs (fuzz/regressions/<t>); a crash stops that target,
# its input is in fuzz/artifacts/<t>/. Prints one row per target: executions, time, rate,
# coverage (libFuzzer's cov = edges, ft = features), corpus size and crashes. Not part of
# scripts/test.sh: the test command only replays the committed inputs (rig-fuzz-checks).
set -euo pipefail
cd "$(dirname "$0")/../.."
SECS=${1:-60}
shift || true
CACHE=${HIL_CACHE:-/var/cache/hil-rig}
WORK=${FUZZ_WORK:-fuzz/corpus-run}
LOGS=${FUZZ_LOGS:-/tmp/fuzz-logs}
mkdir -p "$LOGS" "$WORK"

if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "fuzz.sh: needs a nightly toolchain (rustup toolchain install nightly)" >&2
    exit 2
fi
FUZZ_ROOT="$CACHE/cargo-fuzz"
if [ ! -x "$FUZZ_ROOT/bin/cargo-fuzz" ]; then
    echo "installing cargo-fuzz into $FUZZ_ROOT" >&2
    nice -n 19 cargo install cargo-fuzz --locked --root "$FUZZ_ROOT" >&2
fi
export PATH="$FUZZ_ROOT/bin:$PATH"

if [ $# -gt 0 ]; then
    TARGETS=("$@")
else
    TARGETS=()
    for f in fuzz/fuzz_targets/*.rs; do TARGETS+=("$(basename "$f" .rs)"); done
fi

# No sanitizer (safe Rust; libFuzzer's coverage guidance stays), debug assertions on so that
# integer overflow panics, release optimisation.
BUILD=(-s none -a)
NO_CMP=(--no-trace-compares --target-dir target-nocmp)
NO_CMP_TARGETS=${NO_CMP_TARGETS-master emulator}
flags_for() {
    local t=$1
    if [[ " $NO_CMP_TARGETS " == *" $t "* ]]; then
        echo "${BUILD[*]} ${NO_CMP[*]}"
    else
        echo "${BUILD[*]}"
    fi
}
: >"$LOGS/build.log"
# Only the targets asked for (cargo fuzz build without a name builds every target).
for t in "${TARGETS[@]}"; do
    echo "building $t ($(flags_for "$t"))" >&2
    # shellcheck disable=SC2046
    (cd fuzz && nice -n 19 cargo +nightly fuzz build $(flags_for "$t") "$t" >>"$LOGS/build.log" 2>&1) || {
        tail -30 "$LOGS/build.log" >&2
        exit 1
    }
done

EXTRA=()
[ -n "${RUNS:-}" ] && EXTRA+=("-runs=$RUNS")
rows=()
for t in "${TARGETS[@]}"; do
    mkdir -p "$WORK/$t"
    seeds=("corpus/$t")
    [ -d "fuzz/regressions/$t" ] && seeds+=("regressions/$t")
    log="$LOGS/$t.log"
    echo "fuzzing $t for ${SECS}s ${RUNS:+(at most $RUNS runs)}" >&2
    start=$(date +%s.%N)
    set +e
    # shellcheck disable=SC2046
    (cd fuzz && nice -n 19 cargo +nightly fuzz run $(flags_for "$t") "$t" "../$WORK/$t" "${seeds[@]}" -- \
        -max_total_time="$SECS" -print_final_stats=1 -max_len=4096 -timeout=10 \
        -rss_limit_mb=1024 "${EXTRA[@]}" >"$log" 2>&1)
    rc=$?
    set -e
    end=$(date +%s.%N)
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
    last=$(grep -E '^#[0-9]+' "$log" | tail -1)
    cov=$(sed -n 's/.* cov: \([0-9]*\).*/\1/p' <<<"$last")
    ft=$(sed -n 's/.* ft: \([0-9]*\).*/\1/p' <<<"$last")
    corp=$(sed -n 's/.* corp: \([0-9]*\).*/\1/p' <<<"$last")
    crashes=$(ls "fuzz/artifacts/$t" 2>/dev/null | grep -cE '^(crash|oom|timeout|leak)-' || true)
    # libFuzzer's own time and rate (the build before the run is not counted).
    secs=$(sed -n 's/^Done [0-9]* runs in \([0-9]*\) second.*/\1/p' "$log" | tail -1)
    [ -z "$secs" ] && secs=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.0f", b - a }')
    rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
    status=ok
    [ "$rc" -ne 0 ] && status="FAILED rc=$rc (see $log)"
    rows+=("$(printf '%-15s %12s %6s %9s %6s %7s %6s %7s  %s' "$t" "${execs:-?}" "$secs" "$rate" \
        "${cov:-?}" "${ft:-?}" "${corp:-?}" "$crashes" "$status")")
done
printf '\n%-15s %12s %6s %9s %6s %7s %6s %7s  %s\n' target executions s exec/s cov ft corpus crashes status
printf '%s\n' "${rows[@]}"
