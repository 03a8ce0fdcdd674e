"""Our userspace bus against real, unmodified python-can (`udp_multicast` interface).

Checks that frames python-can sends are printed exactly by `rigcan dump`, that frames
`rigcan send` sends reach python-can with the right id, data and flags, and that every datagram
we send is byte-for-byte what python-can itself would have packed for the same message.
"""

import select
import socket
import struct
import subprocess
import time

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import unpack_message

GROUP = "239.74.163.2"
KEYS = [
    "timestamp",
    "arbitration_id",
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "channel",
    "dlc",
    "data",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
]


def url(port):
    return f"udp://{GROUP}:{port}"


def python_bus(port):
    return can.Bus(interface="udp_multicast", channel=GROUP, port=port)


def candump_line(msg):
    """The candump line (without interface column) for a python-can message, written here
    independently of the Rust formatter."""
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    line = f"  {ident}   [{msg.dlc}]"
    if msg.is_remote_frame:
        return line + "  remote request"
    if msg.data:
        line += "  " + " ".join(f"{b:02X}" for b in msg.data)
    return line


def start_dump(rigcan_bin, port, count, timeout_ms=10000):
    proc = subprocess.Popen(
        [rigcan_bin, "dump", "--bus", url(port), "--count", str(count), "--timeout-ms", str(timeout_ms)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # Wait until it has joined the group, or frames sent now would be lost.
    ready, _, _ = select.select([proc.stderr], [], [], 10)
    assert ready, "rigcan dump did not start"
    line = proc.stderr.readline()
    assert "listening on" in line, line
    return proc


def sample_messages():
    msgs = []
    for n in range(9):
        msgs.append(can.Message(arbitration_id=0x100 + n, is_extended_id=False, data=bytes(range(0xA0, 0xA0 + n))))
    msgs += [
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b"\x01\x00"),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\xff" * 8),
        can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes(range(8))),
        can.Message(arbitration_id=0x123, is_extended_id=True, data=b"\xde\xad\xbe\xef"),
        can.Message(arbitration_id=0x0, is_extended_id=True, data=b""),
        can.Message(arbitration_id=0x701, is_extended_id=False, is_remote_frame=True, dlc=0),
        can.Message(arbitration_id=0x602, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x12345678, is_extended_id=True, is_remote_frame=True, dlc=4),
    ]
    return msgs


def test_frames_from_python_can_are_dumped_exactly(rigcan_bin, udp_port):
    msgs = sample_messages()
    proc = start_dump(rigcan_bin, udp_port, len(msgs))
    with python_bus(udp_port) as bus:
        for m in msgs:
            bus.send(m)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert out.splitlines() == [candump_line(m) for m in msgs]
    assert "undecodable" not in err


def test_dump_count_not_reached_is_an_error(rigcan_bin, udp_port):
    proc = start_dump(rigcan_bin, udp_port, 1, timeout_ms=200)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 2
    assert out == ""
    assert "timed out after 0 of 1 frames" in err


# (cansend text, arbitration_id, extended, remote, dlc, data, fd)
SENT = [
    ("123#DEADBEEF", 0x123, False, False, 4, b"\xde\xad\xbe\xef", False),
    ("7FF#", 0x7FF, False, False, 0, b"", False),
    ("000#0001020304050607", 0x000, False, False, 8, bytes(range(8)), False),
    ("1ABCDEF0#11.22.33", 0x1ABCDEF0, True, False, 3, b"\x11\x22\x33", False),
    ("00000042#AA", 0x42, True, False, 1, b"\xaa", False),
    ("123#R", 0x123, False, True, 0, b"", False),
    ("701#R1", 0x701, False, True, 1, b"", False),
    ("12345678#R8", 0x12345678, True, True, 8, b"", False),
    ("456##1" + "5A" * 12, 0x456, False, False, 12, b"\x5a" * 12, True),
]


def test_frames_from_rigcan_send_reach_python_can(rigcan_bin, udp_port):
    with python_bus(udp_port) as bus:
        res = subprocess.run(
            [rigcan_bin, "send", "--bus", url(udp_port)] + [s[0] for s in SENT],
            capture_output=True,
            text=True,
            timeout=20,
        )
        assert res.returncode == 0, res.stderr
        for text, ident, ext, rtr, dlc, data, fd in SENT:
            # python-can raises CanOperationError on a datagram it cannot accept.
            msg = bus.recv(timeout=5)
            assert msg is not None, f"python-can did not receive {text}"
            assert msg.arbitration_id == ident, text
            assert msg.is_extended_id == ext, text
            assert msg.is_remote_frame == rtr, text
            assert msg.dlc == dlc, text
            assert bytes(msg.data) == data, text
            assert msg.is_fd == fd, text
            assert not msg.is_error_frame and not msg.bitrate_switch and not msg.error_state_indicator
        assert bus.recv(timeout=0.3) is None, "unexpected extra frame"


def raw_listener(port):
    """A plain socket on the group, pinned to loopback, to look at the bytes on the wire."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind(("", port))
    mreq = socket.inet_aton(GROUP) + socket.inet_aton("127.0.0.1")
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
    sock.settimeout(5)
    return sock


def test_datagrams_are_byte_identical_to_python_can_packing(rigcan_bin, udp_port):
    sock = raw_listener(udp_port)
    try:
        res = subprocess.run(
            [rigcan_bin, "send", "--bus", url(udp_port)] + [s[0] for s in SENT],
            capture_output=True,
            text=True,
            timeout=20,
        )
        assert res.returncode == 0, res.stderr
        for text, *_ in SENT:
            raw, (src_ip, src_port) = sock.recvfrom(4096)
            d = msgpack.unpackb(raw, raw=False)
            assert list(d) == KEYS, text
            assert isinstance(d["timestamp"], float)
            assert d["channel"] is None
            # Re-packing the decoded dict the way python-can packs gives the very same bytes:
            # same key order, same integer widths, bin type for data.
            assert msgpack.packb(d, use_bin_type=True) == raw, text
            assert raw[raw.index(b"\xa4data") + 5] == 0xC4, "data must be bin8"
            # python-can's own unpacker with its checks on.
            unpack_message(raw, replace={"timestamp": 0.0}, check=True)
            # Sent from an ephemeral port, so that our receiver can tell its echo apart.
            assert src_ip == "127.0.0.1"
            assert src_port != udp_port
    finally:
        sock.close()


def test_bus_ignores_datagrams_python_can_would_reject(rigcan_bin, udp_port):
    proc = start_dump(rigcan_bin, udp_port, 1, timeout_ms=5000)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
    try:
        bad = {k: False for k in KEYS}
        bad.update(timestamp=0.0, arbitration_id=0x800, channel=None, dlc=0, data=b"")
        sender.sendto(msgpack.packb(bad, use_bin_type=True), (GROUP, udp_port))
        sender.sendto(b"\x00garbage", (GROUP, udp_port))
        time.sleep(0.05)
        with python_bus(udp_port) as bus:
            bus.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01"))
        out, err = proc.communicate(timeout=10)
    finally:
        sender.close()
    assert proc.returncode == 0, err
    assert out.splitlines() == ["  010   [1]  01"]
    assert "2 undecodable datagrams skipped" in err


@pytest.mark.parametrize(
    "args, needle",
    [
        (["send", "--bus", "udp://239.74.163.2:45999", "123DEAD"], "missing '#'"),
        (["send", "--bus", "udp://239.74.163.2:45999", "123#001122334455667788"], "too much data"),
        (["send", "--bus", "udp://239.74.163.2:45999", "20000000#00"], "above 1FFFFFFF"),
        (["send", "--bus", "udp://10.1.2.3:45999", "123#00"], "not a multicast address"),
        (["send", "--bus", "udp://239.74.163.2:0", "123#00"], "bad port"),
        (["dump", "--bus", "tcp://239.74.163.2:1"], "unknown scheme"),
        (["dump", "--bus", "socketcan:vcan0", "--timeout-ms", "10"], "udp://239.74.163.2:43113"),
    ],
)
def test_bad_input_exits_nonzero_with_a_clear_message(rigcan_bin, private_netns, args, needle):
    res = subprocess.run([rigcan_bin] + args, capture_output=True, text=True, timeout=20)
    assert res.returncode != 0
    assert needle in res.stderr, res.stderr
    assert res.stdout == ""
