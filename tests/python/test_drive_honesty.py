"""The emulated drive stays honest without a SYNC-driven master (issue 24), checked by python
`canopen` as an independent master against a running plant in realtime:

- the actual position 0x6064 read by SDO follows the moving axis without any SYNC, and a TPDO
  remapped to 0x6064 with transmission type 255 is sent on change, no faster than its inhibit
  time;
- NMT Pre-operational to an enabled drive faults it with EMCY 0x8100, 0x1001 and 0x1003 set;
  NMT Stopped records the fault at once but sends its EMCY only when the node leaves Stopped;
- 0x1014 (COB-ID EMCY) reads 0x80 + node id, refuses a CAN id change while valid, and moves or
  silences the EMCY;
- every generated EDS is a strict INI file (Python's configparser, strict=True) whose
  ParameterNames carry no `=`, and python canopen imports each of them.
"""

import configparser
import signal
import subprocess
import threading
import time
from types import SimpleNamespace

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

GROUP = "239.74.163.2"
NODE = 1
VALUE_RANGE = 0x06090030
TPDO2_COB = 0x280 + NODE
EMCY_NMT = 0x8100


@pytest.fixture(scope="module")
def eds_dir(plant_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("eds")
    res = subprocess.run([plant_bin, "--write-eds", str(out)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture
def drive(plant_bin, eds_dir, udp_port, spawn):
    """python canopen master with node 1 and a realtime plant that nobody sends SYNC to."""
    network = canopen.Network()
    node = network.add_node(NODE, str(eds_dir / "eulrr-drive.eds"))
    frames = {}
    lock = threading.Lock()

    def watch(can_id):
        frames.setdefault(can_id, [])

        def record(cob_id, data, timestamp):
            with lock:
                frames[cob_id].append((time.monotonic(), bytes(data)))

        network.subscribe(can_id, record)

    for can_id in (0x080 + NODE, 0x095, TPDO2_COB, 0x700 + NODE):
        watch(can_id)

    def seen(can_id):
        with lock:
            return list(frames[can_id])

    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)
    try:
        argv = [plant_bin, "--bus", f"udp://{GROUP}:{udp_port}", "--mode", "realtime"]
        argv += ["--idle-exit-s", "10", "--rt-priority", "0", "--http", "off"]
        plant = spawn(argv, "plant")
        deadline = time.monotonic() + 10
        while not seen(0x700 + NODE) and time.monotonic() < deadline:
            time.sleep(0.005)
        assert seen(0x700 + NODE), f"no boot-up; plant stderr: {plant.stderr()!r}"
        yield SimpleNamespace(network=network, node=node, plant=plant, seen=seen)
        assert plant.alive(), f"plant died: {plant.stderr()!r}"
        assert plant.signal(signal.SIGTERM, timeout=10) == 0, plant.stderr()
    finally:
        network.disconnect()


def enable_cst(node, torque):
    """Operation enabled in CST by SDO alone (no SYNC, no RPDO), `torque` in 0x6071 units."""
    node.sdo[0x6060].raw = 10
    node.sdo[0x6071].raw = torque
    for cw in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = cw
    deadline = time.monotonic() + 2
    while node.sdo[0x6041].raw & 0x6F != 0x27 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert node.sdo[0x6041].raw & 0x6F == 0x27, hex(node.sdo[0x6041].raw)


def emcy_codes(frames):
    return [int.from_bytes(d[0:2], "little") for _, d in frames]


def test_position_moves_by_sdo_and_type_255_tpdo_without_sync(drive):
    node = drive.node
    # TPDO2: 0x6064 only, transmission type 255, inhibit time 10 ms (100 x 100 us), then valid.
    node.sdo[0x1801][1].raw = 0x8000_0000 | TPDO2_COB
    node.sdo[0x1A01][0].raw = 0
    node.sdo[0x1A01][1].raw = 0x6064_0020
    node.sdo[0x1A01][0].raw = 1
    node.sdo[0x1801][2].raw = 255
    node.sdo[0x1801][3].raw = 100
    node.sdo[0x1801][1].raw = TPDO2_COB
    node.nmt.state = "OPERATIONAL"
    enable_cst(node, 800)
    positions = []
    t_end = time.monotonic() + 0.4
    while time.monotonic() < t_end:
        positions.append(node.sdo[0x6064].raw)
        time.sleep(0.02)
    node.sdo[0x6040].raw = 0x00  # disable voltage: brake, torque off
    moved = max(positions) - min(positions)
    assert moved > 1000, f"0x6064 by SDO moved {moved} counts: {positions}"
    assert len(set(positions)) > len(positions) // 2, f"0x6064 frozen: {positions}"
    tpdos = [(t, int.from_bytes(d[0:4], "little", signed=True)) for t, d in drive.seen(TPDO2_COB)]
    assert len(tpdos) >= 10, f"{len(tpdos)} type-255 TPDOs while the axis moved"
    values = [v for _, v in tpdos]
    assert all(a != b for a, b in zip(values, values[1:])), "a TPDO without a change"
    gaps = [b - a for (a, _), (b, _) in zip(tpdos, tpdos[1:])]
    # The inhibit time is kept by the plant; python's receive timestamps jitter by a few ms.
    assert sorted(gaps)[len(gaps) // 2] >= 0.009, f"median gap {sorted(gaps)[len(gaps) // 2]} s"
    assert max(values) - min(values) > 1000


def test_nmt_pre_operational_faults_with_emcy_error_register_and_history(drive):
    node = drive.node
    node.nmt.state = "OPERATIONAL"
    enable_cst(node, 0)
    before = len(drive.seen(0x080 + NODE))
    node.nmt.state = "PRE-OPERATIONAL"
    deadline = time.monotonic() + 2
    while len(drive.seen(0x080 + NODE)) == before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert EMCY_NMT in emcy_codes(drive.seen(0x080 + NODE)[before:])
    assert node.sdo[0x603F].raw == EMCY_NMT
    deadline = time.monotonic() + 2
    while node.sdo[0x6041].raw & 0x4F != 0x08 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert node.sdo[0x6041].raw & 0x4F == 0x08, hex(node.sdo[0x6041].raw)  # fault
    assert node.sdo[0x1001].raw & 0x11 == 0x11
    assert node.sdo[0x1003][0].raw >= 1
    assert node.sdo[0x1003][1].raw & 0xFFFF == EMCY_NMT


def test_nmt_stopped_fault_emcy_waits_until_stopped_is_left(drive):
    node = drive.node
    node.nmt.state = "OPERATIONAL"
    enable_cst(node, 0)
    before = len(drive.seen(0x080 + NODE))
    node.nmt.state = "STOPPED"
    time.sleep(0.3)
    assert emcy_codes(drive.seen(0x080 + NODE)[before:]) == [], "EMCY sent in Stopped"
    node.nmt.state = "PRE-OPERATIONAL"
    deadline = time.monotonic() + 2
    while len(drive.seen(0x080 + NODE)) == before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emcy_codes(drive.seen(0x080 + NODE)[before:]) == [EMCY_NMT]
    assert node.sdo[0x1001].raw & 0x11 == 0x11
    assert node.sdo[0x1003][1].raw & 0xFFFF == EMCY_NMT


def test_emcy_cob_id_0x1014_read_write(drive):
    node = drive.node
    assert node.sdo[0x1014].raw == 0x80 + NODE
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[0x1014].raw = 0x95  # CAN id change while valid
    assert err.value.code == VALUE_RANGE
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[0x1014].raw = 0x8000_0701  # restricted id
    assert err.value.code == VALUE_RANGE
    node.sdo[0x1014].raw = 0x8000_0095
    node.sdo[0x1014].raw = 0x95
    assert node.sdo[0x1014].raw == 0x95
    node.nmt.state = "OPERATIONAL"
    enable_cst(node, 0)
    node.nmt.state = "PRE-OPERATIONAL"
    deadline = time.monotonic() + 2
    while not drive.seen(0x095) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emcy_codes(drive.seen(0x095)) == [EMCY_NMT]
    assert drive.seen(0x080 + NODE) == []


def test_every_eds_is_strict_ini_without_equals_in_names(eds_dir):
    files = sorted(eds_dir.glob("*.eds"))
    assert len(files) == 6, files
    for path in files:
        ini = configparser.ConfigParser(strict=True, interpolation=None, delimiters=("=",))
        ini.optionxform = str
        ini.read_string(path.read_text(), source=str(path))
        names = [(s, ini[s]["ParameterName"]) for s in ini.sections() if "ParameterName" in ini[s]]
        assert len(names) > 50, (path.name, len(names))
        bad = [(s, n) for s, n in names if "=" in n]
        assert not bad, (path.name, bad)
        raw_names = [line for line in path.read_text().splitlines() if line.startswith("ParameterName=")]
        assert all(line.count("=") == 1 for line in raw_names), path.name
        node = None if "node" in path.stem else (NODE if "drive" in path.stem else 0x10)
        od = canopen.import_od(str(path), node)
        assert 0x1014 in od, path.name
