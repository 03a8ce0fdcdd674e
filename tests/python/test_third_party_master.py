"""The emulated drives driven by a third-party CANopen master: python canopen 2.4.1 and python-can,
no target-rt anywhere. What a user of a real CiA 402 drive expects: enabling by SDO alone, the
BaseNode402 state machine with a quick stop that ramps, event-driven TPDOs with inhibit time,
master supervision by heartbeat with the 0x6007 reaction, PDO mapping rules, and a plant that can
wait for its master as long as it likes. Every claim about motion is checked in the plant's
ground truth (`--truth`), which no real rig can give.
"""

import csv
import math
import signal
import threading
import time
from types import SimpleNamespace

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

GROUP = "239.74.163.2"
# Drive units (rig_profile / DriveParams defaults): encoder counts per motor revolution, gear.
CPR = 10_000
GEAR = 60.0
COUNTS_PER_JOINT_RAD = CPR * GEAR / (2 * math.pi)
MASTER_NODE = 0x7F

SW_STATE = {  # (mask, value) of CiA 402 states
    "SWITCH ON DISABLED": (0x4F, 0x40),
    "READY TO SWITCH ON": (0x6F, 0x21),
    "SWITCHED ON": (0x6F, 0x23),
    "OPERATION ENABLED": (0x6F, 0x27),
    "QUICK STOP ACTIVE": (0x6F, 0x07),
    "FAULT": (0x4F, 0x08),
}


def in_state(sw, name):
    mask, value = SW_STATE[name]
    return int(sw) & mask == value


def abort_code(fn):
    with pytest.raises(SdoAbortedError) as err:
        fn()
    return err.value.code


def read_truth(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    return {name: [float(r[i]) for r in body if len(r) == len(header)] for i, name in enumerate(header)}


@pytest.fixture(scope="module")
def eds_path(plant_bin, tmp_path_factory):
    import subprocess

    out = tmp_path_factory.mktemp("eds3p")
    res = subprocess.run([plant_bin, "--write-eds", str(out)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    path = out / "eulrr-drive.eds"
    assert path.is_file(), list(out.iterdir())
    return str(path)


@pytest.fixture
def bench(plant_bin, udp_port, spawn, tmp_path):
    """A python canopen network listening on a private bus, and a realtime plant on it writing its
    truth. `finish()` stops the plant (SIGTERM) and returns the truth columns."""
    network = canopen.Network()
    frames = {}
    lock = threading.Lock()

    def record(cob_id, data, timestamp):
        with lock:
            frames.setdefault(cob_id, []).append((time.monotonic(), bytes(data)))

    for can_id in (0x081, 0x082, 0x181, 0x281, 0x701, 0x702, 0x710):
        network.subscribe(can_id, record)

    def seen(can_id):
        with lock:
            return list(frames.get(can_id, []))

    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)
    truth = tmp_path / "truth.csv"
    plant = spawn(
        [plant_bin, "--bus", f"udp://{GROUP}:{udp_port}", "--mode", "realtime", "--idle-exit-s", "30",
         "--rt-priority", "0", "--http", "off", "--truth", str(truth)],
        "plant",
    )
    deadline = time.monotonic() + 10
    while not all(seen(i) for i in (0x701, 0x702)) and time.monotonic() < deadline:
        time.sleep(0.005)
    assert seen(0x701) and seen(0x702), f"no boot-up; plant stderr: {plant.stderr()!r}"

    def finish():
        assert plant.alive(), f"plant died: {plant.stderr()!r}"
        code = plant.signal(signal.SIGTERM, timeout=10)
        assert code == 0, plant.stderr()
        return read_truth(truth)

    try:
        yield SimpleNamespace(network=network, plant=plant, seen=seen, finish=finish)
    finally:
        network.disconnect()


def wait_sw(node, name, timeout=1.0):
    deadline = time.monotonic() + timeout
    sw = None
    while time.monotonic() < deadline:
        sw = node.sdo[0x6041].raw
        if in_state(sw, name):
            return sw
        time.sleep(0.002)
    pytest.fail(f"statusword {sw:#06x} never showed {name} within {timeout} s")


def sdo_enable(node, mode=9):
    node.sdo[0x6060].raw = mode
    for cw, state in ((0x06, "READY TO SWITCH ON"), (0x07, "SWITCHED ON"), (0x0F, "OPERATION ENABLED")):
        node.sdo[0x6040].raw = cw
        wait_sw(node, state)


def test_sdo_only_enable_walk(bench, eds_path):
    """Controlword and mode written by SDO alone move the state machine; 0x6041 / 0x6061 follow, and
    the holding brake is released only once enabled (statusword bit 12 after the release delay)."""
    node = bench.network.add_node(1, eds_path)
    node.nmt.state = "OPERATIONAL"
    assert in_state(node.sdo[0x6041].raw, "SWITCH ON DISABLED")
    node.sdo[0x60FF].raw = 0
    sdo_enable(node, mode=9)
    assert node.sdo[0x6061].raw == 9
    deadline = time.monotonic() + 1.0
    while not node.sdo[0x6041].raw & (1 << 12):
        assert time.monotonic() < deadline, "bit 12 (follows the command) never set"
        time.sleep(0.005)
    t_enabled = time.monotonic()
    time.sleep(0.2)
    # Disable voltage by SDO: back to switch on disabled, brake engaged again.
    node.sdo[0x6040].raw = 0x00
    wait_sw(node, "SWITCH ON DISABLED")
    assert not node.sdo[0x6041].raw & (1 << 12)
    time.sleep(0.1)
    assert time.monotonic() - t_enabled > 0.2
    t = bench.finish()
    brake = t["x.brake_engaged"]
    sw = t["x.statusword"]
    enabled = [i for i, s in enumerate(sw) if in_state(s, "OPERATION ENABLED")]
    assert enabled, "the truth never saw operation enabled"
    assert brake[0] == 1.0, "brake must be engaged at power-on"
    assert 0.0 in brake[enabled[0]:enabled[-1] + 1], "brake never released while enabled"
    assert brake[-1] == 1.0, "brake must be engaged again after the disable"


def test_basenode402_quick_stop_ramps(bench, eds_path):
    """BaseNode402 over PDOs with SYNC from python (5 ms): enable in CSV, move, quick stop. The drive
    shows QUICK STOP ACTIVE and the truth shows the velocity ramp at the configured 0x6085."""
    network = bench.network
    node = canopen.BaseNode402(1, eds_path)
    network.add_node(node)
    decel_joint = 2.0  # rad/s^2 at the joint
    node.sdo[0x605A].raw = 6  # quick stop ramp, stay in QUICK STOP ACTIVE
    node.sdo[0x6085].raw = int(decel_joint * COUNTS_PER_JOINT_RAD)
    node.sdo[0x6060].raw = 9
    node.nmt.state = "PRE-OPERATIONAL"
    node.setup_402_state_machine()
    node.rpdo[1]["Controlword"].raw = 0x00
    node.rpdo[1]["Target torque"].raw = 0
    node.rpdo[1]["Modes of operation"].raw = 9
    node.rpdo[2]["Target position"].raw = 0
    node.rpdo[2]["Target velocity"].raw = 0
    node.nmt.state = "OPERATIONAL"
    network.sync.start(0.005)
    node.rpdo[1].start(0.005)
    node.rpdo[2].start(0.005)
    try:
        node.state = "OPERATION ENABLED"
        time.sleep(0.2)  # brake release delay
        v_joint = 0.3
        node.rpdo[2]["Target velocity"].raw = int(v_joint * COUNTS_PER_JOINT_RAD)
        time.sleep(0.4)
        node.state = "QUICK STOP ACTIVE"
        assert node.state == "QUICK STOP ACTIVE"
        time.sleep(0.5)
        assert in_state(node.sdo[0x6041].raw, "QUICK STOP ACTIVE"), "code 6 stays in quick stop active"
        node.rpdo[2]["Target velocity"].raw = 0
        node.state = "SWITCH ON DISABLED"
    finally:
        node.rpdo[1].stop()
        node.rpdo[2].stop()
        network.sync.stop()
    t = bench.finish()
    sw, omega, ts = t["x.statusword"], t["x.omega"], t["t_s"]
    qs = [i for i, s in enumerate(sw) if in_state(s, "QUICK STOP ACTIVE")]
    assert qs, "the truth never saw quick stop active"
    i0 = qs[0]
    w0 = abs(omega[i0])
    assert w0 > 0.2, f"the axis was not moving at the quick stop: {omega[i0]} rad/s"
    # Rest: |omega| below 1 % of the start speed.
    i_rest = next(i for i in range(i0, len(omega)) if abs(omega[i]) < 0.01 * w0)
    ramp_s = ts[i_rest] - ts[i0]
    expected = w0 / decel_joint
    assert 0.7 * expected <= ramp_s <= 1.3 * expected + 0.01, (ramp_s, expected)
    # A ramp, not a cut: halfway through the ramp time the speed is about half.
    i_half = next(i for i in range(i0, len(ts)) if ts[i] - ts[i0] >= expected / 2)
    assert 0.3 * w0 < abs(omega[i_half]) < 0.7 * w0, (omega[i_half], w0)


def test_event_driven_tpdo_with_inhibit_time(bench, eds_path):
    """TPDO2 remapped by SDO to the statusword, transmission type 255 with a 10 ms inhibit time:
    sent on every change, never faster than the inhibit time, the last change never lost; with an
    event timer it is also sent periodically without changes."""
    node = bench.network.add_node(1, eds_path)
    node.sdo[0x1801][1].raw = 0x80000281  # invalid while configuring
    node.sdo[0x1A01][0].raw = 0
    node.sdo[0x1A01][1].raw = 0x60410010
    node.sdo[0x1A01][0].raw = 1
    node.sdo[0x1801][2].raw = 255
    node.sdo[0x1801][3].raw = 100  # 100 x 100 us = 10 ms
    node.sdo[0x1801][5].raw = 0
    node.sdo[0x1801][1].raw = 0x00000281
    node.nmt.state = "OPERATIONAL"
    time.sleep(0.05)
    t0 = time.monotonic()
    for k in range(20):
        node.sdo[0x6040].raw = 0x06 if k % 2 == 0 else 0x00
        time.sleep(0.003)  # about 80 ms of changes, faster than the inhibit time allows
    final = node.sdo[0x6041].raw
    time.sleep(0.1)
    frames = [(t, d) for t, d in bench.seen(0x281) if t >= t0]
    assert len(frames) >= 3, frames
    gaps = [b[0] - a[0] for a, b in zip(frames, frames[1:])]
    # Arrival times in python carry scheduling jitter of a few ms.
    assert min(gaps) >= 0.008, gaps
    assert len(frames) < 20, "inhibit time did not hold back any change"
    assert int.from_bytes(frames[-1][1][:2], "little") == final, "the last change was lost"
    # Event timer 50 ms: periodic without changes.
    node.sdo[0x1801][5].raw = 50
    t1 = time.monotonic()
    time.sleep(0.4)
    stamps = [t for t, _ in bench.seen(0x281) if t >= t1]
    assert 5 <= len(stamps) <= 10, stamps
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    assert 0.04 <= gaps[len(gaps) // 2] <= 0.06, gaps
    bench.finish()


def test_heartbeat_consumer_timeout_reacts_with_0x6007(bench, eds_path):
    """The master's heartbeat (node 0x7F, 20 ms) is consumed with 60 ms; when it stops, the drive
    sends EMCY 0x8130 within the consumer time plus one cycle, sets 0x1001 bit 4 and 0x1003, and
    applies 0x6007 = quick stop: in the truth the torque goes to zero and the brake engages."""
    network = bench.network
    node = network.add_node(1, eds_path)
    node.sdo[0x6007].raw = 3
    node.sdo[0x605A].raw = 2
    node.sdo[0x1016][1].raw = (MASTER_NODE << 16) | 60
    sent = []
    stop = threading.Event()

    def heartbeat():
        while not stop.is_set():
            network.send_message(0x700 + MASTER_NODE, b"\x05")
            sent.append(time.monotonic())
            time.sleep(0.02)

    th = threading.Thread(target=heartbeat, daemon=True)
    th.start()
    try:
        node.nmt.state = "OPERATIONAL"
        node.sdo[0x60FF].raw = 0
        sdo_enable(node, mode=9)
        time.sleep(0.3)
        assert not [d for _, d in bench.seen(0x081) if d[:2] == b"\x30\x81"], "EMCY while heartbeats run"
    finally:
        stop.set()
        th.join()
    t_last = sent[-1]
    deadline = time.monotonic() + 1.0
    emcy = []
    while not emcy and time.monotonic() < deadline:
        emcy = [(t, d) for t, d in bench.seen(0x081) if t > t_last and d[:2] == b"\x30\x81"]
        time.sleep(0.001)
    assert emcy, f"no EMCY 0x8130 after the heartbeat stopped: {bench.seen(0x081)}"
    delay = emcy[0][0] - t_last
    # Consumer time 60 ms + one 1 ms plant tick; python's own scheduling adds a few ms.
    assert 0.055 <= delay <= 0.061 + 0.010, delay
    assert node.sdo[0x1001].raw & 0x10, "error register bit 4 (communication)"
    assert node.sdo[0x1003][1].raw & 0xFFFF == 0x8130
    wait_sw(node, "SWITCH ON DISABLED", timeout=1.0)
    time.sleep(0.3)
    t = bench.finish()
    sw, cur, brake = t["x.statusword"], t["x.target_current_a"], t["x.brake_engaged"]
    enabled = [i for i, s in enumerate(sw) if in_state(s, "OPERATION ENABLED")]
    assert enabled
    after = range(enabled[-1] + 1, len(sw))
    assert all(not in_state(sw[i], "OPERATION ENABLED") for i in after)
    assert cur[-1] == 0.0 and brake[-1] == 1.0, (cur[-1], brake[-1])
    # No second enable afterwards: the drive does not resume on its own.
    assert not any(in_state(sw[i], "OPERATION ENABLED") for i in after)


def test_pdo_mapping_rules(bench, eds_path):
    """Remapping a valid PDO is refused; reserved transmission types refused; an entry whose length
    does not match its object refused; the correct CiA 301 sequence works."""
    node = bench.network.add_node(1, eds_path)
    entry = (0x60640020).to_bytes(4, "little")
    # TPDO1 is valid: its mapping cannot change.
    code = abort_code(lambda: node.sdo.download(0x1A00, 1, entry))
    assert code in (0x06010000, 0x06040043, 0x08000022), hex(code)
    code = abort_code(lambda: node.sdo.download(0x1A00, 0, b"\x00"))
    assert code in (0x06010000, 0x06040043, 0x08000022), hex(code)
    # Reserved transmission type.
    assert abort_code(lambda: node.sdo.download(0x1800, 2, bytes([245]))) == 0x06090030
    # Invalid PDO, sub0 = 0, then a 32-bit entry for the 16-bit statusword: refused.
    node.sdo[0x1801][1].raw = 0x80000281
    node.sdo[0x1A01][0].raw = 0
    code = abort_code(lambda: node.sdo.download(0x1A01, 1, (0x60410020).to_bytes(4, "little")))
    assert code in (0x06040043, 0x06040041, 0x06070010), hex(code)
    # An object that does not exist.
    assert abort_code(lambda: node.sdo.download(0x1A01, 1, (0x2FFF0010).to_bytes(4, "little"))) in (
        0x06020000,
        0x06040041,
    )
    # Too many bits: 3 x 32 bits.
    for i, obj in enumerate((0x60640020, 0x606C0020, 0x607A0020), start=1):
        node.sdo[0x1A01][i].raw = obj
    assert abort_code(lambda: node.sdo.download(0x1A01, 0, b"\x03")) == 0x06040042
    # The correct sequence works and the node stays healthy.
    node.sdo[0x1A01][0].raw = 2
    node.sdo[0x1801][1].raw = 0x00000281
    assert node.sdo[0x1A01][0].raw == 2
    assert node.sdo[0x1000].raw == 0x00020192
    bench.finish()


def test_plant_started_long_before_any_master_does_not_fault(bench, eds_path):
    """Nobody talks to the plant for 5 s: no drive faults, no error, and the brakes hold the arm."""
    time.sleep(5.0)
    for node_id in (1, 2):
        node = bench.network.add_node(node_id, eds_path)
        sw = node.sdo[0x6041].raw
        assert in_state(sw, "SWITCH ON DISABLED"), f"node {node_id}: {sw:#06x}"
        assert node.sdo[0x1001].raw == 0, f"node {node_id} error register"
    assert not bench.seen(0x081) and not bench.seen(0x082), "EMCY from an idle plant"
    t = bench.finish()
    for axis in ("x", "y"):
        theta = t[f"{axis}.theta"]
        assert max(theta) - min(theta) < 1e-4, f"{axis} moved {max(theta) - min(theta)} rad"
        assert set(t[f"{axis}.brake_engaged"]) == {1.0}
