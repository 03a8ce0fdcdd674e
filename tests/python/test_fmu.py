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

OUTPUTS = ["theta", "omega", "alpha", "current", "f_true", "f_sensor", "brake_engaged", "tau_brake"]


@pytest.fixture(scope="module")
def fmu():
    if not FMU.is_file():
        pytest.fail(f"{FMU} missing: run scripts/fmu/build.sh first (or scripts/fmu/test.sh)")
    return str(FMU)


def native(stop, step, ix, iy, mx, my, brakes=()):
    """The native rig's trajectory as a structured array with the FMU's column names.

    `brakes`: optional (X.on, X.off, Y.on, Y.off) times [s] of the holding brakes."""
    out = subprocess.run(
        ["cargo", "run", "-q", "-p", "rig-plant-fmu", "--example", "native_trajectory", "--",
         str(stop), str(step), str(ix), str(iy), str(mx), str(my), *map(str, brakes)],
        cwd=ROOT, check=True, capture_output=True, text=True,
    ).stdout
    rows = list(csv.reader(io.StringIO(out)))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    return header, data


def test_validate_passes(fmu):
    assert validate_fmu(fmu) == []


# Every FMU the project builds (scripts/fmu/build_test_fmus.sh): ours (Rust, FMI 3.0) and the
# test / example FMUs made with pythonfmu (FMI 2.0) and pythonfmu3 (FMI 3.0).
PROJECT_FMUS = ["rig_plant.fmu", "rig_controller.fmu", "Inertia.fmu", "Inertia3.fmu",
                "ImpedanceController.fmu", "ImpedanceController3.fmu", "TunableController3.fmu",
                "CspController3.fmu", "CsvController3.fmu",
                "TunablePlant.fmu", "TunablePlant3.fmu"]


@pytest.mark.parametrize("name", PROJECT_FMUS)
def test_every_project_fmu_validates(name):
    path = pathlib.Path(os.environ.get("RIG_FMU_DIR", ROOT / "target" / "fmu")) / name
    if not path.is_file():
        pytest.fail(f"{path} missing: run scripts/fmu/build_test_fmus.sh first")
    assert validate_fmu(str(path)) == [], name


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
        brake = vars_[f"{ax}.brake"]
        assert (brake.type, brake.causality, brake.variability) == ("Boolean", "input", "discrete")
        assert brake.start in (False, "false") and brake.description
        engaged = vars_[f"{ax}.brake_engaged"]
        assert (engaged.type, engaged.variability) == ("Boolean", "discrete")
        assert vars_[f"{ax}.tau_brake"].declaredType.unit == "N.m"
        hold = vars_[f"{ax}.brake_holding_torque"]
        assert hold.causality == "parameter" and hold.variability == "fixed"
        assert hold.declaredType.unit == "N.m" and hold.description
        assert float(hold.min) == 0.0 and float(hold.max) >= float(hold.start) == 1.3
        frac = vars_[f"{ax}.brake_kinetic_fraction"]
        assert frac.declaredType.unit == "1" and float(frac.max) == 1.0
        assert 0.0 < float(frac.min) < float(frac.start) == 0.8
    assert {u.name for u in md.unitDefinitions} >= {"A", "N", "rad", "rad/s", "kg", "1"}


def test_value_references_of_version_1_are_stable(fmu):
    """VRs of the variables before the brake did not move (version 1 layout)."""
    vr = {v.name: v.valueReference for v in read_model_description(fmu).modelVariables}
    assert vr["substep"] == 1
    assert vr["X.i_cmd"] == 2 and vr["X.f_sensor"] == 20
    assert vr["Y.i_cmd"] == 21 and vr["Y.f_sensor"] == 39
    assert vr["X.brake"] == 40 and vr["Y.tau_brake"] == 49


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
        np.testing.assert_allclose(res[n].astype(float), ref[:, j], atol=ATOL, rtol=RTOL, err_msg=n)
    # The scenario moves: a comparison of two constant zero traces would prove nothing.
    assert np.ptp(res["X.theta"]) > 1e-3
    if my:
        assert abs(res["Y.f_true"][-1]) > 1.0


def test_brake_engaged_mid_run_matches_native(fmu):
    """Brakes engaged and released mid-run through a Boolean input signal (simulate_fmu sets
    a discrete input at its change time before the doStep from that time)."""
    stop, step = 0.5, 1e-3
    ix, iy, mx, my = 0.2, -0.3, 2.0, 0.0
    # X: rope weight, braked 0.2..0.35 s; Y: pushed by a current, braked 0.1..0.4 s.
    x_on, x_off, y_on, y_off = 0.2, 0.35, 0.1, 0.4
    header, ref = native(stop, step, ix, iy, mx, my, (x_on, x_off, y_on, y_off))
    names = header[1:]
    signals = np.array(
        [(0.0, False, False), (y_on, False, True), (x_on, True, True),
         (x_off, False, True), (y_off, False, False)],
        dtype=[("time", np.double), ("X.brake", np.bool_), ("Y.brake", np.bool_)],
    )
    res = simulate_fmu(
        fmu, stop_time=stop, output_interval=step, input=signals,
        start_values={"X.i_cmd": ix, "Y.i_cmd": iy, "X.load_mass": mx, "Y.load_mass": my},
        output=names,
    )
    assert len(res) == len(ref)
    np.testing.assert_allclose(res["time"], ref[:, 0], atol=1e-12)
    for j, n in enumerate(names, start=1):
        np.testing.assert_allclose(res[n].astype(float), ref[:, j], atol=ATOL, rtol=RTOL, err_msg=n)
    t = res["time"]
    # brake_engaged reports the last substep: true for the rows after a braked step.
    x_braked = (t > x_on + 1e-9) & (t < x_off + 1e-9)
    y_braked = (t > y_on + 1e-9) & (t < y_off + 1e-9)
    np.testing.assert_array_equal(res["X.brake_engaged"], x_braked)
    np.testing.assert_array_equal(res["Y.brake_engaged"], y_braked)
    # Y locks: held still with the brake carrying the motor torque; X moves before and after.
    held = (t > y_on + 0.05) & y_braked
    assert np.ptp(res["Y.theta"][held]) == 0.0 and np.all(res["Y.omega"][held] == 0.0)
    assert np.all(np.abs(res["Y.tau_brake"][held]) > 1.0)
    assert np.all(res["X.tau_brake"][~x_braked] == 0.0)
    assert np.ptp(res["X.theta"][t > x_off + 0.05]) > 1e-4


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


def test_brake_input_acts_between_steps_and_types_are_checked(fmu):
    s, vr = _slave(fmu)
    try:
        with pytest.raises(FMICallException):
            s.setFloat64([vr["X.brake"]], [1.0])          # a Boolean, not a Float64
        with pytest.raises(FMICallException):
            s.setFloat64([vr["X.brake_holding_torque"]], [-0.1])   # below min
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        with pytest.raises(FMICallException):
            s.setBoolean([vr["X.brake_engaged"]], [True])  # outputs are never set
        with pytest.raises(FMICallException):
            s.setFloat64([vr["X.brake_kinetic_fraction"]], [0.5])  # fixed after init
        t, h = 0.0, 1e-3
        s.setFloat64([vr["X.i_cmd"]], [0.5])
        for _ in range(20):
            s.doStep(t, h)
            t += h
        assert s.getFloat64([vr["X.omega"]])[0] > 0.0
        assert s.getBoolean([vr["X.brake_engaged"]]) == [False]
        s.setBoolean([vr["X.brake"]], [True])
        for _ in range(200):
            s.doStep(t, h)
            t += h
        assert s.getBoolean([vr["X.brake_engaged"], vr["Y.brake_engaged"]]) == [True, False]
        assert s.getFloat64([vr["X.omega"]])[0] == 0.0       # stopped and locked
        assert s.getFloat64([vr["X.tau_brake"]])[0] != 0.0
        s.setBoolean([vr["X.brake"]], [False])
        s.doStep(t, h)
        assert s.getBoolean([vr["X.brake_engaged"]]) == [False]
        assert s.getFloat64([vr["X.tau_brake"]])[0] == 0.0
        assert s.getFloat64([vr["X.omega"]])[0] > 0.0
    finally:
        s.terminate()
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
