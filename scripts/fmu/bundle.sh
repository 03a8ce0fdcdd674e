#!/usr/bin/env bash
# Builds one of our FMI 3.0 FMUs without a packaging tool: the cdylib, its modelDescription.xml
# (the package's `model_description` example, scripts/fmu/model_description.rs), zipped by
# bundle.py. No cargo-fmi, no libclang.
#
#   bundle.sh <package> <model identifier (lib name)> <out.fmu>
#
# FMU_RELEASE=1 builds with --release. Honours CARGO_TARGET_DIR.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PKG="$1" ID="$2" OUT="$3"
cd "$ROOT"
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
PROFILE_ARGS=() PROFILE=debug
if [[ "${FMU_RELEASE:-0}" == 1 ]]; then PROFILE_ARGS=(--release) PROFILE=release; fi
cargo build -q -p "$PKG" --lib "${PROFILE_ARGS[@]}"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
cargo run -q -p "$PKG" --example model_description "${PROFILE_ARGS[@]}" >"$WORK/modelDescription.xml"
mkdir -p "$(dirname "$OUT")"
python3 "$ROOT/scripts/fmu/bundle.py" "$OUT" "$WORK/modelDescription.xml" \
    "$TARGET_DIR/$PROFILE/lib$ID.so" "$ID"
echo "$OUT"
