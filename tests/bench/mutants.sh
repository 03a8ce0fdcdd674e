#!/usr/bin/env bash
# Mutation testing of the safety cores (issue 33; docs/testing.md "Mutation testing").
#
#   tests/bench/mutants.sh [CORE...]        every mutant of the named cores (default: all)
#   tests/bench/mutants.sh --in-diff BASE   only mutants on lines changed since the merge base
#                                           of BASE and HEAD, within MUTANTS_BUDGET_S (300)
#   tests/bench/mutants.sh --list           the cores, their files and test packages
#
# Each core is one cargo-mutants run (--jobs 1, nice 19: the machine is shared) over its
# files, tested by its own crate's tests plus the dependants' tests that catch what the crate's
# own do not (listed per core). Results: $OUT/<core>/mutants.out/ (outcomes.json, missed.txt,
# timeout.txt) and one summary line per core. Exit 1 if any mutant is missed or timed out, 3
# if the in-diff budget ran out before every mutant was tested (the rest are named).
# Equivalent mutants are excluded in .cargo/mutants.toml, each with its reason.
# Env: HIL_CACHE (/var/cache/hil-rig: cargo-mutants is installed under tools/ once),
#   CARGO_TARGET_DIR (shared by every mutant build), OUT (target dir/mutants),
#   MUTANTS_BUDGET_S (in-diff only; 0 = unbounded), MUTANTS_IN_PLACE (in-diff: 1, mutate
#   the work tree itself; empty = in a scratch copy), MUTANTS_JOBS (1), MUTANTS_ARGS (more
#   cargo-mutants arguments, e.g. "-F REGEX" to re-test the mutants a run missed),
#   MUTANTS_NICE (19; 10 = the share other builds on the machine take), MUTANTS_OWN_TESTS
#   (1: each core's own crate tests only, no dependants' tests; a fast first pass).
# The in-diff stage runs each core's own crate tests only (the two-process tests take minutes
# a mutant); the full runs add the dependants' tests listed per core.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
cd "$root"

version=27.1.0
tools="${HIL_CACHE:-/var/cache/hil-rig}/tools"
mutants="$tools/bin/cargo-mutants"
if ! "$mutants" mutants --version 2>/dev/null | grep -q " $version"; then
    echo "mutants: installing cargo-mutants $version under $tools" >&2
    nice -n 10 cargo install --locked cargo-mutants --version "$version" --root "$tools" >&2
fi
# The vendor EDS files some tests read sit beside the checkout (as in scripts/test.sh): name
# them absolutely, since cargo-mutants' scratch copy is elsewhere (the relative default
# then points nowhere and the baseline fails).
if [[ -z ${RIG_EDS_DIR:-} ]]; then
    for d in "$root/../shared/data/eds" /work/shared/data/eds; do
        if [[ -d $d ]]; then
            RIG_EDS_DIR=$(cd "$d" && pwd)
            export RIG_EDS_DIR
            break
        fi
    done
fi
target_dir="${CARGO_TARGET_DIR:-$root/target}"
out="${OUT:-$target_dir/mutants}"
jobs="${MUTANTS_JOBS:-1}"

# name | package | file globs (space-separated) | extra test packages | why those
cores=(
    "cia402|rig-cia402|crates/rig-cia402/src/*.rs||"
    "heartbeat|rig-canopen|crates/rig-canopen/src/heartbeat.rs||"
    "sdo|rig-canopen|crates/rig-canopen/src/sdo/server.rs crates/rig-canopen/src/sdo/mod.rs||"
    "pdo|rig-canopen|crates/rig-canopen/src/pdo/*.rs||"
    "nmt|rig-canopen|crates/rig-canopen/src/nmt.rs||"
    "emcy|rig-canopen|crates/rig-canopen/src/emcy.rs||"
    "sync|rig-canopen|crates/rig-canopen/src/sync.rs||"
    "plant-drive|plant-emulator|plant-emulator/src/drive.rs|rig-tests|two-process stop and supervision tests"
    "plant-node|rig-canopen|crates/rig-canopen/src/node.rs|plant-emulator rig-tests|the drives' unit tests and the two-process supervision tests"
    "master|target-rt|target-rt/src/master/supervision.rs target-rt/src/master/stop.rs target-rt/src/master/bringup.rs|rig-tests|two-process supervision timing and stop sequences"
)

list() {
    for c in "${cores[@]}"; do
        IFS='|' read -r name pkg files extra why <<<"$c"
        printf '%-12s %-15s tests: %s%s\n    %s%s\n' "$name" "$pkg" "$pkg" "${extra:+ + $extra}" "$files" "${why:+ ($why)}"
    done
}

# Runs one core; $1 name, then extra cargo-mutants arguments. Sets $status_line.
run_core() {
    local want=$1
    shift
    local c name pkg files extra why
    for c in "${cores[@]}"; do
        IFS='|' read -r name pkg files extra why <<<"$c"
        [[ $name == "$want" ]] && break
        name=
    done
    if [[ -z $name ]]; then
        echo "mutants: no core named $want (see --list)" >&2
        return 2
    fi
    local args=(mutants --package "$pkg" --output "$out/$name" --no-times --colors never)
    # In place (in-diff default): no scratch copy whose fresh mtimes make cargo rebuild every
    # workspace crate the tests need before the first mutant. cargo-mutants restores the file
    # after each mutant and on SIGINT (the budget's timeout sends SIGINT).
    if [[ -n ${in_place:-} ]]; then args+=(--in-place); else args+=(--jobs "$jobs"); fi
    local f
    for f in $files; do args+=(--file "$f"); done
    args+=(--test-package "$pkg")
    # The in-diff stage keeps to the crate's own tests: the two-process tests take minutes a
    # mutant, more than its budget. The full runs include them unless MUTANTS_OWN_TESTS=1
    # (a first pass with the own crate's tests; re-test its survivors with the dependants').
    if [[ -z ${in_diff:-} && -z ${MUTANTS_OWN_TESTS:-} ]]; then
        for f in $extra; do args+=(--test-package "$f"); done
    fi
    # MUTANTS_ARGS: more cargo-mutants arguments, e.g. "-F REGEX" to re-test some mutants.
    # shellcheck disable=SC2206 # split on purpose
    local more=(${MUTANTS_ARGS:-})
    mkdir -p "$out/$name"
    local rc=0
    nice -n "${MUTANTS_NICE:-19}" "$mutants" "${args[@]}" "${more[@]}" "$@" >"$out/$name/log.txt" 2>&1 || rc=$?
    summarize "$name" "$rc"
}

summarize() {
    local name=$1 rc=$2 dir="$out/$1/mutants.out"
    if [[ ! -f $dir/outcomes.json ]]; then
        echo "$name: no outcomes (cargo-mutants exit $rc; see $out/$name/log.txt)"
        return 2
    fi
    python3 - "$name" "$dir/outcomes.json" <<'EOF'
import json, sys
name, path = sys.argv[1], sys.argv[2]
d = json.load(open(path))
n = {k: 0 for k in ("caught", "missed", "timeout", "unviable")}
for o in d.get("outcomes", []):
    s = o.get("summary", "")
    key = {"CaughtMutant": "caught", "MissedMutant": "missed", "Timeout": "timeout", "Unviable": "unviable"}.get(s)
    if key:
        n[key] += 1
total = sum(n.values())
viable = n["caught"] + n["missed"] + n["timeout"]
score = 100.0 * n["caught"] / viable if viable else 100.0
print(f"{name}: {n['caught']} caught, {n['missed']} missed, {n['timeout']} timeout, {n['unviable']} unviable of {total} ({score:.1f} %)")
EOF
    local m
    for m in missed timeout; do
        if [[ -s $dir/$m.txt ]]; then
            sed "s/^/    $m: /" "$dir/$m.txt"
        fi
    done
    [[ ! -s $dir/missed.txt && ! -s $dir/timeout.txt ]]
}

if [[ ${1:-} == --list ]]; then
    list
    exit 0
fi

if [[ ${1:-} == --in-diff ]]; then
    base=${2:?usage: mutants.sh --in-diff BASE}
    budget=${MUTANTS_BUDGET_S:-300}
    mb=$(git merge-base "$base" HEAD)
    mkdir -p "$out"
    out="$out/in-diff"
    mkdir -p "$out"
    diff="$out/in-diff.patch"
    git diff "$mb" -- '*.rs' >"$diff"
    in_diff=1
    in_place=${MUTANTS_IN_PLACE-1}
    start=$SECONDS
    worst=0
    ran=0
    for c in "${cores[@]}"; do
        IFS='|' read -r name pkg files extra why <<<"$c"
        touched=0
        for f in $files; do
            # shellcheck disable=SC2086 # the globs are meant to expand
            if [[ -n $(git diff --name-only "$mb" -- $f) ]]; then touched=1; fi
        done
        ((touched)) || continue
        n=$("$mutants" mutants --package "$pkg" $(for f in $files; do printf -- '--file %s ' "$f"; done) --in-diff "$diff" --list 2>/dev/null | wc -l)
        ((n > 0)) || continue
        left=0
        if ((budget > 0)); then
            left=$((budget - (SECONDS - start)))
            if ((left <= 0)); then
                echo "$name: $n mutants not tested: the ${budget} s budget ran out (MUTANTS_BUDGET_S=0 for no bound)"
                worst=3
                continue
            fi
        fi
        echo "$name: $n mutants in the diff"
        ran=1
        rc=0
        if ((budget > 0)); then
            # The in-diff run skips the baseline (the test command ran the tests already).
            timeout -s INT --kill-after=60 "$left" bash -c "$(declare -p cores out jobs mutants in_diff in_place); $(declare -f run_core summarize); run_core $name --in-diff $diff --baseline skip --timeout 120" || rc=$?
        else
            run_core "$name" --in-diff "$diff" || rc=$?
        fi
        if ((rc == 124 || rc == 137)); then
            echo "$name: stopped by the ${budget} s budget before every mutant was tested"
            rc=3
        fi
        ((rc > worst)) && worst=$rc
    done
    ((ran)) || echo "mutants: no mutant of a safety core in the diff against $base"
    echo "mutants --in-diff: $((SECONDS - start)) s"
    exit "$worst"
fi

want=("$@")
if ((${#want[@]} == 0)); then
    for c in "${cores[@]}"; do want+=("${c%%|*}"); done
fi
worst=0
for name in "${want[@]}"; do
    start=$SECONDS
    rc=0
    run_core "$name" || rc=$?
    echo "    ($name: $((SECONDS - start)) s, $(date -u +%F))"
    ((rc > worst)) && worst=$rc
done
exit "$worst"
