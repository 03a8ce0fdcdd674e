"""Read 0x1000 (device type) and 0x6041 (statusword) of a running emulated drive by SDO.

python-can's `socketcan` interface and a python `canopen` master, as a third-party tool would
talk to the drive. The node must be up (pre-operational is enough). Writes the values (and
errors) as JSON; exits 0 when both reads succeeded. Judging the values is check.py's job.
"""

import argparse
import json
import sys
import time

import can
import canopen


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--eds", required=True, help="EDS of the drive (plant-emulator --write-eds)")
    ap.add_argument("--node", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--boot-timeout", type=float, default=30.0)
    args = ap.parse_args()

    result = {"node": args.node, "python_can": can.__version__, "canopen": canopen.__version__}
    network = canopen.Network()
    network.connect(interface="socketcan", channel=args.channel)
    rc = 1
    try:
        node = network.add_node(args.node, args.eds)
        # The plant may still be starting (slow under emulation): wait for its heartbeat.
        try:
            node.nmt.wait_for_heartbeat(timeout=args.boot_timeout)
            result["nmt_state"] = node.nmt.state
        except Exception as e:  # noqa: BLE001 - reported, the reads below decide
            result["heartbeat_error"] = repr(e)
        node.sdo.RESPONSE_TIMEOUT = 5.0
        t0 = time.monotonic()
        result["device_type"] = node.sdo[0x1000].raw
        result["statusword"] = node.sdo[0x6041].raw
        # The same objects once more without the EDS' help: raw expedited upload bytes.
        result["device_type_raw"] = node.sdo.upload(0x1000, 0).hex()
        result["sdo_s"] = round(time.monotonic() - t0, 3)
        rc = 0
    except Exception as e:  # noqa: BLE001 - any failure is the result
        result["error"] = repr(e)
    finally:
        network.disconnect()
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps(result))
    return rc


if __name__ == "__main__":
    sys.exit(main())
