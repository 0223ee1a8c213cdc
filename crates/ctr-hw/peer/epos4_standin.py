"""EPOS4 stand-ins built on python-canopen's LocalNode, for the ctr-hw peer test (a).

The SDO server, NMT state handling and heartbeat producer are python-canopen's own (the independent part). This
file adds the glue LocalNode lacks: boot-up after an NMT reset, TPDOs on SYNC, RPDO application, and a minimal
CiA 402 state machine with instant PPM/CSP moves. Connects to a socketcand server; prints READY when booted and
runs until stdin closes, an empty line arrives (or --duration seconds pass).

Commands on stdin, one per line (for the end-of-run tests; the answer is one stdout line):
  STATE          -> "STATE 1=0x0240/PRE-OPERATIONAL 2=..." (statusword and NMT state of every node)
  FAULT <node>   -> the node goes to Fault and sends EMCY 0x2310 (over-current); answers "OK"
  SILENT <node>  -> the node stops its heartbeat (its PDOs go on); answers "OK"
"""
import argparse
import os
import sys
import threading
import time

try:
    import can  # noqa: F401
    import canopen
except ImportError as exc:  # pragma: no cover - reported by the Rust test
    print(f"MISSING_PYTHON_PACKAGES: {exc}; run: pip install -r crates/ctr-hw/peer/requirements.txt", file=sys.stderr)
    sys.exit(3)

HERE = os.path.dirname(os.path.abspath(__file__))
SW = {"SOD": 0x0240, "RTSO": 0x0221, "SO": 0x0233, "OE": 0x0237, "QSA": 0x0217, "FAULT": 0x0208}


class Standin:
    def __init__(self, net, node_id, eds):
        self.id = node_id
        self.net = net
        self.node = canopen.LocalNode(node_id, eds)
        net.add_node(self.node)
        self.state = "SOD"
        self.last_cw = 0
        self.ack = False
        self.sync_count = [0, 0, 0, 0]
        self.pending = [None, None, None, None]
        self.lock = threading.RLock()
        self.node.add_write_callback(self.on_write)
        # NMT is ours to dispatch: python-canopen's handler alone would keep its periodic heartbeat running
        # through a reset (beating state 0, which reads as extra boot-ups); a reset stops it first.
        net.unsubscribe(0, self.node.nmt.on_command)
        net.subscribe(0, self.on_nmt)
        net.subscribe(0x80, self.on_sync)
        for p in range(4):
            net.subscribe(0x200 + 0x100 * p + node_id, self.on_rpdo)
        self.set_sw()

    def raw(self, index, sub=0):
        v = self.node.sdo[index]
        return (v[sub] if sub or not isinstance(v, canopen.sdo.base.Variable) else v).raw

    def setv(self, index, sub, value):
        obj = self.node.sdo[index]
        obj = obj[sub] if not isinstance(obj, canopen.sdo.base.Variable) else obj
        obj.raw = value

    def set_sw(self):
        sw = SW[self.state]
        if self.state == "OE":
            if self.ack:
                sw |= 0x1000
            sw |= 0x0400
        self.setv(0x6041, 0, sw)

    def boot(self, reset_all):
        with self.lock:
            store = self.node.data_store
            for index in list(store):
                if reset_all or 0x1000 <= index <= 0x1FFF:
                    del store[index]
            if reset_all:
                self.state = "SOD"
                self.last_cw = 0
            self.pending = [None, None, None, None]
            self.sync_count = [0, 0, 0, 0]
            self.set_sw()
        self.node.nmt.send_command(0x82)  # state 0: python-canopen sends the boot-up message
        self.node.nmt.send_command(0x80)  # pre-operational, starts the heartbeat from 0x1017

    def on_nmt(self, can_id, data, timestamp):
        cs, nid = data[0], data[1]
        if nid not in (0, self.id):
            return
        if cs in (0x81, 0x82):
            self.node.nmt.stop_heartbeat()
            threading.Timer(0.003, self.boot, args=(cs == 0x81,)).start()
        else:
            self.node.nmt.on_command(can_id, data, timestamp)

    def fault(self, code):
        with self.lock:
            self.state = "FAULT"
            self.setv(0x603F, 0, code)
            self.set_sw()
        # EMCY: error code, error register (generic), 5 manufacturer bytes.
        self.net.send_message(0x80 + self.id, code.to_bytes(2, "little") + bytes([0x01, 0, 0, 0, 0, 0]))

    def report(self):
        return f"{self.id}=0x{self.raw(0x6041):04X}/{self.node.nmt.state}"

    def on_write(self, index, subindex, od, data):
        if index == 0x6040:
            self.on_controlword(int.from_bytes(data[:2], "little"))
        elif index == 0x6060:
            self.setv(0x6061, 0, int.from_bytes(data[:1], "little", signed=True))

    def on_controlword(self, cw):
        with self.lock:
            last = self.last_cw
            self.last_cw = cw
            s = self.state
            dv = cw & 0x2 == 0
            qs = not dv and cw & 0x4 == 0
            shutdown = cw & 0x87 == 0x06
            switch_on = cw & 0x8F == 0x07
            enable = cw & 0x8F == 0x0F
            if s == "FAULT":
                if cw & 0x80 and not last & 0x80:
                    s = "SOD"
            elif dv:
                s = "SOD"
            elif s == "OE" and qs:
                s = "QSA"
            elif s == "QSA":
                s = "OE" if enable else "QSA"
            elif qs:
                s = "SOD"
            elif s == "SOD" and shutdown:
                s = "RTSO"
            elif s == "RTSO" and switch_on:
                s = "SO"
            elif s in ("RTSO", "SO") and enable:
                s = "OE"
            elif s in ("SO", "OE") and shutdown:
                s = "RTSO"
            elif s == "OE" and switch_on:
                s = "SO"
            self.state = s
            mode = self.raw(0x6061)
            if s == "OE" and mode == 1:
                if cw & 0x10 and not last & 0x10 and not self.ack:
                    self.setv(0x6064, 0, self.raw(0x607A))  # instant move
                    self.ack = True
                elif not cw & 0x10:
                    self.ack = False
            elif s == "OE" and mode == 8:
                self.setv(0x6064, 0, self.raw(0x607A))
            elif s == "OE" and mode == 6 and cw & 0x10 and not last & 0x10:
                self.setv(0x6064, 0, self.raw(0x30B0))
                self.ack = True
            if s != "OE":
                self.ack = False
            self.set_sw()

    def mapping(self, base, p):
        n = self.raw(base + p, 0)
        return [self.raw(base + p, s) for s in range(1, n + 1)]

    def apply_rpdo(self, p, data):
        off = 0
        cw = None
        for m in self.mapping(0x1600, p):
            index, sub, bits = m >> 16, (m >> 8) & 0xFF, m & 0xFF
            n = bits // 8
            chunk = bytes(data[off:off + n])
            off += n
            if len(chunk) < n:
                return
            od = self.node.object_dictionary[index]
            od = od[sub] if not isinstance(od, canopen.objectdictionary.ODVariable) else od
            value = int.from_bytes(chunk, "little", signed=od.data_type in (0x2, 0x3, 0x4))
            if index == 0x6040:
                cw = value
            else:
                self.setv(index, sub, value)
        if cw is not None:
            self.setv(0x6040, 0, cw)

    def on_rpdo(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            for p in range(4):
                cob = self.raw(0x1400 + p, 1)
                if cob & 0x80000000 or cob & 0x7FF != can_id:
                    continue
                if self.raw(0x1400 + p, 2) <= 240:
                    self.pending[p] = bytes(data)
                else:
                    self.apply_rpdo(p, data)

    def on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            for p in range(4):
                cob = self.raw(0x1800 + p, 1)
                tt = self.raw(0x1800 + p, 2)
                if cob & 0x80000000 or not 1 <= tt <= 240:
                    continue
                self.sync_count[p] += 1
                if self.sync_count[p] < tt:
                    continue
                self.sync_count[p] = 0
                payload = b""
                for m in self.mapping(0x1A00, p):
                    index, sub, bits = m >> 16, (m >> 8) & 0xFF, m & 0xFF
                    v = self.raw(index, sub)
                    payload += (v & ((1 << bits) - 1)).to_bytes(bits // 8, "little")
                self.net.send_message(cob & 0x7FF, payload)
            for p in range(4):
                if self.pending[p] is not None:
                    d, self.pending[p] = self.pending[p], None
                    self.apply_rpdo(p, d)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--channel", default="can0")
    ap.add_argument("--nodes", default="1")
    ap.add_argument("--eds", default=os.path.join(HERE, "epos4_subset.eds"))
    ap.add_argument("--duration", type=float, default=90.0)
    a = ap.parse_args()
    assert a.host in ("127.0.0.1", "::1", "localhost"), "loopback only"
    net = canopen.Network()
    net.connect(interface="socketcand", host=a.host, port=a.port, channel=a.channel)
    nodes = [Standin(net, int(n), a.eds) for n in a.nodes.split(",")]
    for n in nodes:
        n.boot(True)
    print("READY", flush=True)
    done = threading.Event()
    by_id = {n.id: n for n in nodes}

    def commands():
        for line in sys.stdin:
            words = line.split()
            if not words:
                break
            if words[0] == "STATE":
                print("STATE " + " ".join(n.report() for n in nodes), flush=True)
            elif words[0] == "FAULT" and len(words) == 2 and int(words[1]) in by_id:
                by_id[int(words[1])].fault(0x2310)
                print("OK", flush=True)
            elif words[0] == "SILENT" and len(words) == 2 and int(words[1]) in by_id:
                by_id[int(words[1])].node.nmt.stop_heartbeat()
                print("OK", flush=True)
            else:
                print(f"ERROR unknown command {line.strip()!r}", flush=True)
        done.set()

    threading.Thread(target=commands, daemon=True).start()
    done.wait(a.duration)
    for n in nodes:
        n.node.nmt.stop_heartbeat()
    net.disconnect()


if __name__ == "__main__":
    main()
