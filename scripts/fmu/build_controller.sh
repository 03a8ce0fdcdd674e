#!/usr/bin/env bash
# Builds the Rust controller FMU: target/fmu/rig_controller.fmu (FMI 3.0 co-simulation,
# linux64; target-rt's impedance law, fmu-controller/). Same tools as build.sh (libclang-dev,
# cargo-fmi, cached), which it runs first if they are missing.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="${HIL_CACHE:-/var/cache/hil-rig}"
cd "$ROOT"
export PATH="$CACHE/cargo-bin/bin:$PATH"
if ! command -v cargo-fmi >/dev/null 2>&1; then
    "$ROOT/scripts/fmu/build.sh" >/dev/null
fi
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
PROFILE_ARGS=()
[[ "${FMU_RELEASE:-0}" == 1 ]] && PROFILE_ARGS=(--release)
cargo fmi --package rig-controller-fmu bundle "${PROFILE_ARGS[@]}"
OUT="$ROOT/target/fmu/rig_controller.fmu"
BUILT="$TARGET_DIR/fmu/rig_controller.fmu"
mkdir -p "$(dirname "$OUT")"
if [[ "$(realpath "$BUILT")" != "$(realpath -m "$OUT")" ]]; then
    cp "$BUILT" "$OUT"
fi
echo "$OUT"
