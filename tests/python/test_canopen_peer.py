"""The emulated rig against real, unmodified python `canopen` and python-can as independent peers.

A `canopen.Network` master loads the drive's EDS (written by `plant-emulator --write-eds`) and
talks SDO, NMT, heartbeat and PDO to the running plant over python-can's `udp_multicast`
interface; a raw python-can bus then feeds the plant malformed and unexpected frames.
"""

import random
import re
import signal
import statistics
import subprocess
import threading
import time
from types import SimpleNamespace

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

GROUP = "239.74.163.2"
DEVICE_TYPE_SERVO_DRIVE = 0x00020192
DRIVE_NAME = "EULRR emulated servo drive"
VALUE_RANGE_ABORTS = (0x06090030, 0x06090031, 0x06090032)
NMT_STATE_BYTE = {"PRE-OPERATIONAL": 0x7F, "OPERATIONAL": 0x05, "STOPPED": 0x04}


def plant_argv(plant_bin, port, mode):
    # --rt-priority 0: the peers share 2 cores with other builds; no SCHED_FIFO needed here.
    return [plant_bin, "--bus", f"udp://{GROUP}:{port}", "--mode", mode, "--idle-exit-s", "5", "--rt-priority", "0"]


def exit_summary(stderr):
    """(syncs, frames in, malformed) from the plant's exit line."""
    m = re.search(r"plant-emulator: (\d+) SYNCs, (\d+) frames in, (\d+) malformed", stderr)
    assert m, f"no exit summary in stderr: {stderr!r}"
    return tuple(int(g) for g in m.groups())


def stop_plant(plant):
    code = plant.signal(signal.SIGTERM, timeout=10)
    assert code == 0, f"plant exited with {code}: {plant.stderr()!r}"
    return exit_summary(plant.stderr())


@pytest.fixture(scope="module")
def eds_dir(plant_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("eds")
    res = subprocess.run([plant_bin, "--write-eds", str(out)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert (out / "eulrr-drive.eds").is_file() and (out / "eulrr-force-sensor.eds").is_file()
    return out


@pytest.fixture
def rig(plant_bin, eds_dir, udp_port, spawn):
    """A canopen master with drive 1 (from our EDS) and a running plant in realtime mode (so that
    heartbeats run on the wall clock). Listens before the plant starts, so the boot-up is seen."""
    network = canopen.Network()
    node = network.add_node(1, str(eds_dir / "eulrr-drive.eds"))
    frames = {}  # can id -> [(time, bytes)] for the ids the tests watch
    lock = threading.Lock()

    def watch(can_id):
        frames.setdefault(can_id, [])

        def record(cob_id, data, timestamp):
            with lock:
                frames[cob_id].append((time.monotonic(), bytes(data)))

        network.subscribe(can_id, record)

    for can_id in (0x081, 0x581, 0x701, 0x702, 0x710):
        watch(can_id)

    def seen(can_id):
        with lock:
            return list(frames[can_id])

    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)
    try:
        plant = spawn(plant_argv(plant_bin, udp_port, "realtime"), "plant")
        deadline = time.monotonic() + 10
        while not all(seen(i) for i in (0x701, 0x702, 0x710)) and time.monotonic() < deadline:
            time.sleep(0.005)
        for can_id in (0x701, 0x702, 0x710):
            first = seen(can_id)
            assert first, f"no boot-up on {can_id:03X}; plant stderr: {plant.stderr()!r}"
            assert first[0][1] == b"\x00", f"first frame on {can_id:03X} is no boot-up: {first[0][1].hex()}"
        yield SimpleNamespace(network=network, node=node, plant=plant, seen=seen)
        # Whatever the test did, the plant is still up and exits cleanly on SIGTERM.
        assert plant.alive(), f"plant died: {plant.stderr()!r}"
        stop_plant(plant)
    finally:
        network.disconnect()


def abort_code(fn):
    with pytest.raises(SdoAbortedError) as err:
        fn()
    return err.value.code


def test_sdo_reads_identity_status_and_segmented_name(rig):
    node = rig.node
    assert node.sdo[0x1000].raw == DEVICE_TYPE_SERVO_DRIVE
    assert node.sdo[0x1018][1].raw == 0x0EAA
    sw = node.sdo[0x6041].raw
    # Fresh drive: "switch on disabled" (bits 0-3 clear, bit 6 set), remote (bit 9).
    assert sw & 0x4F == 0x40, hex(sw)
    assert sw & 0x0200, hex(sw)

    before = len(rig.seen(0x581))
    assert node.sdo[0x1008].raw == DRIVE_NAME
    replies = [data for _, data in rig.seen(0x581)[before:]]
    # Initiate upload response: scs 2, not expedited (e=0), size indicated (s=1), then
    # ceil(26 / 7) = 4 upload segments (scs 0), only the last with c=1.
    assert replies[0][0] == 0x41, replies[0].hex()
    assert int.from_bytes(replies[0][4:8], "little") == len(DRIVE_NAME)
    segments = replies[1:]
    assert len(segments) == 4, [s.hex() for s in segments]
    assert all(s[0] >> 5 == 0 for s in segments)
    assert [s[0] & 0x01 for s in segments] == [0, 0, 0, 1]
    assert [s[0] >> 4 & 1 for s in segments] == [0, 1, 0, 1], "toggle bit must alternate"
    # Same object read the plain canopen way, by name from the EDS.
    assert node.sdo["Manufacturer device name"].raw == DRIVE_NAME


def test_sdo_write_mode_range_and_access_aborts(rig):
    node = rig.node
    for mode in (8, 9, 10):
        node.sdo[0x6060].raw = mode
        assert node.sdo[0x6060].raw == mode
    for bad in (7, 11, 0, -1, 127):
        # CiA 301 value-range family: 0x06090030 (exceeded), 0x06090031 (too high), 0x06090032
        # (too low). The drive answers exactly 0x06090030 (see the test below).
        assert abort_code(lambda: setattr(node.sdo[0x6060], "raw", bad)) in VALUE_RANGE_ABORTS, bad
    assert node.sdo[0x6060].raw == 10, "a refused write must leave the value alone"

    # Read-only objects.
    assert abort_code(lambda: node.sdo.download(0x6041, 0, b"\x00\x00")) == 0x06010002
    assert abort_code(lambda: node.sdo.download(0x1000, 0, b"\x00\x00\x00\x00")) == 0x06010002
    # Missing object, missing sub-index.
    assert abort_code(lambda: node.sdo.upload(0x2FFF, 0)) == 0x06020000
    assert abort_code(lambda: node.sdo.download(0x2FFF, 0, b"\x01")) == 0x06020000
    assert abort_code(lambda: node.sdo.upload(0x1018, 0x42)) == 0x06090011
    # Length that does not match the data type (I8 written with 2 bytes).
    assert abort_code(lambda: node.sdo.download(0x6060, 0, b"\x09\x00")) in (0x06070010, 0x06070012)
    assert node.sdo[0x6060].raw == 10
    # The node is still fine after all the aborts.
    assert node.sdo[0x1000].raw == DEVICE_TYPE_SERVO_DRIVE


@pytest.mark.parametrize("bad", [7, 11])
def test_mode_out_of_range_abort_code_is_value_range_exceeded(rig, bad):
    assert abort_code(lambda: setattr(rig.node.sdo[0x6060], "raw", bad)) == 0x06090030


def wait_state(node, want, timeout=2.0):
    """Waits for a heartbeat that reports `want` (a heartbeat already on its way when the command
    went out may still report the old state)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if node.nmt.wait_for_heartbeat(timeout=max(deadline - time.monotonic(), 0.01)) == want:
                return
        except canopen.nmt.NmtError:
            break
    pytest.fail(f"no heartbeat reporting {want} within {timeout} s (last state {node.nmt.state})")


def heartbeat_states_since(rig, can_id, t0):
    return [data[0] for t, data in rig.seen(can_id) if t >= t0]


def test_nmt_states_observed_by_heartbeat(rig):
    node = rig.node
    wait_state(node, "PRE-OPERATIONAL")

    # Heartbeat period: 100 ms of wall time in realtime mode.
    t0 = time.monotonic()
    while len([t for t, _ in rig.seen(0x701) if t >= t0]) < 6:
        assert time.monotonic() - t0 < 3, "heartbeats stopped"
        time.sleep(0.02)
    stamps = [t for t, _ in rig.seen(0x701) if t >= t0]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert 0.07 < statistics.median(gaps) < 0.14, gaps

    for state in ("OPERATIONAL", "STOPPED", "PRE-OPERATIONAL", "OPERATIONAL"):
        node.nmt.state = state
        wait_state(node, state)
        t_state = time.monotonic()
        if state == "STOPPED":
            # No SDO in stopped.
            with pytest.raises(SdoCommunicationError):
                node.sdo[0x1000].raw
        else:
            assert node.sdo[0x1000].raw == DEVICE_TYPE_SERVO_DRIVE
        # The command addressed node 1 only: node 2 and the sensor stay pre-operational.
        deadline = time.monotonic() + 1
        while not (heartbeat_states_since(rig, 0x702, t_state) and heartbeat_states_since(rig, 0x710, t_state)):
            assert time.monotonic() < deadline, "no heartbeat of node 2 / 0x10"
            time.sleep(0.01)
        assert set(heartbeat_states_since(rig, 0x702, t_state)) == {0x7F}
        assert set(heartbeat_states_since(rig, 0x710, t_state)) == {0x7F}
        # And node 1's own heartbeat byte says exactly this state.
        assert heartbeat_states_since(rig, 0x701, t_state)[-1:] in ([], [NMT_STATE_BYTE[state]])


def reset_and_wait_bootup(node, command):
    # Hold the heartbeat condition while sending, so that a boot-up arriving before
    # wait_for_bootup() starts waiting cannot be missed (the condition's lock is re-entrant).
    with node.nmt.state_update:
        node.nmt.state = command
        node.nmt.wait_for_bootup(timeout=3)


@pytest.mark.parametrize("command", ["RESET COMMUNICATION", "RESET"])
def test_nmt_reset_sends_bootup_and_returns_to_preoperational(rig, command):
    node = rig.node
    node.nmt.state = "OPERATIONAL"
    wait_state(node, "OPERATIONAL")
    node.sdo[0x6060].raw = 9
    t0 = time.monotonic()
    reset_and_wait_bootup(node, command)
    assert [d for t, d in rig.seen(0x701) if t >= t0][:1] == [b"\x00"], "boot-up must be the first frame after the reset"
    wait_state(node, "PRE-OPERATIONAL")
    assert node.sdo[0x1000].raw == DEVICE_TYPE_SERVO_DRIVE
    # Reset communication keeps application objects; reset node (application) restores them.
    assert node.sdo[0x6060].raw == (9 if command == "RESET COMMUNICATION" else 10)
    # Other nodes did not reboot.
    assert [d for t, d in rig.seen(0x702) if t >= t0 and d == b"\x00"] == []


def test_nmt_reset_communication_restores_communication_objects(rig):
    """CiA 301: reset communication sets the communication area (0x1000-0x1FFF) to its power-on
    values."""
    node = rig.node
    assert node.sdo[0x1017].raw == 100
    node.sdo[0x1017].raw = 250
    assert node.sdo[0x1017].raw == 250
    reset_and_wait_bootup(node, "RESET COMMUNICATION")
    assert node.sdo[0x1017].raw == 100


def test_pdo_configuration_read_by_canopen(rig):
    node = rig.node
    node.tpdo.read()
    node.rpdo.read()

    def layout(pdo):
        return [(v.index, v.subindex, v.length) for v in pdo.map]

    t1 = node.tpdo[1]
    assert t1.cob_id == 0x181 and t1.enabled and t1.trans_type == 1
    assert layout(t1) == [(0x6041, 0, 16), (0x6064, 0, 32), (0x6078, 0, 16)]
    t2 = node.tpdo[2]
    assert t2.cob_id == 0x281 and not t2.enabled
    assert layout(t2) == [(0x606C, 0, 32), (0x6077, 0, 16), (0x6061, 0, 8)]
    r1 = node.rpdo[1]
    assert r1.cob_id == 0x201 and r1.enabled and r1.trans_type == 1
    assert layout(r1) == [(0x6040, 0, 16), (0x6071, 0, 16), (0x6060, 0, 8)]
    r2 = node.rpdo[2]
    assert r2.cob_id == 0x301 and layout(r2) == [(0x607A, 0, 32), (0x60FF, 0, 32)]


def test_pdo_remapped_and_enabled_by_canopen_is_sent_at_sync(rig):
    """canopen's PdoMap.save() (disable, trans type, clear map, write entries, set count, enable)
    reconfigures TPDO2 by SDO; the node must send the new layout at the next SYNC."""
    node, network = rig.node, rig.network
    node.tpdo.read()
    t2 = node.tpdo[2]
    t2.clear()
    t2.add_variable(0x6061)
    t2.add_variable(0x6041)
    t2.trans_type = 1
    t2.enabled = True
    t2.save()
    assert node.sdo[0x1801][1].raw & 0x8000_07FF == 0x281  # valid now (bit 30: no RTR)
    assert node.sdo[0x1A01][0].raw == 2
    assert node.sdo[0x1A01][1].raw == 0x6061_0008
    node.nmt.state = "OPERATIONAL"
    wait_state(node, "OPERATIONAL")
    with t2.receive_condition:
        network.sync.transmit()
        t2.receive_condition.wait(1.0)
        assert t2.is_received, "no TPDO2 after SYNC"
    assert len(t2.data) == 3
    assert t2["Modes of operation display"].raw == 10
    assert t2["Statusword"].raw & 0x4F == 0x40


def test_heartbeat_period_follows_0x1017(rig):
    node = rig.node

    def median_gap(n=5, timeout=3.0):
        t0 = time.monotonic()
        while len(stamps := [t for t, _ in rig.seen(0x701) if t >= t0]) < n + 1:
            assert time.monotonic() - t0 < timeout, f"only {len(stamps)} heartbeats"
            time.sleep(0.01)
        return statistics.median(b - a for a, b in zip(stamps, stamps[1:]))

    node.sdo[0x1017].raw = 40
    assert 0.025 < median_gap() < 0.06
    node.sdo[0x1017].raw = 0  # producer off
    time.sleep(0.1)
    t0 = time.monotonic()
    time.sleep(0.35)
    assert [t for t, _ in rig.seen(0x701) if t >= t0] == [], "heartbeat 0 must stop the producer"
    assert [t for t, _ in rig.seen(0x702) if t >= t0], "node 2 keeps its heartbeat"


def test_pdo_cob_id_change_while_valid_is_refused(rig):
    node = rig.node
    assert node.sdo[0x1800][1].raw == 0x4000_0181
    assert abort_code(lambda: setattr(node.sdo[0x1800][1], "raw", 0x4000_0185)) == 0x06090030
    assert node.sdo[0x1800][1].raw == 0x4000_0181


def test_cia402_enable_through_canopen_pdos(rig):
    """Enables the drive with canopen's own RPDO/TPDO/SYNC objects: synchronous RPDOs take effect
    at the SYNC after they arrive, and TPDO1 reports the state at each SYNC."""
    node, network = rig.node, rig.network
    node.tpdo.read()
    node.rpdo.read()
    node.nmt.state = "OPERATIONAL"
    wait_state(node, "OPERATIONAL")
    t1, r1 = node.tpdo[1], node.rpdo[1]
    r1["Modes of operation"].raw = 10
    r1["Target torque"].raw = 0

    def sync_and_statusword():
        with t1.receive_condition:
            network.sync.transmit()
            t1.receive_condition.wait(1.0)
            assert t1.is_received, "no TPDO1 after SYNC"
            t1.is_received = False
        return t1["Statusword"].raw

    def command(controlword):
        r1["Controlword"].raw = controlword
        r1.transmit()
        sync_and_statusword()  # sampled before this SYNC applied the RPDO
        return sync_and_statusword()

    assert sync_and_statusword() & 0x4F == 0x40  # switch on disabled
    assert command(0x06) & 0x6F == 0x21  # ready to switch on
    assert command(0x07) & 0x6F == 0x23  # switched on
    assert command(0x0F) & 0x6F == 0x27  # operation enabled
    assert node.sdo[0x6061].raw == 10
    assert command(0x00) & 0x4F == 0x40  # disable voltage
    assert rig.seen(0x081) == [], "no EMCY expected"


# --- bad input -------------------------------------------------------------------------------


def recv_matching(bus, can_id, timeout=1.0):
    """The next frame with `can_id`, skipping others; None after `timeout`."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == can_id and not msg.is_extended_id:
            return msg
    return None


def drain(bus, quiet=0.2):
    """Every frame until the bus is quiet for `quiet` seconds."""
    got = []
    while (msg := bus.recv(timeout=quiet)) is not None:
        got.append(msg)
    return got


def std(can_id, data):
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=bytes(data))


def sdo_read(bus, node_id, index, sub=0):
    bus.send(std(0x600 + node_id, [0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0]))
    msg = recv_matching(bus, 0x580 + node_id)
    assert msg is not None, f"node {node_id:#x} did not answer an SDO read of {index:04X}:{sub}"
    return bytes(msg.data)


def random_frames(rng, n):
    fd_lens = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]
    for _ in range(n):
        kind = rng.random()
        if kind < 0.05:
            yield can.Message(arbitration_id=rng.randrange(1, 0x800), is_extended_id=False, is_remote_frame=True, dlc=rng.randrange(9))
        elif kind < 0.10:
            size = rng.choice(fd_lens)
            yield can.Message(arbitration_id=rng.randrange(1, 0x800), is_extended_id=False, is_fd=True, data=rng.randbytes(size))
        elif kind < 0.20:
            yield can.Message(arbitration_id=rng.randrange(0x2000_0000), is_extended_id=True, data=rng.randbytes(rng.randrange(9)))
        else:
            # Never id 0 (NMT): a random reset or stop would change what the end of the test checks.
            yield std(rng.randrange(1, 0x800), rng.randbytes(rng.randrange(9)))


def test_bad_input_is_answered_or_ignored_and_never_crashes(plant_bin, udp_port, spawn):
    with can.Bus(interface="udp_multicast", channel=GROUP, port=udp_port) as bus:
        plant = spawn(plant_argv(plant_bin, udp_port, "lockstep"), "plant")
        for node_id in (1, 2, 0x10):
            boot = recv_matching(bus, 0x700 + node_id, timeout=10)
            assert boot is not None and bytes(boot.data) == b"\x00", plant.stderr()
        drain(bus, quiet=0.05)

        # SDO with the unknown command specifier 7: abort 0x05040001. An unknown command has no
        # multiplexer of its own, so the node may echo bytes 1-3 or send zeros (ours: zeros).
        for ccs_byte in (0xE0, 0xFF):
            bus.send(std(0x601, [ccs_byte, 0x00, 0x10, 0x00, 0, 0, 0, 0]))
            reply = recv_matching(bus, 0x581)
            assert reply is not None, f"no answer to command byte {ccs_byte:#04x}"
            data = bytes(reply.data)
            assert data[0] == 0x80 and data[4:] == bytes([0x01, 0x00, 0x04, 0x05]), data.hex()
            assert data[1:4] in (b"\x00\x00\x00", b"\x00\x10\x00"), data.hex()

        # SDO requests shorter than 8 bytes: refused with 0x05040001, never taken as a read.
        for short in ([0x40, 0x00, 0x10], [0x40, 0x00, 0x10, 0x00, 0, 0, 0]):
            bus.send(std(0x601, short))
            reply = recv_matching(bus, 0x581)
            assert reply is not None, f"no answer to {bytes(short).hex()}"
            assert bytes(reply.data) == bytes([0x80, 0, 0, 0, 0x01, 0x00, 0x04, 0x05]), bytes(reply.data).hex()
        # A segment request without a transfer in progress.
        bus.send(std(0x601, [0x60, 0, 0, 0, 0, 0, 0, 0]))
        reply = recv_matching(bus, 0x581)
        assert reply is not None and reply.data[0] == 0x80 and bytes(reply.data[4:]) == bytes([1, 0, 4, 5])
        assert sdo_read(bus, 1, 0x1000) == bytes([0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00])

        # RPDO1 of the wrong length: ignored in pre-operational (PDOs are off there) ...
        bus.send(std(0x201, [0x06, 0x00, 0x00]))
        assert recv_matching(bus, 0x081, timeout=0.3) is None
        # ... EMCY 0x8210 (too short) / 0x8220 (too long), error register 0x11 (communication,
        # and bit 0 "generic", which CiA 301 sets whenever any error is set), in operational.
        bus.send(std(0x000, [0x01, 0x01]))
        time.sleep(0.05)
        bus.send(std(0x201, [0x06, 0x00, 0x00]))
        emcy = recv_matching(bus, 0x081)
        assert emcy is not None and bytes(emcy.data) == bytes([0x10, 0x82, 0x11, 0, 0, 0, 0, 0])
        bus.send(std(0x201, [0x06, 0x00, 0x00, 0x00, 0x0A, 0x00, 0x00, 0x00]))
        emcy = recv_matching(bus, 0x081)
        assert emcy is not None and bytes(emcy.data) == bytes([0x20, 0x82, 0x11, 0, 0, 0, 0, 0])
        assert sdo_read(bus, 1, 0x1001) == bytes([0x4F, 0x01, 0x10, 0x00, 0x11, 0x00, 0x00, 0x00])
        # Node 2 was not addressed.
        assert recv_matching(bus, 0x082, timeout=0.1) is None

        # SYNCs with a wrong length are malformed (counted), not a period.
        bus.send(std(0x080, [0x01, 0x02]))
        bus.send(std(0x080, bytes(8)))

        # Random ids, lengths and kinds, in bursts the plant's socket can take.
        rng = random.Random(0x5EED)
        for i, msg in enumerate(random_frames(rng, 3000)):
            bus.send(msg)
            if i % 100 == 99:
                time.sleep(0.005)
                assert plant.alive(), plant.stderr()
        drain(bus)
        assert plant.alive(), plant.stderr()

        # Every node still answers.
        for node_id, device_type in ((1, 0x00020192), (2, 0x00020192), (0x10, 0x00000194)):
            reply = sdo_read(bus, node_id, 0x1000)
            assert reply[:4] == bytes([0x43, 0x00, 0x10, 0x00]), reply.hex()
            assert int.from_bytes(reply[4:], "little") == device_type

    syncs, frames_in, malformed = stop_plant(plant)
    assert malformed >= 2
    assert frames_in > 1000
    print(plant.stderr())
