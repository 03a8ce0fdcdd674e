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
cargo build -q -p plant-emulator -p target-rt --features plant-emulator/fmu
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
mkdir -p "$TARGET_DIR/fmu"
cp "$TARGET_DIR/debug/plant-emulator" "$TARGET_DIR/fmu/plant-emulator-fmu"
PLANT_BIN="$TARGET_DIR/fmu/plant-emulator-fmu" \
    cargo test -q -p rig-tests --test fmu_plant -- --include-ignored
