#!/usr/bin/env bash
# Builds the FMUs the tests need: target/fmu/rig_plant.fmu (ours, FMI 3.0, via build.sh),
# target/fmu/Inertia.fmu (not ours: FMI 2.0 co-simulation from pythonfmu) and
# target/fmu/ImpedanceController.fmu (target-rt's controller FMU, pythonfmu), and makes sure
# the Python venv (.venv) has FMPy, pytest and pythonfmu at the pinned versions.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
[[ -x "$VENV/bin/python" ]] || python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install -q fmpy==0.3.32 pytest pythonfmu==0.7.0

"$ROOT/scripts/fmu/build.sh" >/dev/null
SRC="$ROOT/crates/rig-fmu-host/tests/fmus/inertia.py"
OUT="$ROOT/target/fmu/Inertia.fmu"
if [[ ! -f "$OUT" || "$SRC" -nt "$OUT" ]]; then
    "$VENV/bin/pythonfmu" build -f "$SRC" -d "$ROOT/target/fmu" >/dev/null
fi
# The controller FMU of target-rt's --controller-fmu tests (pythonfmu, FMI 2.0).
CSRC="$ROOT/fmu-controller/python/impedance_controller.py"
COUT="$ROOT/target/fmu/ImpedanceController.fmu"
if [[ ! -f "$COUT" || "$CSRC" -nt "$COUT" ]]; then
    "$VENV/bin/pythonfmu" build -f "$CSRC" -d "$ROOT/target/fmu" >/dev/null
fi
echo "$ROOT/target/fmu/rig_plant.fmu $OUT $COUT"
