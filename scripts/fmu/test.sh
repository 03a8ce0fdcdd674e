#!/usr/bin/env bash
# One command for all FMU checks: builds the FMUs (ours and the pythonfmu / pythonfmu3 ones),
# checks the checked-in fmi bindings against the headers, runs rig-fmu-host's tests (including
# the ones marked #[ignore] because they need the built FMUs), the FMPy checks (validate on
# every FMU built), and target-rt / plant-emulator hosting FMUs in lockstep. The default build
# has FMU support; no LD_PRELOAD anywhere (the host loads libpython for pythonfmu FMUs).
#
#   scripts/fmu/test.sh          (RIG_VENV: the Python venv, default .venv)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
VENV="${RIG_VENV:-$ROOT/.venv}"
"$ROOT/scripts/fmu/build_test_fmus.sh" >/dev/null
FMUS="$ROOT/target/fmu"
export RIG_PLANT_FMU="$FMUS/rig_plant.fmu"
export INERTIA_FMU="$FMUS/Inertia.fmu" INERTIA3_FMU="$FMUS/Inertia3.fmu"
cargo test -p rig-plant-fmu
cargo test -p rig-controller-fmu
# The bindings test must not skip here: libclang is there in CI.
FMI_SYS_REQUIRE_BINDGEN=1 cargo test -p rig-fmu-host -- --include-ignored
"$VENV/bin/python" -m pytest -q "$ROOT/tests/python/test_fmu.py"
# plant-emulator --plant-fmu against the native rig, and target-rt --controller-fmu (pythonfmu
# FMI 2.0, pythonfmu3 FMI 3.0, the Rust FMU of fmu-controller/) against the plant, in lockstep,
# with the default binaries.
cargo build -q -p plant-emulator -p target-rt
cargo test -q -p rig-tests --test fmu_plant -- --include-ignored
CONTROLLER_FMU="$FMUS/ImpedanceController.fmu" CONTROLLER_FMU3="$FMUS/ImpedanceController3.fmu" \
    RUST_CONTROLLER_FMU="$FMUS/rig_controller.fmu" \
    cargo test -q -p rig-tests --test controller_fmu -- --include-ignored --test-threads 1
# Issue 30: every parameter of a controller FMU online by its own name (fmu.<name>): the
# schema, --set, the fixed one refused, no allocation on the cycle (target-rt), and GET /
# OpenAPI / PATCH by name at the named cycle in lockstep (rig-tests), no LD_PRELOAD.
TUNABLE_FMU="$FMUS/TunableController3.fmu" \
    cargo test -q -p target-rt --test fmu_params -- --include-ignored
TUNABLE_FMU="$FMUS/TunableController3.fmu" \
    cargo test -q -p rig-tests --test fmu_params -- --include-ignored
# Issue 30: position and velocity commands from controller FMUs (pythonfmu3, FMI 3.0): the
# same truth as the built-in csp / csv, tracking bounds, ten bumpless restarts each.
CSP_CONTROLLER_FMU="$FMUS/CspController3.fmu" CSV_CONTROLLER_FMU="$FMUS/CsvController3.fmu" \
    cargo test -q -p rig-tests --test motion_commands -- --include-ignored --test-threads 1
# Issue 30: a plant FMU's parameters by name (pythonfmu FMI 2.0, pythonfmu3 FMI 3.0): the schema and no
# allocation on the plant's cycle path (plant-emulator), GET / OpenAPI / --set / PATCH by
# name at the named SYNC in lockstep, from the truth (rig-tests).
TUNABLE_PLANT_FMU="$FMUS/TunablePlant.fmu" \
    cargo test -q -p plant-emulator --test fmu_params_alloc -- --include-ignored
TUNABLE_PLANT_FMU="$FMUS/TunablePlant.fmu" TUNABLE_PLANT3_FMU="$FMUS/TunablePlant3.fmu" \
    cargo test -q -p rig-tests --test fmu_plant_params -- --include-ignored
# Issue 30: fmu.* in bench tests (examples/bench-tests/fmu/tunable_controller.toml passes;
# bad names, types and a fixed one in a step refused before any run).
TUNABLE_FMU="$FMUS/TunableController3.fmu" TUNABLE_PLANT_FMU="$FMUS/TunablePlant.fmu" \
    cargo test -q -p rig-tests --test bench_fmu_params -- --include-ignored
# Issue 30 done-when: the default build runs controller FMUs of other exporters (pythonfmu
# FMI 2.0, pythonfmu3 FMI 3.0) in lockstep and in realtime (bounds for a loaded host).
CONTROLLER_FMU="$FMUS/ImpedanceController.fmu" CONTROLLER_FMU3="$FMUS/ImpedanceController3.fmu" \
    cargo test -q -p rig-tests --test controller_fmu_exporters -- --include-ignored
# Issue 24: ten restarts with the Rust controller FMU start bumpless (from the truth).
RUST_CONTROLLER_FMU="$FMUS/rig_controller.fmu" \
    cargo test -q -p rig-tests --test safe_starts -- --ignored restarts_with_a_controller_fmu
# The per-step cost of the FMU controller against the built-in one (figures, not a pass/fail).
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
cargo build -q -p target-rt --example bench_controller
"$TARGET_DIR/debug/examples/bench_controller" "$FMUS/rig_controller.fmu" "$FMUS/ImpedanceController.fmu"
