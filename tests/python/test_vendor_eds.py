"""Vendor drives emulated from their own EDS (`plant-emulator --node ID=FILE.eds`, issue 28).

python canopen's `import_od` of the same file is the oracle: every object it reads with a
default uploads as exactly that default, and a mode of operation the file does not claim is
refused. The files are the vendors' (RIG_EDS_DIR, default ../shared/data/eds beside the repo).
"""

import contextlib
import os
import pathlib
import signal
import threading
import time

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from conftest import REPO

GROUP = "239.74.163.2"
NODE = 32
EDS_DIR = pathlib.Path(os.environ.get("RIG_EDS_DIR", REPO.parent / "shared" / "data" / "eds"))
FILES = sorted(EDS_DIR.glob("*.eds"))
QUIRKS = REPO / "plant-emulator" / "quirks"
# What the plant claims when a file states no modes at all (plant-emulator/src/eds_node.rs).
DEFAULT_SUPPORTED_MODES = 0x3A5
# Actual values the emulated axis writes (statusword, positions, velocity): live, not defaults.
LIVE = {0x6041, 0x6063, 0x6064, 0x606C}
MODE_BITS = {1: 0, 2: 1, 3: 2, 4: 3, 6: 5, 7: 6, 8: 7, 9: 8, 10: 9, 11: 10}


def file_claims(path):
    """0x6502 as the plant derives it from the file (test_unclaimed_modes_are_refused checks
    that the node serves exactly this)."""
    od = canopen.import_od(str(path), NODE)
    claimed = od[0x6502].default if 0x6502 in od else None
    return DEFAULT_SUPPORTED_MODES if claimed is None else int(claimed)


def claiming(mode):
    """The files that claim `mode`: a mode test runs on those only (chosen when the tests are
    collected, not skipped at run time)."""
    return [p for p in FILES if file_claims(p) & (1 << MODE_BITS[mode])]


HOMING_FILES = claiming(6)
TORQUE_FILES = claiming(4)


def test_the_five_vendor_files_are_there():
    assert len(FILES) == 5, f"expected the five vendor EDS files in {EDS_DIR} (set RIG_EDS_DIR)"


@contextlib.contextmanager
def started(eds, plant_bin, udp_port, spawn, profile=None):
    """The plant with `eds` as node NODE (and its quirk profile), a RemoteNode for it."""
    network = canopen.Network()
    node = canopen.RemoteNode(NODE, str(eds))
    # A shared, busy machine: the plant may answer late (python canopen's default is 0.3 s).
    node.sdo.RESPONSE_TIMEOUT = 2.0
    network.add_node(node)
    booted = threading.Event()
    network.subscribe(0x700 + NODE, lambda cob, data, ts: booted.set() if bytes(data) == b"\x00" else None)
    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)
    spec = f"{NODE}={eds}" + (f",profile={profile}" if profile else "")
    try:
        argv = [plant_bin, "--bus", f"udp://{GROUP}:{udp_port}", "--mode", "realtime", "--idle-exit-s", "10",
                "--rt-priority", "0", "--node", spec]
        plant = spawn(argv, "plant")
        assert booted.wait(10), f"no boot-up of node {NODE}: {plant.stderr()!r}"
        yield node, plant
        assert plant.alive(), f"plant died: {plant.stderr()!r}"
        assert plant.signal(signal.SIGTERM, timeout=10) == 0, plant.stderr()
    finally:
        network.disconnect()


@pytest.fixture
def vendor(request, plant_bin, udp_port, spawn):
    with started(request.param, plant_bin, udp_port, spawn) as v:
        yield v


@pytest.fixture
def quirky(request, plant_bin, udp_port, spawn):
    """param: (file name prefix, shipped profile in plant-emulator/quirks)."""
    prefix, profile = request.param
    eds = next(p for p in FILES if p.name.startswith(prefix))
    with started(eds, plant_bin, udp_port, spawn, QUIRKS / profile) as v:
        yield v


def variables(od):
    for obj in od.values():
        if obj.index < 0x1000:  # data types and DummyUsage entries
            continue
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            yield obj
        else:
            yield from obj.values()


@pytest.mark.parametrize("vendor", FILES, ids=[p.stem for p in FILES], indirect=True)
def test_every_object_uploads_its_eds_default(vendor):
    node, _ = vendor
    checked = 0
    for var in variables(node.object_dictionary):
        if not var.readable:
            continue
        if var.default is None or var.index in LIVE:
            continue
        got = node.sdo.upload(var.index, var.subindex)
        if var.data_type == canopen.objectdictionary.VISIBLE_STRING:
            assert got.decode("latin-1") == var.default, f"0x{var.index:04X}sub{var.subindex}"
        else:
            try:
                want = var.encode_raw(var.default)
            except (ValueError, OverflowError):
                # canopen 2.4.1 keeps a signed default written as its unsigned hex pattern
                # (Trinamic: INTEGER32 0x80000001) unsigned: the bytes are that pattern.
                size = len(got)
                assert var.data_type in canopen.objectdictionary.SIGNED_TYPES, var.name
                assert 0 <= var.default < 1 << (8 * size), var.name
                want = var.default.to_bytes(size, "little")
            assert got == want, f"0x{var.index:04X}sub{var.subindex} {var.name}: {got.hex()} != {want.hex()}"
        checked += 1
    assert checked > 100


@pytest.mark.parametrize("vendor", FILES, ids=[p.stem for p in FILES], indirect=True)
def test_unclaimed_modes_are_refused(vendor):
    node, _ = vendor
    claimed = node.object_dictionary[0x6502].default
    if claimed is None:
        claimed = DEFAULT_SUPPORTED_MODES
    assert node.sdo[0x6502].raw == claimed
    for mode, bit in MODE_BITS.items():
        if claimed & (1 << bit):
            node.sdo[0x6060].raw = mode
            assert node.sdo[0x6061].raw == mode
        else:
            with pytest.raises(SdoAbortedError) as err:
                node.sdo[0x6060].raw = mode
            assert err.value.code == 0x06090030, f"mode {mode}: {err.value.code:08X}"


def wait_for(fn, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if fn():
            return True
        time.sleep(0.01)
    return fn()


def i32(node, index):
    return node.sdo[index].raw


@pytest.mark.parametrize("vendor", FILES, ids=[p.stem for p in FILES], indirect=True)
def test_base_node_402_brings_up_moves_quick_stops_and_disables(vendor):
    """BaseNode402 with the vendor's EDS (over SDO) enables the drive, moves it in each claimed
    mode the plant emulates (PP, PV, CSV), quick stops and disables it."""
    remote, plant = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    claimed = node.sdo[0x6502].raw
    node.state = "SWITCH ON DISABLED"
    done = []
    for mode, name in ((1, "PROFILED POSITION"), (3, "PROFILED VELOCITY"), (9, "CYCLIC SYNCHRONOUS VELOCITY")):
        if not claimed & (1 << MODE_BITS[mode]):
            continue
        node.op_mode = name
        if mode == 1:
            node.sdo[0x6081].raw = 20000
            node.sdo[0x6083].raw = 30000
            if 0x6084 in node.object_dictionary:
                node.sdo[0x6084].raw = 30000
            node.state = "OPERATION ENABLED"
            start = i32(node, 0x6064)
            node.sdo[0x607A].raw = start + 40000
            node.controlword = 0x1F
            assert wait_for(lambda: node.statusword & (1 << 12)), "set-point acknowledge"
            node.controlword = 0x0F
            assert wait_for(lambda: node.statusword & (1 << 10), 10), f"target reached: {node.statusword:04X} at {i32(node, 0x6064)} from {start}, v {i32(node, 0x606C)}"
            assert abs(i32(node, 0x6064) - (start + 40000)) <= max(20, node.sdo[0x6067].raw if 0x6067 in node.object_dictionary and node.sdo[0x6067].raw < 1 << 31 else 20)
        else:
            node.sdo[0x6083].raw = 30000
            node.state = "OPERATION ENABLED"
            node.sdo[0x60FF].raw = 15000
            assert wait_for(lambda: abs(i32(node, 0x606C) - 15000) <= 300, 5), f"velocity {i32(node, 0x606C)}"
            node.sdo[0x60FF].raw = 0
            assert wait_for(lambda: abs(i32(node, 0x606C)) <= 300, 5)
        done.append(name)
        node.state = "SWITCH ON DISABLED"
    assert done, f"no emulated mode claimed (0x6502 = {claimed:08X})"
    # Quick stop from a motion: the drive stops and leaves operation enabled.
    node.state = "OPERATION ENABLED"
    node.sdo[0x6060].raw = 1
    node.controlword = 0x02
    # Quick stop option 2 (the emulated axis's 0x605A): the ramp, then SWITCH ON DISABLED. Wait
    # for that end state: asking BaseNode402 for a transition while the drive leaves QUICK STOP
    # ACTIVE on its own read a passing statusword as UNKNOWN once (CI, zeroerr; see the notes).
    assert wait_for(lambda: node.state == "SWITCH ON DISABLED", 5), node.state
    node.state = "READY TO SWITCH ON"
    assert node.state == "READY TO SWITCH ON"


def counts_per_rev(node):
    """0x608F:1 as the plant uses it (4096 without the object or with 0)."""
    try:
        cpr = node.sdo[0x608F][1].raw
    except (KeyError, SdoAbortedError):
        return 4096
    return cpr or 4096


@pytest.mark.parametrize("vendor", HOMING_FILES, ids=[p.stem for p in HOMING_FILES], indirect=True)
def test_homing_on_the_negative_limit_switch_where_claimed(vendor):
    """Homing method 17 where the file claims HM: the drive reports homing attained and
    target reached (0x1400 under 0x3400, python canopen's 'TARGET REACHED'), the limit switch
    was seen in 0x60FD, and 0x6064 reads the home offset 0x607C at the home."""
    remote, _ = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    assert node.sdo[0x6502].raw & (1 << MODE_BITS[6]), "the file claims homing, the node does not"
    cpr = counts_per_rev(node)
    node.state = "SWITCH ON DISABLED"
    node.op_mode = "HOMING"
    node.sdo[0x6098].raw = 17
    # The plant's switches sit at ±2 revolutions: about a second of search.
    node.sdo[0x6099][1].raw = max(2 * cpr, 2)
    node.sdo[0x6099][2].raw = max(cpr // 4, 1)
    node.sdo[0x609A].raw = max(8 * cpr, 8)
    offset = 0
    if 0x607C in node.object_dictionary:  # maxon's file has none: 0
        offset = 777
        node.sdo[0x607C].raw = offset
    node.state = "OPERATION ENABLED"
    node.controlword = 0x1F
    seen = [0]

    def homed():
        if 0x60FD in node.object_dictionary:
            seen[0] |= node.sdo[0x60FD].raw & 1
        return node.statusword & 0x3400 == 0x1400

    assert wait_for(homed, 20), f"statusword {node.statusword:04X}"
    assert abs(i32(node, 0x6064) - offset) <= 5, i32(node, 0x6064)
    if 0x60FD in node.object_dictionary:
        assert seen[0] == 1, "negative limit switch never seen in 0x60FD"
    node.controlword = 0x0F
    node.state = "SWITCH ON DISABLED"


@pytest.mark.parametrize("vendor", TORQUE_FILES, ids=[p.stem for p in TORQUE_FILES], indirect=True)
def test_profile_torque_where_claimed(vendor):
    """Profile torque where the file claims TQ: 0x6077 reaches 0x6071 along 0x6087, bit 10."""
    remote, _ = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    assert node.sdo[0x6502].raw & (1 << MODE_BITS[4]), "the file claims profile torque, the node does not"
    node.state = "SWITCH ON DISABLED"
    node.op_mode = "PROFILED TORQUE"
    node.sdo[0x6087].raw = 500
    node.state = "OPERATION ENABLED"
    node.sdo[0x6071].raw = 100
    assert wait_for(lambda: node.statusword & (1 << 10) and abs(node.sdo[0x6077].raw - 100) <= 2, 5), (
        f"torque {node.sdo[0x6077].raw}, statusword {node.statusword:04X}")
    node.sdo[0x6071].raw = 0
    assert wait_for(lambda: abs(node.sdo[0x6077].raw) <= 2, 5)
    node.state = "SWITCH ON DISABLED"


def emcy_codes(node):
    codes = []
    node.network.subscribe(0x80 + NODE, lambda cob, data, ts: codes.append(int.from_bytes(bytes(data)[:2], "little")))
    return codes


@pytest.mark.parametrize("quirky", [("faulhaber", "sto-faulhaber.json")], indirect=True)
def test_sto_low_refuses_enable_then_faults_with_its_emcy(quirky):
    """sto-faulhaber.json: STO on 0x2DFF bit 0 (low at power-on). A shutdown is refused
    (SWITCH ON DISABLED, warning bit 7, EMCY 0xFF10); STO high lets BaseNode402 enable; STO low
    while enabled faults with 0xFF10."""
    remote, _ = quirky
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    codes = emcy_codes(node)
    node.sdo[0x6040].raw = 0x06
    time.sleep(0.3)
    sw = node.sdo[0x6041].raw
    assert sw & 0x6F == 0x40 and sw & 0x80, f"{sw:04X}"
    assert wait_for(lambda: 0xFF10 in codes), codes
    node.sdo[0x2DFF].raw = 1
    assert wait_for(lambda: node.sdo[0x6041].raw & 0x6F == 0x21), f"{node.sdo[0x6041].raw:04X}"
    node.state = "OPERATION ENABLED"
    codes.clear()
    node.sdo[0x2DFF].raw = 0
    assert wait_for(lambda: node.sdo[0x6041].raw & 0x4F == 0x08), f"{node.sdo[0x6041].raw:04X}"
    assert codes and codes[0] == 0xFF10, codes


@pytest.mark.parametrize("quirky", [("maxon", "epos4-style.json")], indirect=True)
def test_required_objects_and_halt_blocked_mode_change(quirky):
    """epos4-style.json on the maxon file (300 ms boot, 2 ms SDO answers): SWITCH ON DISABLED
    until 0x3001:1 and 0x3001:5 are written (EMCY 0xFF01 for the refusal); then BaseNode402
    enables; 0x6060 written with halt set is aborted 0x08000022."""
    remote, _ = quirky
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    codes = emcy_codes(node)
    node.sdo[0x6040].raw = 0x06
    time.sleep(0.3)
    assert node.sdo[0x6041].raw & 0x6F == 0x40
    assert wait_for(lambda: 0xFF01 in codes), codes
    node.sdo[0x3001][1].raw = 4000
    time.sleep(0.2)
    assert node.sdo[0x6041].raw & 0x6F == 0x40, "0x3001:5 still missing"
    node.sdo[0x3001][5].raw = 30
    assert wait_for(lambda: node.sdo[0x6041].raw & 0x6F == 0x21)
    node.sdo[0x6060].raw = 3
    node.state = "OPERATION ENABLED"
    node.sdo[0x6040].raw = 0x10F
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[0x6060].raw = 1
    assert err.value.code == 0x08000022
    assert node.sdo[0x6061].raw == 3
    node.sdo[0x6040].raw = 0x0F
    node.sdo[0x6060].raw = 1
    assert node.sdo[0x6061].raw == 1
