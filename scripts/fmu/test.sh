#!/usr/bin/env bash
# One command for all FMU checks: builds the FMUs, runs rig-fmu-host's tests (including the
# ones marked #[ignore] because they need the built FMUs), then the FMPy checks.
#
#   scripts/fmu/test.sh
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
"$ROOT/scripts/fmu/build_test_fmus.sh" >/dev/null
export RIG_PLANT_FMU="$ROOT/target/fmu/rig_plant.fmu"
export INERTIA_FMU="$ROOT/target/fmu/Inertia.fmu"
cargo test -p rig-plant-fmu
cargo test -p rig-fmu-host -- --include-ignored
"$ROOT/.venv/bin/python" -m pytest -q "$ROOT/tests/python/test_fmu.py"
# plant-emulator --plant-fmu against the native rig, both processes in lockstep. The FMU-enabled
# binary is copied aside (PLANT_BIN), so that a build of plant-emulator without the feature
# (cargo test of rig-tests, or another build in the same target dir) cannot replace it.
cargo build -q -p plant-emulator -p target-rt --features plant-emulator/fmu,target-rt/fmu
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
mkdir -p "$TARGET_DIR/fmu"
# rm first: the target dir may hold hard links shared with other checkouts.
rm -f "$TARGET_DIR/fmu/plant-emulator-fmu" "$TARGET_DIR/fmu/target-rt-fmu"
cp "$TARGET_DIR/debug/plant-emulator" "$TARGET_DIR/fmu/plant-emulator-fmu"
cp "$TARGET_DIR/debug/target-rt" "$TARGET_DIR/fmu/target-rt-fmu"
PLANT_BIN="$TARGET_DIR/fmu/plant-emulator-fmu" \
    cargo test -q -p rig-tests --test fmu_plant -- --include-ignored
# target-rt --controller-fmu against the plant: the pythonfmu controller (needs libpython
# preloaded) and the Rust one (fmu-controller/).
"$ROOT/scripts/fmu/build_controller.sh" >/dev/null
cargo test -q -p rig-controller-fmu
LIBPYTHON="$("$ROOT/.venv/bin/python" -c "import sysconfig, os; print(os.path.join(sysconfig.get_config_var('LIBDIR'), sysconfig.get_config_var('LDLIBRARY')))")"
TARGET_BIN="$TARGET_DIR/fmu/target-rt-fmu" PLANT_BIN="$TARGET_DIR/fmu/plant-emulator-fmu" \
    CONTROLLER_FMU="$ROOT/target/fmu/ImpedanceController.fmu" LIBPYTHON="$LIBPYTHON" \
    RUST_CONTROLLER_FMU="$ROOT/target/fmu/rig_controller.fmu" \
    cargo test -q -p rig-tests --test controller_fmu -- --include-ignored --test-threads 1
# The per-step cost of the FMU controller against the built-in one (figures, not a pass/fail).
cargo build -q -p target-rt --features fmu --example bench_controller
LD_PRELOAD="$LIBPYTHON" "$TARGET_DIR/debug/examples/bench_controller" \
    "$ROOT/target/fmu/rig_controller.fmu" "$ROOT/target/fmu/ImpedanceController.fmu"
