"""Vendor drives emulated from their own EDS (`plant-emulator --node ID=FILE.eds`, issue 28).

python canopen's `import_od` of the same file is the oracle: every object it reads with a
default uploads as exactly that default, and a mode of operation the file does not claim is
refused. Every mode a file claims is run with BaseNode402 and judged from the plant's truth
(the `node32.*` columns of `--truth`: the axis' true position, velocity, torque and state),
not from the drive's own read-backs. The files are the vendors' (RIG_EDS_DIR, default
../shared/data/eds beside the repo).
"""

import contextlib
import csv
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
# The truth's power-state codes (docs/canopen.md, "The truth of --node drives").
ENABLED, SWITCH_ON_DISABLED = 4, 1
# What a profile's velocity and acceleration may differ from the commanded ones (issue 28).
TOLERANCE = 0.02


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
CSP_FILES = claiming(8)
CST_FILES = claiming(10)
IP_FILES = claiming(7)


def test_the_five_vendor_files_are_there():
    assert len(FILES) == 5, f"expected the five vendor EDS files in {EDS_DIR} (set RIG_EDS_DIR)"


@contextlib.contextmanager
def started(eds, plant_bin, udp_port, spawn, profile=None, truth=None):
    """The plant with `eds` as node NODE (and its quirk profile), a RemoteNode for it; with
    `truth` (a path) the plant writes its truth there (read it with `read_truth`)."""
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
        if truth is not None:
            argv += ["--truth", str(truth)]
        plant = spawn(argv, "plant")
        plant.truth_path = truth
        plant.truth_read = False
        assert booted.wait(10), f"no boot-up of node {NODE}: {plant.stderr()!r}"
        yield node, plant
        assert plant.truth_read or plant.alive(), f"plant died: {plant.stderr()!r}"
        assert plant.signal(signal.SIGTERM, timeout=10) == 0, plant.stderr()
    finally:
        network.disconnect()


@pytest.fixture
def vendor(request, plant_bin, udp_port, spawn, tmp_path):
    with started(request.param, plant_bin, udp_port, spawn, truth=tmp_path / "truth.csv") as v:
        yield v


def read_truth(plant):
    """Stops the plant and reads its truth CSV: {column: [values]} (one row per servo tick)."""
    assert plant.signal(signal.SIGTERM, timeout=20) == 0, plant.stderr()
    plant.truth_read = True
    with open(plant.truth_path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows)
        cols = {h: [] for h in header}
        for row in rows:
            for h, v in zip(header, row):
                cols[h].append(float(v))
    assert f"node{NODE}.position_counts" in cols, sorted(cols)
    return cols


def col(truth, name):
    return truth[f"node{NODE}.{name}"]


def segments(truth, mode):
    """Index ranges [a, b) of the rows in OPERATION ENABLED with `mode` in force, in order."""
    state, m = col(truth, "state"), col(truth, "mode")
    out, start = [], None
    for k in range(len(state) + 1):
        on = k < len(state) and state[k] == ENABLED and m[k] == mode
        if on and start is None:
            start = k
        elif not on and start is not None:
            out.append((start, k))
            start = None
    return out


def ramp_rate(t, v, a, b, lo, hi, rising=True):
    """Mean rate of |v| between its crossings of `lo` and `hi` (rising) or of `hi` and `lo`
    (falling) within rows [a, b): the measured acceleration or deceleration (counts/s²)."""
    def first(cond, frm):
        return next(k for k in range(frm, b) if cond(abs(v[k])))
    if rising:
        i = first(lambda x: x >= lo, a)
        j = first(lambda x: x >= hi, i)
    else:
        top = first(lambda x: x >= hi, a)
        i = next(k for k in range(top, b) if abs(v[k]) >= hi and abs(v[k + 1]) < hi)
        j = first(lambda x: x <= lo, i)
    return abs(abs(v[j]) - abs(v[i])) / (t[j] - t[i])


def plateau(v, a, b, target):
    """The median of v over the rows of [a, b) within 5 % of `target` (the cruise)."""
    xs = sorted(x for x in v[a:b] if abs(x - target) <= 0.05 * abs(target))
    assert len(xs) > 50, f"{len(xs)} rows near {target}"
    return xs[len(xs) // 2]


def within(measured, commanded, what):
    assert abs(measured - commanded) <= TOLERANCE * abs(commanded), f"{what}: {measured:.1f} of {commanded}"


def units_per_count(node):
    """Position units per encoder count, CiA 402's factor group as the plant reads it
    (0x6092 / (0x6091 x 0x608F), a missing or 0 stage the identity)."""
    def ratio(index):
        try:
            n, d = node.sdo[index][1].raw, node.sdo[index][2].raw
        except (KeyError, SdoAbortedError):
            return None
        return n / d if n and d else None
    enc = ratio(0x608F) or 4096
    gear = ratio(0x6091) or 1.0
    feed = ratio(0x6092) or enc * gear
    return feed / (gear * enc)


def set_linear_ramps(node):
    """0x6086 = 0 (trapezoid) where the file has it: the ramps' rate is then 0x6083 / 0x6084."""
    if 0x6086 in node.object_dictionary:
        node.sdo[0x6086].raw = 0


def opt(node, index, default):
    """An object's value, `default` if the file lacks it or it is 0."""
    if index not in node.object_dictionary:
        return default
    return node.sdo[index].raw or default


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
    """BaseNode402 with the vendor's EDS (over SDO) enables the drive, moves it in PP, PV and,
    where claimed, CSV, quick stops it from a motion and disables it. Judged from the plant's
    truth: PP cruises at 0x6081 and ramps at 0x6083 / 0x6084 within 2 % and ends at the target
    within the position window; PV's velocity is 0x60FF and its ramps 0x6083 / 0x6084 within
    2 %; CSV's velocity 0x60FF within 2 %; the quick stop decelerates at 0x6085 within 5 % to
    rest and ends in SWITCH ON DISABLED."""
    remote, plant = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    claimed = node.sdo[0x6502].raw
    u = units_per_count(node)
    set_linear_ramps(node)
    node.state = "SWITCH ON DISABLED"
    done = []
    pp_target = None
    window = node.sdo[0x6067].raw if 0x6067 in node.object_dictionary else 0xFFFFFFFF
    window = 20 if window >= 1 << 31 else max(window, 20)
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
            pp_target = start + 40000
            node.sdo[0x607A].raw = pp_target
            node.controlword = 0x1F
            assert wait_for(lambda: node.statusword & (1 << 12)), "set-point acknowledge"
            node.controlword = 0x0F
            assert wait_for(lambda: node.statusword & (1 << 10), 10), f"target reached: {node.statusword:04X} at {i32(node, 0x6064)} from {start}, v {i32(node, 0x606C)}"
            assert abs(i32(node, 0x6064) - pp_target) <= max(20, node.sdo[0x6067].raw if 0x6067 in node.object_dictionary and node.sdo[0x6067].raw < 1 << 31 else 20)
            time.sleep(0.2)
        else:
            node.sdo[0x6083].raw = 30000
            if 0x6084 in node.object_dictionary:
                node.sdo[0x6084].raw = 30000
            node.state = "OPERATION ENABLED"
            node.sdo[0x60FF].raw = 15000
            assert wait_for(lambda: abs(i32(node, 0x606C) - 15000) <= 300, 5), f"velocity {i32(node, 0x606C)}"
            time.sleep(0.3)  # a cruise to measure
            node.sdo[0x60FF].raw = 0
            assert wait_for(lambda: abs(i32(node, 0x606C)) <= 300, 5)
            time.sleep(0.1)
        done.append(name)
        node.state = "SWITCH ON DISABLED"
    assert done, f"no emulated mode claimed (0x6502 = {claimed:08X})"
    # Quick stop from a motion (PV at 15000): the drive stops and leaves operation enabled.
    # 0x6085 as the test sets it (files ship 200 counts/s² (ZeroErr), even 2 (Trinamic)).
    qs_decel = 60000
    if 0x6085 in node.object_dictionary:
        high = node.object_dictionary[0x6085].max
        qs_decel = min(qs_decel, high) if high else qs_decel
        node.sdo[0x6085].raw = qs_decel
    else:
        qs_decel = 100000  # the plant's default without 0x6085
    node.op_mode = "PROFILED VELOCITY"
    node.state = "OPERATION ENABLED"
    node.sdo[0x60FF].raw = 15000
    assert wait_for(lambda: abs(i32(node, 0x606C) - 15000) <= 300, 5), f"velocity {i32(node, 0x606C)}"
    node.controlword = 0x02
    # Quick stop option 2 (the emulated axis's 0x605A): the ramp, then SWITCH ON DISABLED. Wait
    # for that end state: asking BaseNode402 for a transition while the drive leaves QUICK STOP
    # ACTIVE on its own read a passing statusword as UNKNOWN once (CI, zeroerr; see the notes).
    assert wait_for(lambda: node.state == "SWITCH ON DISABLED", 5), node.state
    node.sdo[0x60FF].raw = 0
    node.state = "READY TO SWITCH ON"
    assert node.state == "READY TO SWITCH ON"
    time.sleep(0.1)

    truth = read_truth(plant)
    t, v, x = truth["t_s"], col(truth, "velocity_counts_s"), col(truth, "position_counts")
    state = col(truth, "state")
    segs = {m: segments(truth, m) for m in (1, 3, 9)}
    if "PROFILED POSITION" in done:
        a, b = segs[1][0]
        within(plateau(v, a, b, 20000 / u), 20000 / u, "PP cruise (counts/s)")
        within(ramp_rate(t, v, a, b, 0.5 * 20000 / u, 0.9 * 20000 / u), 30000 / u, "PP acceleration")
        within(ramp_rate(t, v, a, b, 0.5 * 20000 / u, 0.9 * 20000 / u, rising=False), 30000 / u, "PP deceleration")
        assert abs(x[b - 1] * u - pp_target) <= window, f"PP ends at {x[b - 1] * u} for {pp_target}"
    if "PROFILED VELOCITY" in done:
        a, b = segs[3][0]
        within(plateau(v, a, b, 15000 / u), 15000 / u, "PV velocity")
        within(ramp_rate(t, v, a, b, 0.5 * 15000 / u, 0.9 * 15000 / u), 30000 / u, "PV acceleration")
        within(ramp_rate(t, v, a, b, 0.5 * 15000 / u, 0.9 * 15000 / u, rising=False), 30000 / u, "PV deceleration")
    if "CYCLIC SYNCHRONOUS VELOCITY" in done:
        a, b = segs[9][0]
        within(plateau(v, a, b, 15000 / u), 15000 / u, "CSV velocity")
    # The quick stop: the last PV stretch ends in QUICK STOP ACTIVE (5), which brakes at 0x6085
    # to rest and ends in SWITCH ON DISABLED.
    a = segs[3][-1][0]
    q = next(k for k in range(a, len(state)) if state[k] == 5)
    r = next(k for k in range(q, len(state)) if state[k] != 5)
    assert state[r] == SWITCH_ON_DISABLED, f"after the quick stop: state {state[r]}"
    assert abs(v[r]) <= 0.01 * 15000 / u, f"not at rest after the quick stop: {v[r]}"
    # The stop ramp from 90 % to 30 % of the speed it started at (the servo's lag at the ramp's
    # start: held to 5 %, the measured value printed).
    v0 = abs(v[q])
    i = next(k for k in range(q, r) if abs(v[k]) <= 0.9 * v0)
    j = next(k for k in range(i, r) if abs(v[k]) <= 0.3 * v0)
    rate = (abs(v[i]) - abs(v[j])) / (t[j] - t[i])
    print(f"quick stop deceleration (truth, 90..30 %): {rate:.1f} of 0x6085 = {qs_decel / u}")
    assert abs(rate - qs_decel / u) <= 0.05 * qs_decel / u, f"quick stop deceleration {rate:.1f}"
    assert state[-1] == 2, f"READY TO SWITCH ON at the end: {state[-1]}"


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
    was seen in 0x60FD, and 0x6064 reads the home offset 0x607C at the home. From the truth:
    the home is the negative limit switch's edge (2 motor revolutions below the start), the
    search ran at 0x6099:1 within 2 % and accelerated at 0x609A within 10 %."""
    remote, plant = vendor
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
    u = units_per_count(node)
    time.sleep(0.1)
    truth = read_truth(plant)
    t, v, x = truth["t_s"], col(truth, "velocity_counts_s"), col(truth, "position_counts")
    (a, b), = segments(truth, 6)
    fast, accel = max(2 * cpr, 2) / u, max(8 * cpr, 8) / u
    # The switch at -2 revolutions of the start (the plant's position 0 at power-on).
    home = -2 * cpr
    assert abs(x[b - 1] - home) <= 5, f"home at {x[b - 1]:.2f}, the switch at {home}"
    within(plateau(v, a, b, -fast), -fast, "search speed 0x6099:1")
    # The search's acceleration: the truth lags the 0x609A ramp (measured 0.95 x 0x609A from 50
    # to 90 % of the speed at these settings, see docs/canopen.md): reported, not held to 2 %.
    rate = ramp_rate(t, v, a, b, 0.5 * fast, 0.9 * fast)
    print(f"homing acceleration (truth, 50..90 %): {rate:.1f} of 0x609A = {accel}")
    assert 0.9 * accel <= rate <= 1.1 * accel, f"homing acceleration {rate:.1f} of {accel}"


@pytest.mark.parametrize("vendor", TORQUE_FILES, ids=[p.stem for p in TORQUE_FILES], indirect=True)
def test_profile_torque_where_claimed(vendor):
    """Profile torque where the file claims TQ: 0x6077 reaches 0x6071 along 0x6087, bit 10; the
    truth's motor torque is 0x6071 (‰ of 0x6076) within 2 % and ramped at 0x6087 within 2 %."""
    remote, plant = vendor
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
    time.sleep(0.1)
    node.sdo[0x6071].raw = 0
    assert wait_for(lambda: abs(node.sdo[0x6077].raw) <= 2, 5)
    node.state = "SWITCH ON DISABLED"
    time.sleep(0.1)
    rated = rated_torque_nm(node)
    truth = read_truth(plant)
    t, tq = truth["t_s"], col(truth, "torque_nm")
    (a, b), = segments(truth, 4)
    goal = 0.1 * rated
    within(plateau(tq, a, b, goal), goal, "profile torque (N m)")
    i = next(k for k in range(a, b) if tq[k] >= 0.2 * goal)
    j = next(k for k in range(i, b) if tq[k] >= 0.8 * goal)
    within((tq[j] - tq[i]) / (t[j] - t[i]) / rated * 1000, 500, "torque slope 0x6087 (per mille/s)")


def rated_torque_nm(node):
    """0x6076 in N m as the plant reads it (0.1 N m without it or with 0)."""
    return opt(node, 0x6076, 100) / 1000.0


@pytest.mark.parametrize("vendor", CSP_FILES, ids=[p.stem for p in CSP_FILES], indirect=True)
def test_cyclic_synchronous_position_where_claimed(vendor):
    """CSP where the file claims it: 0x607A streamed by SDO (a 4000-unit ramp in 40 steps),
    the truth's position follows and ends at the last target within 5 counts, in mode 8."""
    remote, plant = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    u = units_per_count(node)
    node.state = "SWITCH ON DISABLED"
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    start = i32(node, 0x6064)
    node.sdo[0x607A].raw = start
    node.state = "OPERATION ENABLED"
    for k in range(1, 41):
        node.sdo[0x607A].raw = start + 100 * k
        time.sleep(0.02)
    time.sleep(0.5)
    assert node.statusword & 0x6F == 0x27, f"{node.statusword:04X}"
    node.state = "SWITCH ON DISABLED"
    time.sleep(0.1)
    truth = read_truth(plant)
    x = col(truth, "position_counts")
    (a, b), = segments(truth, 8)
    assert abs(x[a] - start / u) <= 5, f"CSP starts at {x[a]} for {start / u}"
    assert abs(x[b - 1] - (start + 4000) / u) <= 5, f"CSP ends at {x[b - 1]} for {(start + 4000) / u}"
    # Followed the ramp, never beyond the last target by more than one step.
    assert max(x[a:b]) <= (start + 4100) / u, f"CSP overshot to {max(x[a:b])}"


@pytest.mark.parametrize("vendor", CST_FILES, ids=[p.stem for p in CST_FILES], indirect=True)
def test_cyclic_synchronous_torque_where_claimed(vendor):
    """CST where the file claims it: the truth's motor torque is 0x6071 (‰ of 0x6076) within
    2 % while held; 0 takes the torque off."""
    remote, plant = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    rated = rated_torque_nm(node)
    node.state = "SWITCH ON DISABLED"
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    node.sdo[0x6071].raw = 0
    node.state = "OPERATION ENABLED"
    node.sdo[0x6071].raw = 50
    time.sleep(0.3)
    node.sdo[0x6071].raw = 0
    time.sleep(0.1)
    node.state = "SWITCH ON DISABLED"
    time.sleep(0.1)
    truth = read_truth(plant)
    tq = col(truth, "torque_nm")
    (a, b), = segments(truth, 10)
    goal = 0.05 * rated
    within(plateau(tq, a, b, goal), goal, "CST torque (N m)")
    assert abs(tq[b - 1]) <= 0.02 * goal, f"torque {tq[b - 1]} after 0x6071 = 0"


@pytest.mark.parametrize("vendor", IP_FILES, ids=[p.stem for p in IP_FILES], indirect=True)
def test_interpolated_position_where_claimed(vendor):
    """Interpolated position where the file claims it: linear sub-mode, 10 ms period (0x60C2),
    set-points 0x60C1:1 streamed by SDO with bit 4 set: bit 12 (ip mode active), the truth's
    position ends at the last set-point within 20 counts, in mode 7."""
    remote, plant = vendor
    node = canopen.BaseNode402(NODE, remote.object_dictionary)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    remote.network.add_node(node)
    u = units_per_count(node)
    node.state = "SWITCH ON DISABLED"
    node.op_mode = "INTERPOLATED POSITION"
    if 0x60C0 in node.object_dictionary:
        node.sdo[0x60C0].raw = 0
    node.sdo[0x60C2][1].raw = 10
    node.sdo[0x60C2][2].raw = -3
    start = i32(node, 0x6064)
    node.sdo[0x60C1][1].raw = start
    node.state = "OPERATION ENABLED"
    node.controlword = 0x1F
    assert wait_for(lambda: node.statusword & (1 << 12)), f"ip mode active: {node.statusword:04X}"
    for k in range(1, 41):
        node.sdo[0x60C1][1].raw = start + 50 * k
        time.sleep(0.01)
    time.sleep(0.5)
    node.controlword = 0x0F
    node.state = "SWITCH ON DISABLED"
    time.sleep(0.1)
    truth = read_truth(plant)
    x = col(truth, "position_counts")
    (a, b), = segments(truth, 7)
    # 20 counts: set-points streamed by SDO arrive irregularly on a loaded host (6.8 counts
    # past the last one seen beside two CPU hogs); the plant's IP tracking is ~19 counts.
    assert abs(x[b - 1] - (start + 2000) / u) <= 20, f"IP ends at {x[b - 1]} for {(start + 2000) / u}"
    assert max(x[a:b]) <= (start + 2000) / u + 20, "overshot the last set-point"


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
