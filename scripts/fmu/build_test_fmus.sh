#!/usr/bin/env bash
# Builds the FMUs the tests need, all into target/fmu/:
#   rig_plant.fmu              ours (Rust, FMI 3.0, build.sh)
#   rig_controller.fmu         ours (Rust, FMI 3.0, build_controller.sh)
#   Inertia.fmu                pythonfmu (FMI 2.0) from crates/rig-fmu-host/tests/fmus/inertia.py
#   Inertia3.fmu               pythonfmu3 (FMI 3.0) from crates/rig-fmu-host/tests/fmus/inertia3.py
#   ImpedanceController.fmu    pythonfmu (FMI 2.0) from fmu-controller/python/impedance_controller.py
#   ImpedanceController3.fmu   pythonfmu3 (FMI 3.0) from fmu-controller/python/impedance_controller3.py
#   TunableController3.fmu     pythonfmu3 (FMI 3.0) from fmu-controller/python/tunable_controller3.py
#                              (seven tunable parameters; units / ranges inserted below)
#   CspController3.fmu         pythonfmu3 (FMI 3.0) from fmu-controller/python/csp_controller3.py
#                              (position commands)
#   CsvController3.fmu         pythonfmu3 (FMI 3.0) from fmu-controller/python/csv_controller3.py
#                              (velocity commands)
#   TunablePlant.fmu           pythonfmu (FMI 2.0) from crates/rig-fmu-host/tests/fmus/tunable_plant.py
#                              (a plant with seven tunable parameters; unit definitions below)
#   TunablePlant3.fmu          pythonfmu3 (FMI 3.0) from crates/rig-fmu-host/tests/fmus/tunable_plant3.py
#                              (the same plant; units / ranges inserted below)
# and makes sure the Python venv (RIG_VENV, default .venv) has FMPy, pytest, pythonfmu and
# pythonfmu3 at the pinned versions. pythonfmu / pythonfmu3 are exporters this project did not
# write (from PyPI).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
VENV="${RIG_VENV:-$ROOT/.venv}"
[[ -x "$VENV/bin/python" ]] || python3 -m venv "$VENV"
# The venv's real path: pip writes it into the console scripts' shebangs, and a checkout's
# .venv is a link that goes away with the checkout.
VENV="$(cd "$VENV" && pwd -P)"
"$VENV/bin/python" -m pip install -q fmpy==0.3.32 pytest pythonfmu==0.7.0 pythonfmu3==0.3.4
# Console scripts installed through a link that is gone (an earlier checkout's .venv) name a
# missing interpreter: install those packages again.
for tool in pythonfmu pythonfmu3; do
    interp=$(head -n 1 "$VENV/bin/$tool" 2>/dev/null | sed 's/^#!//')
    if [[ -z "$interp" || ! -x "$interp" ]]; then
        pkg=$([[ $tool == pythonfmu ]] && echo pythonfmu==0.7.0 || echo pythonfmu3==0.3.4)
        "$VENV/bin/python" -m pip install -q --force-reinstall --no-deps "$pkg"
    fi
done

"$ROOT/scripts/fmu/build.sh" >/dev/null
"$ROOT/scripts/fmu/build_controller.sh" >/dev/null
OUTDIR="$ROOT/target/fmu"
# tool source output
while read -r tool src out; do
    if [[ ! -f "$OUTDIR/$out" || "$ROOT/$src" -nt "$OUTDIR/$out" ]]; then
        "$VENV/bin/$tool" build -f "$ROOT/$src" -d "$OUTDIR" >/dev/null
    fi
done <<'LIST'
pythonfmu crates/rig-fmu-host/tests/fmus/inertia.py Inertia.fmu
pythonfmu3 crates/rig-fmu-host/tests/fmus/inertia3.py Inertia3.fmu
pythonfmu fmu-controller/python/impedance_controller.py ImpedanceController.fmu
pythonfmu3 fmu-controller/python/impedance_controller3.py ImpedanceController3.fmu
pythonfmu3 fmu-controller/python/tunable_controller3.py TunableController3.fmu
pythonfmu3 fmu-controller/python/csp_controller3.py CspController3.fmu
pythonfmu3 fmu-controller/python/csv_controller3.py CsvController3.fmu
pythonfmu crates/rig-fmu-host/tests/fmus/tunable_plant.py TunablePlant.fmu
pythonfmu3 crates/rig-fmu-host/tests/fmus/tunable_plant3.py TunablePlant3.fmu
LIST
# pythonfmu3 writes no TypeDefinitions: the declared types of tunable_controller3.py (units,
# min, max), inserted in place (idempotent).
python3 "$ROOT/scripts/fmu/patch_model_description.py" "$OUTDIR/TunableController3.fmu" \
'<UnitDefinitions><Unit name="N.m/rad"/><Unit name="N.m.s/rad"/><Unit name="N.m"/><Unit name="1"/></UnitDefinitions>'\
'<TypeDefinitions>'\
'<Float64Type name="Stiffness" unit="N.m/rad" min="0" max="2000"/>'\
'<Float64Type name="Damping" unit="N.m.s/rad" min="0" max="200"/>'\
'<Float64Type name="Torque" unit="N.m" min="0" max="50"/>'\
'<Float64Type name="Scale" unit="1" min="0" max="2"/>'\
'<Float64Type name="Offset" unit="N.m" min="-5" max="5"/>'\
'<Float64Type name="TorqueLimit" unit="N.m" min="0" max="150"/>'\
'<Int32Type name="Percent" min="0" max="200"/>'\
'</TypeDefinitions>'
# tunable_plant.py writes unit / min / max on its Real elements; FMI 2.0 wants the units
# defined.
python3 "$ROOT/scripts/fmu/patch_model_description.py" "$OUTDIR/TunablePlant.fmu" \
'<UnitDefinitions><Unit name="kg.m2"/><Unit name="N.m.s/rad"/><Unit name="m/s2"/>'\
'<Unit name="kg.m"/><Unit name="N.m"/><Unit name="rad"/></UnitDefinitions>'
python3 "$ROOT/scripts/fmu/patch_model_description.py" "$OUTDIR/TunablePlant3.fmu" \
'<UnitDefinitions><Unit name="kg.m2"/><Unit name="N.m.s/rad"/><Unit name="m/s2"/>'\
'<Unit name="kg.m"/><Unit name="N.m"/><Unit name="rad"/></UnitDefinitions>'\
'<TypeDefinitions>'\
'<Float64Type name="Inertia" unit="kg.m2" min="0.01" max="10"/>'\
'<Float64Type name="Damping" unit="N.m.s/rad" min="0" max="50"/>'\
'<Float64Type name="Gravity" unit="m/s2" min="0" max="20"/>'\
'<Float64Type name="MassLength" unit="kg.m" min="0" max="10"/>'\
'<Float64Type name="Offset" unit="N.m" min="-20" max="20"/>'\
'<Float64Type name="Angle" unit="rad" min="-1" max="1"/>'\
'<Int32Type name="Percent" min="0" max="200"/>'\
'</TypeDefinitions>'
echo "$OUTDIR"
