#!/usr/bin/env bash
# Builds the rig plant FMU: target/fmu/rig_plant.fmu (FMI 3.0 co-simulation, x86_64-linux).
#
#   scripts/fmu/build.sh            # dev profile (what the tests use)
#   FMU_RELEASE=1 scripts/fmu/build.sh
#
# No packaging tool and no libclang: scripts/fmu/bundle.sh builds the library and the model
# description (from the model's own metadata) and zips them; then the unit and type
# definitions are inserted. Cargo's incremental build makes a rerun cheap. Honours
# CARGO_TARGET_DIR.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
OUT="$ROOT/target/fmu/rig_plant.fmu"
cd "$ROOT"
PROFILE_ARGS=()
[[ "${FMU_RELEASE:-0}" == 1 ]] && PROFILE_ARGS=(--release)

"$ROOT/scripts/fmu/bundle.sh" rig-plant-fmu rig_plant "$OUT" >/dev/null
# The model metadata has no UnitDefinitions/TypeDefinitions: insert the ones the variables'
# declaredType attributes refer to (generated from the same Rust table).
DEFS="$(cargo run -q --example type_definitions -p rig-plant-fmu "${PROFILE_ARGS[@]}")"
python3 "$ROOT/scripts/fmu/patch_model_description.py" "$OUT" "$DEFS"
echo "$OUT"
