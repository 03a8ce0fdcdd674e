#!/usr/bin/env bash
# Builds the Rust controller FMU: target/fmu/rig_controller.fmu (FMI 3.0 co-simulation,
# x86_64-linux; target-rt's impedance law, fmu-controller/), with scripts/fmu/bundle.sh (no
# packaging tool, no libclang). FMU_RELEASE=1 for --release. Honours CARGO_TARGET_DIR.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
exec "$ROOT/scripts/fmu/bundle.sh" rig-controller-fmu rig_controller "$ROOT/target/fmu/rig_controller.fmu"
