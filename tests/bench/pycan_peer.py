"""The rig's lockstep frame pattern written with python-can on the udp_multicast bus, as a
reference point for tests/bench/timing.sh: per cycle the master sends two RPDOs and a SYNC and
waits for the plant's answer (two TPDOs and a force-sensor frame), which the plant sends on
each SYNC. Run both roles in one private network namespace (python-can does not pin itself to
loopback):

    python3 pycan_peer.py plant PORT &  python3 pycan_peer.py master PORT CYCLES

The master prints {"cycles": N, "seconds": S, "per_s": R}.
"""
import json
import sys
import time

import can

GROUP = "239.74.163.2"
SYNC = 0x080
RPDOS = (0x201, 0x202)
TPDOS = (0x181, 0x182)
SENSOR = 0x190


def bus(port):
    return can.Bus(interface="udp_multicast", channel=GROUP, port=port)


def plant(port):
    b = bus(port)
    # The master's first SYNCs are its probe for this process; 0x7FF ends the run.
    while True:
        m = b.recv(timeout=5.0)
        if m is None or m.arbitration_id == 0x7FF:
            b.shutdown()
            return
        if m.arbitration_id != SYNC:
            continue
        for i in TPDOS:
            b.send(can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False))
        b.send(can.Message(arbitration_id=SENSOR, data=bytes(4), is_extended_id=False))


def master(port, cycles):
    b = bus(port)
    answers = set(TPDOS) | {SENSOR}

    def cycle():
        for i in RPDOS:
            b.send(can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False))
        b.send(can.Message(arbitration_id=SYNC, data=b"", is_extended_id=False))
        got = 0
        while got < len(answers):
            m = b.recv(timeout=1.0)
            if m is None:
                return False
            if m.arbitration_id in answers:
                got += 1
        return True

    # Wait for the plant (a lost probe cycle is retried), then warm up.
    for _ in range(20):
        if cycle():
            break
    else:
        sys.exit("no plant answered")
    for _ in range(200):
        cycle()
    t0 = time.monotonic()
    done = 0
    for _ in range(cycles):
        if not cycle():
            break
        done += 1
    dt = time.monotonic() - t0
    b.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    print(json.dumps({"cycles": done, "seconds": dt, "per_s": done / dt if dt > 0 else 0.0}))
    b.shutdown()


if __name__ == "__main__":
    role, port = sys.argv[1], int(sys.argv[2])
    if role == "plant":
        plant(port)
    else:
        master(port, int(sys.argv[3]))
