"""python-canopen as the master (RemoteNode / BaseNode402) against the ctr-hw simulated EPOS4 drives: peer test (b).

Resets and waits for boot-up, checks SDO (expedited, segmented both ways, aborts, the PDO remap rule), reads the PDO
configuration, remaps TPDO1 {6041, 6064} (SYNC) and RPDO1 {6040, 607A} (event), saves it, starts SYNC, walks every
drive to OPERATION ENABLED through the PDOs, makes one PPM move on node 1, and prints a JSON report on stdout.
"""
import argparse
import json
import os
import sys
import time

try:
    import can  # noqa: F401
    import canopen
    from canopen.profiles.p402 import BaseNode402
    from canopen.sdo import SdoAbortedError
except ImportError as exc:  # pragma: no cover - reported by the Rust test
    print(f"MISSING_PYTHON_PACKAGES: {exc}; run: pip install -r crates/ctr-hw/peer/requirements.txt", file=sys.stderr)
    sys.exit(3)

HERE = os.path.dirname(os.path.abspath(__file__))


def abort_code(fn):
    try:
        fn()
    except SdoAbortedError as e:
        return e.code
    return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--channel", default="can0")
    ap.add_argument("--nodes", default="1")
    ap.add_argument("--eds", default=os.path.join(HERE, "epos4_subset.eds"))
    a = ap.parse_args()
    assert a.host in ("127.0.0.1", "::1", "localhost"), "loopback only"
    net = canopen.Network()
    net.connect(interface="socketcand", host=a.host, port=a.port, channel=a.channel)
    nodes = []
    for n in a.nodes.split(","):
        node = BaseNode402(int(n), a.eds)
        node.sdo.RESPONSE_TIMEOUT = 1.0
        net.add_node(node)
        nodes.append(node)
    report = {"nodes": {}}
    for node in nodes:
        node.nmt.state = "RESET COMMUNICATION"
        node.nmt.wait_for_bootup(2.0)
    first = nodes[0]
    report["vendor"] = first.sdo[0x1018][1].raw
    report["device_name"] = first.sdo[0x1008].raw
    report["serial64"] = first.sdo[0x2100][1].raw
    blob = bytes(range(100))
    first.sdo[0x1F50][1].raw = blob
    report["domain_roundtrip"] = first.sdo[0x1F50][1].raw == blob
    report["abort_read_only"] = abort_code(lambda: first.sdo.download(0x6041, 0, b"\x01\x00"))
    report["abort_type_length"] = abort_code(lambda: first.sdo.download(0x1017, 0, b"\x64\x00\x00\x00"))
    report["abort_no_object"] = abort_code(lambda: first.sdo.upload(0x2222, 0))
    report["abort_map_while_valid"] = abort_code(lambda: first.sdo.download(0x1A00, 1, (0x60640020).to_bytes(4, "little")))
    report["abort_range"] = abort_code(lambda: first.sdo.download(0x6060, 0, b"\x63"))
    first.sdo[0x1017].raw = 50
    first.nmt.wait_for_heartbeat(0.5)
    # the mean over 10 intervals: one beat delivered late on a loaded machine lengthens one
    # interval and shortens the next
    t0 = time.monotonic()
    for _ in range(10):
        first.nmt.wait_for_heartbeat(0.5)
    report["heartbeat_interval_s"] = (time.monotonic() - t0) / 10
    for node in nodes:
        node.tpdo.read()
        node.rpdo.read()
        node.tpdo[1].clear()
        node.tpdo[1].add_variable(0x6041)
        node.tpdo[1].add_variable(0x6064)
        node.tpdo[1].trans_type = 1
        node.tpdo[1].enabled = True
        node.rpdo[1].clear()
        node.rpdo[1].add_variable(0x6040)
        node.rpdo[1].add_variable(0x607A)
        node.rpdo[1].trans_type = 255
        node.rpdo[1].enabled = True
        node.tpdo.save()
        node.rpdo.save()
        node.setup_402_state_machine(read_pdos=True)
    net.sync.start(0.01)
    for node in nodes:
        node.nmt.state = "OPERATIONAL"
    time.sleep(0.1)
    for node in nodes:
        node.rpdo[1]["Target position"].raw = node.tpdo_values.get(0x6064, 0)
        node.state = "OPERATION ENABLED"
    # One PPM move with the set-point handshake, through the RPDO.
    first.rpdo[1]["Target position"].raw = 4000
    first.controlword = 0x3F
    time.sleep(0.05)
    first.controlword = 0x2F
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and first.tpdo_values.get(0x6064) != 4000:
        time.sleep(0.02)
    for node in nodes:
        node.tpdo[1].wait_for_reception(1.0)
        report["nodes"][str(node.id)] = {
            "state": node.state,
            "statusword": node.statusword,
            "position": node.tpdo_values.get(0x6064),
        }
    net.sync.stop()
    net.disconnect()
    print(json.dumps(report), flush=True)


if __name__ == "__main__":
    main()
