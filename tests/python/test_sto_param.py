"""STO from the plant's online parameter `node.<id>.sto_low` (issue 28), through the plant's
real HTTP control plane and a python canopen master: `PATCH /params` while running holds the
STO input of an emulated vendor drive low (applied at the next SYNC): enable is refused
(SWITCH ON DISABLED, warning bit 7), released the drive enables and moves, dropped again while
enabled the drive faults with EMCY 0x5400 (no STO in its quirk profile). The plant's truth side
(torque off in that tick) is tested in plant-emulator/tests/sto_param.rs."""

import json
import signal
import socket
import threading
import time
import urllib.request

import canopen

from test_vendor_eds import FILES, GROUP, NODE, wait_for


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def patch(port, body):
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}/params",
        data=json.dumps(body).encode(),
        method="PATCH",
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=5) as r:
        return json.loads(r.read())


def test_sto_low_from_patch_params(plant_bin, udp_port, spawn):
    eds = next(p for p in FILES if p.name.startswith("faulhaber"))
    http = free_port()
    network = canopen.Network()
    node = canopen.BaseNode402(NODE, str(eds))
    node.sdo.RESPONSE_TIMEOUT = 2.0
    network.add_node(node)
    booted = threading.Event()
    emcy = []
    network.subscribe(0x700 + NODE, lambda cob, data, ts: booted.set() if bytes(data) == b"\x00" else None)
    network.subscribe(0x80 + NODE, lambda cob, data, ts: emcy.append(int.from_bytes(bytes(data)[:2], "little")))
    network.connect(interface="udp_multicast", channel=GROUP, port=udp_port)
    try:
        plant = spawn([plant_bin, "--bus", f"udp://{GROUP}:{udp_port}", "--mode", "realtime",
                       "--idle-exit-s", "10", "--rt-priority", "0", "--http", f"127.0.0.1:{http}",
                       "--node", f"{NODE}={eds}"], "plant")
        assert booted.wait(10), plant.stderr()
        # The plant swaps parameter snapshots in at SYNCs.
        network.sync.start(0.01)
        assert patch(http, {f"node.{NODE}.sto_low": True})["changed"] == [f"node.{NODE}.sto_low"]
        time.sleep(0.3)
        node.sdo[0x6060].raw = 3
        node.sdo[0x6083].raw = 20000
        node.sdo[0x6084].raw = 20000
        node.sdo[0x6040].raw = 0x06
        time.sleep(0.3)
        sw = node.sdo[0x6041].raw
        assert sw & 0x4F == 0x40, f"switch on disabled while STO is low: {sw:04X}"
        assert sw & 0x80, f"warning while STO is low: {sw:04X}"
        patch(http, {f"node.{NODE}.sto_low": False})
        assert wait_for(lambda: node.sdo[0x6041].raw & 0x6F == 0x21, 5), f"{node.sdo[0x6041].raw:04X}"
        for cw in (0x07, 0x0F):
            node.sdo[0x6040].raw = cw
            time.sleep(0.05)
        assert wait_for(lambda: node.sdo[0x6041].raw & 0x6F == 0x27, 5), f"{node.sdo[0x6041].raw:04X}"
        node.sdo[0x60FF].raw = 5000
        assert wait_for(lambda: node.sdo[0x606C].raw > 4000, 5), node.sdo[0x606C].raw
        emcy.clear()
        patch(http, {f"node.{NODE}.sto_low": True})
        assert wait_for(lambda: 0x5400 in emcy, 5), f"EMCY {emcy}"
        assert wait_for(lambda: node.sdo[0x6041].raw & 0x4F == 0x08, 10), f"{node.sdo[0x6041].raw:04X}"
        network.sync.stop()
        assert plant.alive(), plant.stderr()
        assert plant.signal(signal.SIGTERM, timeout=10) == 0, plant.stderr()
    finally:
        network.disconnect()
