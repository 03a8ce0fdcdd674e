"""Vendor drives emulated from their own EDS (`plant-emulator --node ID=FILE.eds`, issue 28).

python canopen's `import_od` of the same file is the oracle: every object it reads with a
default uploads as exactly that default, and a mode of operation the file does not claim is
refused. The files are the vendors' (RIG_EDS_DIR, default ../shared/data/eds beside the repo).
"""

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
# What the plant claims when a file states no modes at all (plant-emulator/src/eds_node.rs).
DEFAULT_SUPPORTED_MODES = 0x3A5
# Actual values the emulated axis writes (statusword, positions, velocity): live, not defaults.
LIVE = {0x6041, 0x6063, 0x6064, 0x606C}
MODE_BITS = {1: 0, 2: 1, 3: 2, 4: 3, 6: 5, 7: 6, 8: 7, 9: 8, 10: 9, 11: 10}


def test_the_five_vendor_files_are_there():
    assert len(FILES) == 5, f"expected the five vendor EDS files in {EDS_DIR} (set RIG_EDS_DIR)"


@pytest.fixture
def vendor(request, plant_bin, udp_port, spawn):
    eds = request.param
    network = canopen.Network()
    node = canopen.RemoteNode(NODE, str(eds))
    network.add_node(node)
    booted = threading.Event()
    network.subscribe(0x700 + NODE, lambda cob, data, ts: booted.set() if bytes(data) == b"\x00" else None)
    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)
    try:
        argv = [plant_bin, "--bus", f"udp://{GROUP}:{udp_port}", "--mode", "realtime", "--idle-exit-s", "10",
                "--rt-priority", "0", "--node", f"{NODE}={eds}"]
        plant = spawn(argv, "plant")
        assert booted.wait(10), f"no boot-up of node {NODE}: {plant.stderr()!r}"
        yield node, plant
        assert plant.alive(), f"plant died: {plant.stderr()!r}"
        assert plant.signal(signal.SIGTERM, timeout=10) == 0, plant.stderr()
    finally:
        network.disconnect()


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
