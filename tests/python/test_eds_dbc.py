"""The EDS files (`plant-emulator --write-eds`) and the DBC (`plant-emulator --write-dbc`) against
python `canopen`, `cantools` and the running processes.

- The node-relative drive EDS (`$NODEID+0x180` style COB-IDs) imported for nodes 1, 2 and 3 gives
  each node its own default COB-IDs, the same values as that node's concrete EDS, and the same
  values a running plant-emulator answers by SDO.
- Every object the EDS lists exists in the running drive, and the drive has no object in the
  probed ranges that the EDS does not list.
- The DBC loads in cantools, its PDO layouts agree with the EDS' PDO mappings, and it decodes a
  recorded two-process lockstep run to physically sane values (operation enabled, positions equal
  to the plant's ground-truth encoder and angle, currents within the drive's limit).
"""

import csv
import math
import pathlib
import re
import subprocess
import time

import can
import canopen
import cantools
import pytest
from canopen.sdo.exceptions import SdoAbortedError

try:  # The recorder and frame helpers of the two-process tests (wherever they live).
    from conftest import ApiRecorder, bus_url, frames
except ImportError:
    from test_two_process import ApiRecorder, bus_url, frames

GROUP = "239.74.163.2"
DRIVES = (1, 2, 3)
SENSOR = 0x10
MASTER = 0x7F
OBJECT_DOES_NOT_EXIST = 0x06020000
SIGNED_TYPES = (0x02, 0x03, 0x04, 0x15)  # INTEGER8/16/32/64
# Default COB-IDs of the predefined connection set (CiA 301) with the rig's enable bits: RPDO1/2
# and TPDO1 on, TPDO2 mapped but off (bit 31), PDOs 3 and 4 unused (bit 31); TPDOs without RTR
# (bit 30).
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
CYCLES = 300
# The rig's default mechanics (rig-physics AxisParams: belt 2 x reducer 30): joint -> motor.
GEAR_RATIO = 60.0


def drive_cob_ids(node):
    """(index, sub) -> the COB-ID (11-bit id) node `node` must use by default."""
    ids = {(0x1400 + k, 1): base + node for k, base in enumerate(RPDO_BASES)}
    ids.update({(0x1800 + k, 1): base + node for k, base in enumerate(TPDO_BASES)})
    return ids


@pytest.fixture(scope="module")
def eds_dir(plant_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("eds")
    res = subprocess.run([plant_bin, "--write-eds", str(out)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    listed = {pathlib.Path(line).name for line in res.stdout.split()}
    want = {"eulrr-drive.eds", "eulrr-force-sensor.eds", "eulrr-force-sensor-node16.eds"}
    want |= {f"eulrr-drive-node{n}.eds" for n in DRIVES}
    assert listed == want, res.stdout
    assert all((out / name).is_file() for name in want)
    return out


@pytest.fixture(scope="module")
def dbc_path(plant_bin, tmp_path_factory):
    path = tmp_path_factory.mktemp("dbc") / "rig.dbc"
    res = subprocess.run([plant_bin, "--write-dbc", str(path)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert path.is_file()
    return path


def variables(od):
    """(index, sub) -> ODVariable of every entry."""
    out = {}
    for index in od:
        obj = od[index]
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            out[(obj.index, obj.subindex)] = obj
        else:
            for sub in obj:
                var = obj[sub]
                out[(var.index, var.subindex)] = var
    return out


def dummy(index):
    return index < 0x1000  # [DummyUsage] entries (data type definitions)


def pdo_mapping(od, index):
    """[(index, sub, bits)] of the PDO mapping parameter `index` (0x1600.., 0x1A00..)."""
    count = od[index][0].default
    out = []
    for sub in range(1, count + 1):
        word = od[index][sub].default
        out.append((word >> 16, (word >> 8) & 0xFF, word & 0xFF))
    return out


# --- EDS ---------------------------------------------------------------------------------


@pytest.mark.parametrize("node", DRIVES)
def test_node_relative_drive_eds_gives_each_node_its_cob_ids(eds_dir, node):
    od = canopen.import_od(str(eds_dir / "eulrr-drive.eds"), node)
    for (index, sub), cob in drive_cob_ids(node).items():
        var = od[index][sub]
        assert var.relative and "$NODEID" in var.default_raw, (hex(index), var.default_raw)
        assert var.default & 0x7FF == cob, f"{index:04X}:{sub} {var.default:#x} != {cob:#x}"
    # Enable bits: RPDO1/2 and TPDO1 on, the rest off.
    on = {(0x1400, 1), (0x1401, 1), (0x1800, 1)}
    for key in drive_cob_ids(node):
        assert (od[key[0]][key[1]].default >> 31 == 0) == (key in on), hex(key[0])
    if 0x1014 in od:
        emcy = od[0x1014]
        assert emcy.relative, emcy.default_raw
        assert emcy.default & 0x7FF == 0x80 + node
    # Nothing node-specific is left at node 1's value.
    for key, var in variables(od).items():
        if var.relative:
            assert var.default & 0x7F == node or key == (0x1018, 4), (key, var.default_raw)


@pytest.mark.parametrize("node", DRIVES)
def test_concrete_node_eds_equals_the_relative_eds_resolved_for_that_node(eds_dir, node):
    relative = canopen.import_od(str(eds_dir / "eulrr-drive.eds"), node)
    concrete = canopen.import_od(str(eds_dir / f"eulrr-drive-node{node}.eds"))
    # The node id comes from [DeviceComissioning].
    assert concrete.node_id == node and concrete.bitrate == 1_000_000
    rv, cv = variables(relative), variables(concrete)
    assert set(rv) == set(cv)
    for key, var in rv.items():
        if dummy(key[0]):
            continue
        assert var.default == cv[key].default, (key, var.default_raw, cv[key].default_raw)
        assert (var.data_type, var.access_type, var.name) == (cv[key].data_type, cv[key].access_type, cv[key].name)
        assert not cv[key].relative
    for index, cob in drive_cob_ids(node).items():
        assert concrete[index[0]][index[1]].default & 0x7FF == cob
    # The same object list as the old single-file name had.
    assert set(relative) == set(concrete)


def test_sensor_eds_relative_and_concrete(eds_dir):
    relative = canopen.import_od(str(eds_dir / "eulrr-force-sensor.eds"), SENSOR)
    concrete = canopen.import_od(str(eds_dir / "eulrr-force-sensor-node16.eds"))
    assert concrete.node_id == SENSOR
    assert relative[0x1800][1].relative
    assert relative[0x1800][1].default & 0x7FF == 0x180 + SENSOR
    rv, cv = variables(relative), variables(concrete)
    assert set(rv) == set(cv)
    for key, var in rv.items():
        if not dummy(key[0]):
            assert var.default == cv[key].default, key


@pytest.fixture(scope="module")
def plant3_network(plant_bin, eds_dir, private_netns):
    """A running plant-emulator with three axes (drives 1..3, sensor) and a canopen master with
    every node added from the node-relative EDS. Module scope: several tests read from it."""
    port = 45090  # below conftest's per-test ports
    plant = subprocess.Popen(
        [plant_bin, "--bus", bus_url(port), "--mode", "realtime", "--axes", "3", "--idle-exit-s", "10",
         "--rt-priority", "0", "--http", "off"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    network = canopen.Network()
    nodes = {n: network.add_node(n, str(eds_dir / "eulrr-drive.eds")) for n in DRIVES}
    nodes[SENSOR] = network.add_node(SENSOR, str(eds_dir / "eulrr-force-sensor.eds"))
    network.connect(interface="udp_multicast", channel=GROUP, port=port)
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                for node in nodes.values():
                    node.sdo.upload(0x1000, 0)
                break
            except Exception:
                if time.monotonic() > deadline or plant.poll() is not None:
                    raise
                time.sleep(0.1)
        yield nodes
    finally:
        network.disconnect()
        plant.terminate()
        try:
            plant.wait(timeout=10)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant.wait()


def sdo_u32(node, index, sub):
    return int.from_bytes(node.sdo.upload(index, sub), "little")


@pytest.mark.parametrize("node_id", DRIVES)
def test_running_drive_reports_the_eds_cob_ids_by_sdo(plant3_network, node_id):
    node = plant3_network[node_id]
    for (index, sub), cob in drive_cob_ids(node_id).items():
        got = sdo_u32(node, index, sub)
        assert got == node.object_dictionary[index][sub].default, f"{index:04X}:{sub} {got:#x}"
        assert got & 0x7FF == cob
    if 0x1014 in node.object_dictionary:
        assert sdo_u32(node, 0x1014, 0) == node.object_dictionary[0x1014].default == 0x80 + node_id
    else:  # the EDS does not claim it, and the drive does not have it
        with pytest.raises(SdoAbortedError) as err:
            node.sdo.upload(0x1014, 0)
        assert err.value.code == OBJECT_DOES_NOT_EXIST
    # Every node-relative default of the EDS is what the node answers.
    for key, var in variables(node.object_dictionary).items():
        if var.relative and "r" in var.access_type:
            raw = node.sdo.upload(*key)
            assert int.from_bytes(raw, "little") == var.default, (key, var.default_raw)


def test_running_sensor_reports_the_eds_cob_id(plant3_network):
    node = plant3_network[SENSOR]
    assert sdo_u32(node, 0x1800, 1) == node.object_dictionary[0x1800][1].default
    assert sdo_u32(node, 0x1800, 1) & 0x7FF == 0x190


def test_eds_lists_exactly_the_drives_objects(plant3_network):
    """Every object in the EDS exists in the running drive; probing the communication area and
    the 0x6000.. profile area finds no object the EDS leaves out."""
    node = plant3_network[2]
    od = node.object_dictionary
    listed = {i for i in od if not dummy(i)}

    def exists(index):
        try:
            node.sdo.upload(index, 0)
            return True
        except SdoAbortedError as e:
            # Any abort but "object does not exist" (e.g. write-only, no sub 0) means it exists.
            return e.code != OBJECT_DOES_NOT_EXIST

    missing = [hex(i) for i in sorted(listed) if not exists(i)]
    assert not missing, f"in the EDS but not in the drive: {missing}"
    probe = [i for i in list(range(0x1000, 0x1030)) + list(range(0x1200, 0x1210)) + list(range(0x1400, 0x1410))
             + list(range(0x1600, 0x1610)) + list(range(0x1800, 0x1810)) + list(range(0x1A00, 0x1A10))
             + list(range(0x2000, 0x2200)) + list(range(0x6000, 0x6100)) + list(range(0x6500, 0x6510))
             if i not in listed]
    unlisted = [hex(i) for i in probe if exists(i)]
    assert not unlisted, f"in the drive but not in the EDS: {unlisted}"


# --- DBC ---------------------------------------------------------------------------------


def signal_object(sig):
    m = re.match(r"0x([0-9A-Fa-f]{4}):(\d+) ", sig.comment or "")
    assert m, f"{sig.name}: no object in comment {sig.comment!r}"
    return int(m.group(1), 16), int(m.group(2))


def test_dbc_loads_and_has_every_nodes_messages(dbc_path):
    db = cantools.database.load_file(str(dbc_path))
    ids = {m.frame_id for m in db.messages}
    assert len(ids) == len(db.messages)
    want = {0x000, 0x080, 0x700 + MASTER, 0x180 + SENSOR, 0x080 + SENSOR, 0x700 + SENSOR}
    for n in DRIVES:
        want |= {0x180 + n, 0x200 + n, 0x280 + n, 0x300 + n, 0x080 + n, 0x700 + n}
    assert ids == want, sorted(hex(i) for i in ids ^ want)
    tpdo1 = db.get_message_by_frame_id(0x181)
    assert tpdo1.length == 8 and tpdo1.name == "DRIVE_X_TPDO1"
    current = tpdo1.get_signal_by_name("current")
    assert (current.scale, current.unit) == (0.001, "A")
    torque = db.get_message_by_frame_id(0x201).get_signal_by_name("target_torque")
    assert (torque.scale, torque.unit) == (0.0001, "Nm")
    fx = db.get_message_by_frame_id(0x190).get_signal_by_name("fx")
    assert (fx.scale, fx.unit) == (0.001, "N")
    assert db.decode_message(0x701, b"\x05")["nmt_state"] == "operational"
    assert db.decode_message(0x080, b"\x07")["counter"] == 7
    emcy = db.decode_message(0x082, bytes([0x12, 0x86, 0x80, 1, 2, 3, 4, 5]))
    assert emcy["error_code"] == "reference limit" and emcy["error_register"] == 0x80
    assert emcy["manufacturer"] == 0x0504030201


def test_dbc_pdo_layouts_match_the_eds_mappings(dbc_path, eds_dir):
    """The DBC (from rig-profile's tables) and the EDS (from the drive's object dictionary) agree
    on every PDO: the same objects, widths and order, the same length."""
    db = cantools.database.load_file(str(dbc_path))
    for node, eds in [(n, "eulrr-drive.eds") for n in DRIVES] + [(SENSOR, "eulrr-force-sensor.eds")]:
        od = canopen.import_od(str(eds_dir / eds), node)
        for comm in [i for i in od if 0x1400 <= i <= 0x15FF or 0x1800 <= i <= 0x19FF]:
            cob = od[comm][1].default & 0x7FF
            mapping = pdo_mapping(od, comm + 0x200)
            try:
                msg = db.get_message_by_frame_id(cob)
            except KeyError:
                assert not mapping, f"{cob:03X}: mapped PDO missing from the DBC"
                continue
            sigs = sorted(msg.signals, key=lambda s: s.start)
            got = [(*signal_object(s), s.length) for s in sigs]
            assert got == mapping, f"{msg.name}: DBC {got} vs EDS {mapping}"
            starts = [s.start for s in sigs]
            assert starts == [sum(b for *_, b in mapping[:k]) for k in range(len(mapping))]
            assert msg.length == (sum(b for *_, b in mapping) + 7) // 8
            entries = variables(od)
            for s, (index, sub, _) in zip(sigs, mapping):
                assert s.is_signed == (entries[(index, sub)].data_type in SIGNED_TYPES), s.name


@pytest.fixture
def recorded_lockstep(plant_bin, target_bin, udp_port, spawn, tmp_path):
    """CYCLES lockstep cycles of plant-emulator + target-rt, recorded with python-can (the
    two-process tests' ApiRecorder); returns the messages and the plant's truth rows."""
    log_path = tmp_path / "run.log"
    truth_path = tmp_path / "truth.csv"
    recorder = ApiRecorder(log_path, udp_port)
    stopped = False
    try:
        plant = spawn([plant_bin, "--bus", bus_url(udp_port), "--mode", "lockstep", "--idle-exit-s", "5",
                       "--rt-priority", "0", "--http", "off", "--truth", truth_path], "plant")
        plant.wait_output("plant-emulator: 2 axes on", timeout=10)
        target = spawn([target_bin, "--bus", bus_url(udp_port), "--mode", "lockstep", "--cycles", str(CYCLES),
                        "--rt-priority", "0", "--http", "off"], "target-rt")
        code = target.wait(timeout=60)
        assert code == 0, f"target-rt exited {code}: {target.stderr()!r}"
        recorder.stop()
        stopped = True
        plant.signal(15, timeout=10)
    finally:
        if not stopped:
            recorder.notifier.stop()
            recorder.bus.shutdown()
    with can.LogReader(log_path) as reader:
        msgs = list(reader)
    with open(truth_path, newline="") as f:
        truth = [row for row in csv.DictReader(f) if float(row["sync_event"]) == 1.0]
    return msgs, truth


def col(row, axis, name):
    """A truth column `<axis>.<name>` (the axis name in either case)."""
    for key in (f"{axis}.{name}", f"{axis.lower()}.{name}"):
        if key in row:
            return row[key]
    raise KeyError(f"{axis}.{name} not in the truth header {sorted(row)}")


def test_dbc_decodes_a_recorded_two_process_run(dbc_path, recorded_lockstep):
    msgs, truth = recorded_lockstep
    db = cantools.database.load_file(str(dbc_path))
    known = {m.frame_id for m in db.messages}
    # Every frame with a DBC id decodes (right length, value tables hold).
    decoded = {}
    for m in msgs:
        if m.arbitration_id in known and not m.is_extended_id and not m.is_error_frame:
            decoded.setdefault(m.arbitration_id, []).append(db.decode_message(m.arbitration_id, bytes(m.data)))
    for can_id in (0x000, 0x080, 0x181, 0x182, 0x201, 0x202, 0x190, 0x701, 0x702, 0x710):
        assert decoded.get(can_id), f"{can_id:03X} not in the log"
    assert not decoded.get(0x081) and not decoded.get(0x082), "unexpected EMCY"
    assert decoded[0x000][0]["command"] == "reset communication"
    states = {str(d["nmt_state"]) for d in decoded[0x701]}
    assert {"boot-up", "operational"} <= states, states
    counters = [d["counter"] for d in decoded[0x080]]
    # target-rt sends a few more SYNCs while it disables the drives at the end.
    assert len(counters) >= CYCLES and counters[0] == 1 and max(counters) == 240

    # Counts per motor revolution: what the drive answered target-rt's SDO read of 0x608F:1.
    cpr = None
    for m in frames(msgs, 0x581):
        d = bytes(m.data)
        if d[0] & 0xE0 == 0x40 and d[1:4] == bytes([0x8F, 0x60, 0x01]):
            cpr = int.from_bytes(d[4:8], "little")
    assert cpr, "no SDO answer for 0x608F:1 in the log"
    counts_per_rad = GEAR_RATIO * cpr / (2 * math.pi)

    # The k-th TPDO1 after the k-th SYNC samples the plant at SYNC k (truth row sync == k).
    truth_by_sync = {int(float(r["sync"])): r for r in truth}
    syncs = 0
    tpdo = {1: [], 2: []}
    for m in msgs:
        if m.arbitration_id == 0x080:
            syncs += 1
        elif m.arbitration_id in (0x181, 0x182) and syncs:
            tpdo[m.arbitration_id - 0x180].append((syncs, db.decode_message(m.arbitration_id, bytes(m.data))))
    first_sync = min(truth_by_sync)
    for node, axis in ((1, "X"), (2, "Y")):
        rows = tpdo[node]
        assert len(rows) >= CYCLES - 1, f"node {node}: {len(rows)} TPDO1"
        compared = 0
        for k, d in rows:
            t = truth_by_sync.get(k - 1 + first_sync)
            if t is None:
                continue
            enc = float(col(t, axis, "encoder_counts"))
            assert abs(d["position"] - enc) <= 1, (node, k, d["position"], enc)
            theta_counts = float(col(t, axis, "theta")) * counts_per_rad
            assert abs(d["position"] - theta_counts) <= 1.0 + 1e-6, (node, k, d["position"], theta_counts)
            assert abs(d["current"]) <= 6.0, (node, k, d["current"])  # 0x6073: 6000 per mille of 1 A
            compared += 1
        assert compared >= CYCLES - 2, f"node {node}: only {compared} TPDO1 matched to truth rows"
        # Well inside the run (the bound is followed by a quick stop and a wind-down whose
        # TPDOs show the drives leaving operation enabled).
        late = [d for _, d in rows[CYCLES * 6 // 10: CYCLES * 8 // 10]]
        assert late and all(d["statusword"] & 0x6F == 0x27 for d in late), "not operation enabled"
        assert rows[0][1]["statusword"] & 0x6F != 0x27
        # Enabled and controlled: some current flows.
        assert any(abs(d["current"]) > 0.0 for d in late)
    # The commands: CST (mode 10), enable operation (0x0F) late in the run, torque within 0x6072.
    for node in (1, 2):
        late = decoded[0x200 + node][len(decoded[0x200 + node]) * 3 // 4:]
        assert all(d["mode"] == "cyclic synchronous torque" for d in late)
        assert any(d["controlword"] & 0x0F == 0x0F for d in late)
        assert all(abs(d["target_torque"]) <= 1.92 + 1e-9 for d in late)
    forces = [d["fx"] for d in decoded[0x190]]
    assert all(abs(f) < 1000.0 for f in forces), max(forces, key=abs)
