"""FMPy checks of the rig plant FMU (fmu/, FMI 3.0 co-simulation).

Run with `scripts/fmu/test.sh` (builds the FMU first), or after `scripts/fmu/build.sh`:

    .venv/bin/python -m pytest -q tests/python/test_fmu.py

RIG_PLANT_FMU overrides the FMU path (default target/fmu/rig_plant.fmu). The native reference
trajectory comes from `cargo run -p rig-plant-fmu --example native_trajectory` (CARGO_TARGET_DIR
is honoured). Tolerance of the FMU-vs-native comparison: 1e-9 absolute + 1e-9 relative; the
FMU runs the same rig-physics code with the same substep, so they agree to rounding.
"""
import csv
import io
import os
import pathlib
import subprocess
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

ROOT = pathlib.Path(__file__).resolve().parents[2]
FMU = pathlib.Path(os.environ.get("RIG_PLANT_FMU", ROOT / "target" / "fmu" / "rig_plant.fmu"))
ATOL = RTOL = 1e-9

OUTPUTS = ["theta", "omega", "alpha", "current", "f_true", "f_sensor"]


@pytest.fixture(scope="module")
def fmu():
    if not FMU.is_file():
        pytest.fail(f"{FMU} missing: run scripts/fmu/build.sh first (or scripts/fmu/test.sh)")
    return str(FMU)


def native(stop, step, ix, iy, mx, my):
    """The native rig's trajectory as a structured array with the FMU's column names."""
    out = subprocess.run(
        ["cargo", "run", "-q", "-p", "rig-plant-fmu", "--example", "native_trajectory", "--",
         str(stop), str(step), str(ix), str(iy), str(mx), str(my)],
        cwd=ROOT, check=True, capture_output=True, text=True,
    ).stdout
    rows = list(csv.reader(io.StringIO(out)))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    return header, data


def test_validate_passes(fmu):
    assert validate_fmu(fmu) == []


def test_model_description_has_units_ranges_and_default_experiment(fmu):
    md = read_model_description(fmu)
    assert md.fmiVersion == "3.0"
    assert md.coSimulation is not None and md.modelExchange is None
    assert float(md.defaultExperiment.stepSize) == 0.001
    assert float(md.defaultExperiment.stopTime) > 0
    vars_ = {v.name: v for v in md.modelVariables}
    kt = vars_["X.kt"]
    assert kt.causality == "parameter" and kt.variability == "fixed"
    assert kt.declaredType.unit == "N.m/A"
    assert float(kt.min) > 0 and float(kt.max) >= float(kt.start)
    assert kt.description
    assert vars_["Y.b"].declaredType.unit == "N.m.s/rad"
    assert vars_["X.load_mass"].variability == "tunable"
    for ax in "XY":
        assert vars_[f"{ax}.i_cmd"].causality == "input"
        assert vars_[f"{ax}.f_ext"].causality == "input"
        for o in OUTPUTS:
            assert vars_[f"{ax}.{o}"].causality == "output"
    assert {u.name for u in md.unitDefinitions} >= {"A", "N", "rad", "rad/s", "kg"}


@pytest.mark.parametrize(
    "ix,iy,mx,my",
    [
        (0.5, -0.3, 0.0, 0.0),  # constant currents, no load
        (0.2, 0.0, 2.0, 1.0),   # weights on the ropes
    ],
)
def test_trajectory_matches_native(fmu, ix, iy, mx, my):
    stop, step = 0.5, 1e-3
    header, ref = native(stop, step, ix, iy, mx, my)
    names = header[1:]
    res = simulate_fmu(
        fmu, stop_time=stop, output_interval=step,
        start_values={"X.i_cmd": ix, "Y.i_cmd": iy, "X.load_mass": mx, "Y.load_mass": my},
        output=names,
    )
    assert len(res) == len(ref)
    np.testing.assert_allclose(res["time"], ref[:, 0], atol=1e-12)
    for j, n in enumerate(names, start=1):
        np.testing.assert_allclose(res[n], ref[:, j], atol=ATOL, rtol=RTOL, err_msg=n)
    # The scenario moves: a comparison of two constant zero traces would prove nothing.
    assert np.ptp(res["X.theta"]) > 1e-3
    if my:
        assert abs(res["Y.f_true"][-1]) > 1.0


def _slave(fmu):
    md = read_model_description(fmu)
    unzip = extract(fmu)
    s = FMU3Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
    s.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return s, vr


def test_fixed_parameter_refused_after_initialization(fmu):
    s, vr = _slave(fmu)
    try:
        s.setFloat64([vr["X.kt"]], [0.4])  # allowed: Instantiated
        s.enterInitializationMode(startTime=0.0)
        s.setFloat64([vr["X.b"]], [2.5])   # allowed: Initialization Mode
        s.exitInitializationMode()
        with pytest.raises(FMICallException):
            s.setFloat64([vr["X.kt"]], [0.5])
        with pytest.raises(FMICallException):
            s.setFloat64([vr["substep"]], [1e-3])
        with pytest.raises(FMICallException):
            s.setFloat64([vr["X.theta"]], [0.1])   # outputs are never set
        # Inputs and tunable parameters are fine in Step Mode.
        s.setFloat64([vr["X.i_cmd"]], [0.5])
        s.setFloat64([vr["X.load_mass"]], [1.0])
        s.doStep(0.0, 1e-3)
        assert s.getFloat64([vr["X.omega"]])[0] != 0.0
        assert s.getFloat64([vr["time"]])[0] == pytest.approx(1e-3)
    finally:
        s.terminate()
        s.freeInstance()


def test_out_of_range_and_rope_plus_force_are_errors(fmu):
    s, vr = _slave(fmu)
    try:
        with pytest.raises(FMICallException):
            s.setFloat64([vr["substep"]], [0.02])   # above max
        with pytest.raises(FMICallException):
            s.setFloat64([vr["X.kt"]], [-1.0])      # below min
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        s.setFloat64([vr["Y.load_mass"]], [1.0])
        s.setFloat64([vr["Y.f_ext"]], [5.0])        # one load per axis
        with pytest.raises(FMICallException):
            s.doStep(0.0, 1e-3)
    finally:
        s.freeInstance()


def test_tunable_load_and_force_input_act_between_steps(fmu):
    s, vr = _slave(fmu)
    try:
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        t, h = 0.0, 1e-3
        for _ in range(50):
            s.doStep(t, h)
            t += h
        assert s.getFloat64([vr["Y.f_true"]])[0] == 0.0
        s.setFloat64([vr["Y.f_ext"]], [10.0])
        s.doStep(t, h)
        t += h
        assert s.getFloat64([vr["Y.f_true"]])[0] == pytest.approx(10.0)
        s.setFloat64([vr["Y.f_ext"]], [0.0])
        s.setFloat64([vr["Y.load_mass"]], [1.0])
        s.doStep(t, h)
        assert s.getFloat64([vr["Y.f_true"]])[0] > 5.0   # about m g
    finally:
        s.terminate()
        s.freeInstance()


def test_bundle_holds_the_linux_binary(fmu):
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        assert "binaries/x86_64-linux/rig_plant.so" in names
        root = ET.fromstring(z.read("modelDescription.xml"))
        assert root.find("CoSimulation").get("modelIdentifier") == "rig_plant"
