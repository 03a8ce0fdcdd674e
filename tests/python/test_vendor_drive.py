"""target-rt against drives it was not written for: the independent vendor-style emulation in
vendor_drive.py (python canopen LocalNode, standard objects, vendor default mappings). target-rt
must map the PDOs itself after its reset communication, take the units from the drive, set up
SYNC, and either run with tracking comparable to plant-emulator's (lockstep about 8e-4 rad rms) or
refuse before enable with a message that names the node, the object and the code.
"""

import csv
import json

import canopen
import pytest

from vendor_drive import GROUP, Cia404Sensor, VendorDrive

# plant-emulator gives about 8e-4 rad rms in lockstep (tests/vcan/check.py); the vendor model
# is simpler (no friction model of the estimator's kind), so the same order is expected.
TRACKING_RMS_MAX = 0.005


def bus_url(port):
    return f"udp://{GROUP}:{port}"


@pytest.fixture
def rig(udp_port):
    """Starts vendor devices on the test's bus; stops them at teardown."""
    devices = []
    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)

    def start(*devs):
        for d in devs:
            d.connect(network)
            devices.append(d)
        return devs

    yield start
    for d in devices:
        d.close()
    network.disconnect()


def run_target(target_bin, spawn, tmp_path, port, *args, timeout=120):
    report = tmp_path / "report.json"
    capture = tmp_path / "capture.csv"
    child = spawn([target_bin, "--bus", bus_url(port), "--rt-priority", "0", "--http", "off",
                   "--report", report, "--capture", capture, *args], "target-rt")
    code = child.wait(timeout)
    rep = json.loads(report.read_text()) if report.exists() else None
    return code, rep, child


def read_capture(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    return {name: [float(r[i]) for r in body if len(r) == len(header)] for i, name in enumerate(header)}


def assert_ran(code, rep, child):
    assert code == 0, f"exit {code}: {child.stderr()}\n{child.stdout()}"
    assert rep["final_phase"] == "stopped" and rep["stop_reason"]["kind"] == "requested", rep
    assert rep["run_cycles"] > 1000, rep
    assert rep["tracking_error_rms"] < TRACKING_RMS_MAX, rep["tracking"]


def test_lockstep_vendor_drives_and_cia404_sensor(target_bin, spawn, tmp_path, udp_port, rig):
    x, y, s = rig(VendorDrive(1), VendorDrive(2), Cia404Sensor(0x10))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "4000", "--heartbeat-clock", "wall")
    assert_ran(code, rep, child)
    print("lockstep tracking rms", rep["tracking_error_rms"], rep["tracking"])
    # Units from the drive: 10 000 increments per motor revolution (0x608F), no factor group.
    u = rep["drives"][0]["units"]
    assert u["encoder_increments"] == 10_000 and u["rated_torque_mnm"] == 320, u
    # target-rt mapped TPDO1 itself (statusword, position, current) and RPDO1.
    assert x.get(0x1A00, 0) == 3 and x.get(0x1A00, 3) == 0x60780010
    assert x.get(0x1600, 0) == 3 and x.get(0x1400, 1) == 0x201
    assert x.get(0x1019) == 240 and x.get(0x1006) == 1000
    # The sensor: raw 0.1 N values and their scaled newtons, both in the capture.
    cap = read_capture(tmp_path / "capture.csv")
    run = [i for i, r in enumerate(cap["running"]) if r == 1.0]
    last = run[-1]
    assert cap["sensor.raw_fx"][last] == 123 and cap["sensor.raw_fy"][last] == -45
    assert cap["x.f_sensor"][last] == pytest.approx(12.3)
    assert cap["y.f_sensor"][last] == pytest.approx(-4.5)
    # The arm followed the reference inside the drive's own model as well.
    assert x.max_theta < 0.3 and y.max_theta < 0.3


def test_realtime_vendor_drives(target_bin, spawn, tmp_path, udp_port, rig):
    # 2 ms: three python devices under one GIL answer 1 ms SYNCs late too often on the shared
    # VM (measured: 8.8 % feedback loss at 1 ms, 3.2 % at 2 ms under load 12).
    x, y, s = rig(VendorDrive(1), VendorDrive(2), Cia404Sensor(0x10))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "realtime",
                                  "--duration", "3", "--period-us", "2000",
                                  "--set", "max_feedback_loss_rate=0.05",
                                  # python on a shared VM stalls now and then and answers the
                                  # SYNCs it missed in a burst: counted, not a second device.
                                  "--set", "intruder_duplicate=warn",
                                  # The shared 2-core VM wakes up to ~10 ms late under load (as
                                  # tests/tests/two_process.rs allows for plant-emulator).
                                  "--set", "feedback_loss_cycles=50",
                                  "--set", "stall_budget_periods=50",
                                  "--set", "max_consecutive_overruns=0")
    assert_ran(code, rep, child)
    print("realtime tracking rms", rep["tracking_error_rms"], "feedback loss",
          rep["feedback_loss_rate"], "(shared, loaded VM)")


def test_user_position_units(target_bin, spawn, tmp_path, udp_port, rig):
    x, y = rig(VendorDrive(1, user_units=True), VendorDrive(2, user_units=True))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "3000", "--heartbeat-clock", "wall",
                                  "--sensor-node", "none")
    assert_ran(code, rep, child)
    u = rep["drives"][0]["units"]
    assert u["gear_ratio"] == [60, 1] and u["feed_constant"] == [3600, 1], u
    # One unit = 0.1 degree of the joint = 60 / 3600 motor revolutions.
    assert u["motor_rad_per_unit"] == pytest.approx(2 * 3.141592653589793 * 60 / 3600)
    assert x.max_theta < 0.3


def test_warning_emcy_after_enable_is_logged_not_a_fault(target_bin, spawn, tmp_path, udp_port,
                                                          rig):
    x, y = rig(VendorDrive(1, warning_emcy_after_s=0.005), VendorDrive(2))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "2000", "--heartbeat-clock", "wall",
                                  "--sensor-node", "none")
    assert_ran(code, rep, child)
    assert x.warned
    w = " ".join(rep["warnings"])
    assert "node 1: EMCY 0x3220" in w and "is a warning" in w, w
    assert "node 1: statusword warning (0x6041 bit 7) set 1 time(s)" in w, w


def test_slow_enable_is_refused_by_default_and_runs_with_a_longer_timeout(
        target_bin, spawn, tmp_path, udp_port, rig):
    rig(VendorDrive(1, enable_delay_s=2.5), VendorDrive(2, enable_delay_s=2.5))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "4000", "--heartbeat-clock", "wall",
                                  "--sensor-node", "none")
    assert code != 0
    assert rep["stop_reason"]["kind"] == "enable_timeout" and not rep["reached_run"], rep
    assert "did not reach OPERATION ENABLED" in rep["stop_message"]
    assert "--enable-timeout-ms" in rep["stop_message"]
    (tmp_path / "report.json").unlink()
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "4000", "--heartbeat-clock", "wall",
                                  "--sensor-node", "none", "--enable-timeout-ms", "4000")
    assert_ran(code, rep, child)


@pytest.mark.parametrize("counter", ["240", "0"])
def test_strict_sync_consumer(target_bin, spawn, tmp_path, udp_port, rig, counter):
    x, y = rig(VendorDrive(1, strict_sync=True), VendorDrive(2, strict_sync=True))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "2000", "--heartbeat-clock", "wall",
                                  "--sensor-node", "none", "--sync-counter", counter)
    assert_ran(code, rep, child)
    assert x.get(0x1019) == int(counter)
    assert x.sync_dropped == 0


def test_missing_rated_torque_is_refused_before_enable(target_bin, spawn, tmp_path, udp_port, rig):
    x = VendorDrive(1)
    del x.od[0x6076]
    rig(x, VendorDrive(2))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "500", "--sensor-node", "none")
    assert code != 0 and not rep["reached_run"]
    assert rep["stop_reason"]["kind"] == "unknown_scaling", rep
    assert "node 1: object 0x6076:00 (motor rated torque) is missing" in rep["stop_message"]
    assert 0x27 not in x.states
    # With the fallback from a profile file it runs.
    profile = tmp_path / "drive.json"
    profile.write_text(json.dumps({"drive": {"rated_torque_mnm": 320}}))
    (tmp_path / "report.json").unlink()
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "2000", "--sensor-node", "none",
                                  "--heartbeat-clock", "wall", "--drive-profile", profile)
    assert_ran(code, rep, child)
    assert any("0x6076" in w for w in rep["warnings"]), rep["warnings"]


def test_refused_mapping_names_node_object_and_abort(target_bin, spawn, tmp_path, udp_port, rig):
    # A profile asking to map an object the drive does not have.
    rig(VendorDrive(1), VendorDrive(2))
    profile = tmp_path / "drive.json"
    profile.write_text(json.dumps({"drive": {"tpdo1": ["6041:00:16", "6064:00:32", "2345:00:16"]}}))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "500", "--sensor-node", "none",
                                  "--drive-profile", profile)
    assert code != 0 and not rep["reached_run"]
    msg = rep["stop_message"]
    assert "node 1: SDO transfer of object 0x1A00:03 failed with abort 0x06020000" in msg, msg
    # Both drives refused it: the second is named too.
    assert any("node 2" in w and "0x1A00:03" in w for w in rep["warnings"]), rep["warnings"]
    assert "reason SdoFailed" in child.stderr()


def test_sensor_elsewhere_with_other_decimal_digits(target_bin, spawn, tmp_path, udp_port, rig):
    # Node 0x11, 0.01 N per unit (0x6132 = 2): read as such, not 10x off.
    rig(VendorDrive(1), VendorDrive(2), Cia404Sensor(0x11, digits=2))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "1500", "--heartbeat-clock", "wall",
                                  "--sensor-node", "0x11")
    assert_ran(code, rep, child)
    cap = read_capture(tmp_path / "capture.csv")
    assert cap["sensor.raw_fx"][-1] == 1230
    assert cap["x.f_sensor"][-1] == pytest.approx(12.3)
    # Without a sensor on the bus where one is expected: named at boot-up.
    (tmp_path / "report.json").unlink()
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "1500", "--boot-timeout-ms", "500")
    assert code != 0 and rep["stop_reason"] == {"kind": "boot_timeout", "missing_node": 16}


def test_wall_clock_heartbeats_on_the_cycle_clock_are_named(target_bin, spawn, tmp_path,
                                                            udp_port, rig):
    # Lockstep runs faster than the wall clock: a real drive's heartbeats (wall clock) look
    # too slow on the cycle's time base. Without --heartbeat-clock wall that is named, with
    # the flag to use, instead of a lost node. 100 ms per lockstep cycle makes the cycle clock
    # outrun the heartbeats (every 100 ms of wall time, 300 ms
    # timeout: 3 cycles) at any rate above 30 cycles/s, so even a slow host judges (no
    # run-time skip); the 3000 cycles bound the run if it did not.
    rig(VendorDrive(1), VendorDrive(2))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--period-us", "100000", "--cycles", "3000",
                                  "--sensor-node", "none")
    assert code != 0 and rep is not None, (code, child.stderr())
    assert rep["stop_reason"]["kind"] == "config_mismatch", rep["stop_reason"]
    assert "--heartbeat-clock wall" in rep["stop_message"], rep["stop_message"]


def commissioned(drive):
    """A drive whose stored configuration (what reset communication restores) already has
    RPDO1 = controlword, target torque, mode and a synchronous TPDO1 = statusword + position."""
    n = drive.node_id
    drive.od[0x1400][1].default = 0x200 + n
    drive.od[0x1400][2].default = 1
    for sub, v in ((1, 0x60400010), (2, 0x60710010), (3, 0x60600008)):
        drive.od[0x1600][sub].default = v
    drive.od[0x1600][0].default = 3
    drive.od[0x1800][2].default = 1
    return drive


def test_mapping_read_back_instead_of_written(target_bin, spawn, tmp_path, udp_port, rig):
    profile = tmp_path / "drive.json"
    profile.write_text(json.dumps({"drive": {"write_pdos": False}}))
    # Vendor defaults (RPDO1 disabled): refused before enable, naming why.
    rig(VendorDrive(1), VendorDrive(2))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "500", "--sensor-node", "none",
                                  "--drive-profile", profile)
    assert code != 0 and not rep["reached_run"]
    assert rep["stop_message"].startswith(
        "node 1: PDO mapping 0x1400: RPDO1 is disabled (COB-ID 0x1400:01 bit 31)"), rep


def test_commissioned_drive_decoded_by_its_own_6_byte_mapping(target_bin, spawn, tmp_path,
                                                               udp_port, rig):
    profile = tmp_path / "drive.json"
    profile.write_text(json.dumps({"drive": {"write_pdos": False}}))
    x, y = rig(commissioned(VendorDrive(1)), commissioned(VendorDrive(2)))
    code, rep, child = run_target(target_bin, spawn, tmp_path, udp_port, "--mode", "lockstep",
                                  "--cycles", "2000", "--sensor-node", "none",
                                  "--heartbeat-clock", "wall", "--drive-profile", profile)
    assert_ran(code, rep, child)
    # Nothing was mapped by target-rt: TPDO1 is still the drive's statusword + position.
    assert x.get(0x1A00, 0) == 2
    cap = read_capture(tmp_path / "capture.csv")
    assert all(c == 0.0 for c in cap["x.current_a"])  # 0x6078 not mapped: no current
