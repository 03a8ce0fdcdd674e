#!/usr/bin/env bash
# Builds the rig plant FMU: target/fmu/rig_plant.fmu (FMI 3.0 co-simulation, linux64).
#
#   scripts/fmu/build.sh            # dev profile (what the tests use)
#   FMU_RELEASE=1 scripts/fmu/build.sh
#
# Idempotent and cached: installs libclang-dev (needed by bindgen in fmi-sys) only if missing,
# cargo-fmi only if the pinned version is not in ${HIL_CACHE:-/var/cache/hil-rig}/cargo-bin,
# and relies on cargo's incremental build for the rest. Honours CARGO_TARGET_DIR.
set -euo pipefail

CARGO_FMI_VERSION=0.3.0
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="${HIL_CACHE:-/var/cache/hil-rig}"
OUT="$ROOT/target/fmu/rig_plant.fmu"
cd "$ROOT"

if ! ldconfig -p 2>/dev/null | grep -q 'libclang\(-[0-9.]*\)\?\.so'; then
    echo "build.sh: installing libclang-dev" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -qq libclang-dev >/dev/null 2>&1 || {
        apt-get update -qq && apt-get install -y -qq libclang-dev
    }
fi

FMI_BIN="$CACHE/cargo-bin/bin"
if ! cargo install --list --root "$CACHE/cargo-bin" 2>/dev/null | grep -q "^cargo-fmi v$CARGO_FMI_VERSION:"; then
    echo "build.sh: installing cargo-fmi $CARGO_FMI_VERSION into $CACHE/cargo-bin (about 5 min)" >&2
    mkdir -p "$CACHE"
    CARGO_TARGET_DIR="$CACHE/cargo-fmi-target" \
        cargo install cargo-fmi --version "=$CARGO_FMI_VERSION" --locked --root "$CACHE/cargo-bin"
fi
export PATH="$FMI_BIN:$PATH"

TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
PROFILE_ARGS=()
[[ "${FMU_RELEASE:-0}" == 1 ]] && PROFILE_ARGS=(--release)

cargo fmi --package rig-plant-fmu bundle "${PROFILE_ARGS[@]}"
BUILT="$TARGET_DIR/fmu/rig_plant.fmu"

# cargo-fmi 0.3 writes no UnitDefinitions/TypeDefinitions: insert the ones the variables'
# declaredType attributes refer to (generated from the same Rust table).
DEFS="$(cargo run -q --example type_definitions -p rig-plant-fmu "${PROFILE_ARGS[@]}")"
python3 "$ROOT/scripts/fmu/patch_model_description.py" "$BUILT" "$DEFS"

mkdir -p "$(dirname "$OUT")"
if [[ "$(realpath "$BUILT")" != "$(realpath -m "$OUT")" ]]; then
    cp "$BUILT" "$OUT"
fi
echo "$OUT"
