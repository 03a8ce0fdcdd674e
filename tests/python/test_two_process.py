"""A two-process run (plant-emulator + target-rt in lockstep) recorded by python-can's own
`can.logger` and decoded with `cantools` from tests/python/data/rig.dbc: an outside view of the
frames our processes put on the bus."""

import pathlib
import re
import signal
import socket
import sys
import time
from types import SimpleNamespace

import can
import cantools
import pytest

GROUP = "239.74.163.2"
DBC = pathlib.Path(__file__).parent / "data" / "rig.dbc"
CYCLES = 500
SYNC_COUNTER_OVERFLOW = 240


def bus_url(port):
    return f"udp://{GROUP}:{port}"


class CountingListener(can.Listener):
    def __init__(self):
        self.count = 0

    def on_message_received(self, msg):
        self.count += 1


def wait_quiet(read_count, quiet=0.3, timeout=10.0):
    """Waits until `read_count()` has not changed for `quiet` seconds (the recorder caught up)."""
    deadline = time.monotonic() + timeout
    last, since = read_count(), time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.05)
        now = read_count()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return
    pytest.fail("the recorder never went quiet")


class ApiRecorder:
    """python-can's `can.Logger` behind a `can.Notifier`, in this process. Its socket gets a 4 MB
    receive buffer: the kernel default (~200 kB, about 270 datagrams) is less than an unpaced
    lockstep run puts on the bus while Python is busy writing, and python-can 4.6.1 has no option
    for it (hence the private attribute)."""

    def __init__(self, log_path, port):
        self.bus = can.Bus(interface="udp_multicast", channel=GROUP, port=port)
        self.bus._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.counter = CountingListener()
        self.writer = can.Logger(log_path)
        self.notifier = can.Notifier(self.bus, [self.writer, self.counter], timeout=0.05)

    def stop(self):
        wait_quiet(lambda: self.counter.count)
        self.notifier.stop()
        self.writer.stop()
        self.bus.shutdown()


class CliRecorder:
    """`python -m can.logger`, unmodified, as a child process (lossy under an unpaced burst)."""

    def __init__(self, log_path, port, spawn):
        self.log_path = log_path
        self.proc = spawn(
            [sys.executable, "-u", "-m", "can.logger", "-i", "udp_multicast", "-c", GROUP, "-f", log_path,
             "--bus-kwargs", f"port={port}"],
            "can-logger",
        )
        self.proc.wait_output("Can Logger (Started on", timeout=20, stream="stdout")

    def stop(self):
        wait_quiet(lambda: self.log_path.stat().st_size if self.log_path.exists() else 0)
        # The logger flushes and closes the file on Ctrl-C (slow to exit on a loaded machine: a
        # CI run once needed more than 10 s).
        assert self.proc.signal(signal.SIGINT, timeout=45) == 0, self.proc.stderr()


@pytest.fixture
def recorded_run(plant_bin, target_bin, udp_port, spawn, tmp_path, request):
    """Runs the rig for CYCLES lockstep cycles while a python-can recorder (the test's parameter:
    (recorder, file suffix)) writes the bus into a log file; returns the messages read back with
    `can.LogReader`, the recorder kind, and both processes."""
    kind, suffix = getattr(request, "param", ("api", ".log"))
    log_path = tmp_path / f"run{suffix}"
    recorder = ApiRecorder(log_path, udp_port) if kind == "api" else CliRecorder(log_path, udp_port, spawn)
    stopped = False
    try:
        plant = spawn(
            [plant_bin, "--bus", bus_url(udp_port), "--mode", "lockstep", "--idle-exit-s", "5", "--rt-priority", "0"],
            "plant",
        )
        plant.wait_output("plant-emulator: 2 axes on", timeout=10)
        target = spawn(
            [target_bin, "--bus", bus_url(udp_port), "--mode", "lockstep", "--cycles", str(CYCLES),
             "--rt-priority", "0", "--report", tmp_path / "report.json"],
            "target-rt",
        )
        code = target.wait(timeout=60)
        assert code == 0, f"target-rt exited {code}: {target.stdout()!r} {target.stderr()!r}"
        recorder.stop()
        stopped = True
        assert plant.signal(signal.SIGTERM, timeout=10) == 0, plant.stderr()
    finally:
        if not stopped and kind == "api":
            recorder.notifier.stop()
            recorder.bus.shutdown()
    with can.LogReader(log_path) as reader:
        msgs = list(reader)
    assert msgs, f"empty log {log_path}"
    return SimpleNamespace(msgs=msgs, kind=kind, plant=plant, target=target)


def frames(msgs, can_id):
    return [m for m in msgs if m.arbitration_id == can_id and not m.is_extended_id and not m.is_error_frame]


@pytest.mark.parametrize("recorded_run", [("api", ".log"), ("api", ".asc"), ("cli", ".log")], indirect=True)
def test_log_holds_sync_rpdo1_and_tpdo1_with_their_lengths(recorded_run):
    msgs = recorded_run.msgs
    # The API recorder has the buffer to keep every frame; the CLI one drops silently when
    # the run outpaces it, so there only presence counts.
    least = CYCLES if recorded_run.kind == "api" else 1
    # SYNC carries the CiA 301 counter (0x1019 = rig_profile::SYNC_COUNTER_OVERFLOW), so 1 byte.
    for can_id, length in ((0x080, 1), (0x201, 5), (0x202, 5), (0x181, 8), (0x182, 8), (0x190, 8)):
        got = frames(msgs, can_id)
        assert len(got) >= least, f"{can_id:03X}: only {len(got)} frames"
        lengths = {m.dlc for m in got}
        assert lengths == {length}, f"{can_id:03X}: lengths {lengths}"
        assert all(not m.is_remote_frame and not m.is_fd for m in got)
    counters = [m.data[0] for m in frames(msgs, 0x080)]
    assert set(counters) <= set(range(1, SYNC_COUNTER_OVERFLOW + 1)), sorted(set(counters))
    steps = [(b - a) % SYNC_COUNTER_OVERFLOW for a, b in zip(counters, counters[1:])]
    if recorded_run.kind == "api":
        assert set(steps) == {1}, "SYNC counter must count up by one, wrapping after 240"
        assert CYCLES > SYNC_COUNTER_OVERFLOW and SYNC_COUNTER_OVERFLOW in counters, "no wrap seen"
        assert counters[0] == 1, "the first SYNC counts 1"
    # Each cycle sends its RPDOs before the SYNC (design: they take effect at this SYNC).
    master_ids = {0x000, 0x080, 0x201, 0x202, 0x301, 0x302, 0x601, 0x602, 0x610}
    from_master = [m.arbitration_id for m in msgs if m.arbitration_id in master_ids]
    before_sync = [prev for prev, cur in zip(from_master, from_master[1:]) if cur == 0x080]
    if recorded_run.kind == "api":
        assert before_sync and set(before_sync) == {0x202}, "RPDOs must precede SYNC"
    # Bring-up is in the log too: the master's NMT reset, every node's boot-up, SDO traffic.
    assert any(bytes(m.data) == b"\x82\x00" for m in frames(msgs, 0x000)), "no NMT reset communication"
    for node in (1, 2, 0x10):
        assert any(bytes(m.data) == b"\x00" for m in frames(msgs, 0x700 + node)), f"no boot-up of {node:#x}"
    assert frames(msgs, 0x601) and frames(msgs, 0x581)
    assert not frames(msgs, 0x081) and not frames(msgs, 0x082), "unexpected EMCY"
    # The plant counted every SYNC the master sent.
    syncs = int(re.search(r"plant-emulator: (\d+) SYNCs", recorded_run.plant.stderr()).group(1))
    if recorded_run.kind == "api":
        assert syncs == len(frames(msgs, 0x080))


def test_tpdo1_decodes_with_dbc_to_operation_enabled_late_in_the_run(recorded_run):
    msgs = recorded_run.msgs
    db = cantools.database.load_file(DBC)
    for can_id in (0x181, 0x182):
        tpdos = frames(msgs, can_id)
        assert len(tpdos) >= CYCLES, f"{can_id:03X}: only {len(tpdos)} frames"
        decoded = [db.decode_message(can_id, bytes(m.data)) for m in tpdos]
        # Late in the run, before the stop at the end disables the drives.
        late = decoded[len(decoded) * 3 // 4 : len(decoded) * 9 // 10]
        assert late
        for d in late:
            assert d["statusword"] & 0x6F == 0x27, f"{can_id:03X}: statusword {d['statusword']:#06x}"
            assert d["statusword"] & 0x0200, "remote bit"
        # Early frames (before enable) are not operation enabled: the check above can tell.
        assert decoded[0]["statusword"] & 0x6F != 0x27
        # The DBC agrees with a hand decode of the same bytes.
        raw = bytes(tpdos[-1].data)
        last = decoded[-1]
        assert last["statusword"] == int.from_bytes(raw[0:2], "little")
        assert last["position"] == int.from_bytes(raw[2:6], "little", signed=True)
        assert last["current"] == int.from_bytes(raw[6:8], "little", signed=True)
