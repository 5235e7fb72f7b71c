"""MAVLink vehicle layer latency: from ``Vehicle.send_velocity()`` to the bytes
on the far side of the link, and a command's ACK round trip.

- encode: build and pack one SET_POSITION_TARGET_LOCAL_NED (no I/O);
- udp: send_velocity() -> datagram read from a UDP socket on this machine;
- bridge: send_velocity() -> ZeroMQ mavlink_tx -> the real sensors process
  (in a thread) -> serial frame read on a pseudo-terminal's master side,
  the path to the ESP32 receiver;
- ack: arm() -> COMMAND_ACK from a responder on UDP -> arm() returns.

The paper budgets 5-20 ms for "MAVLink command generation and transmission"
(radio included); this measures the ground-station share of it.
"""

from __future__ import annotations

import copy
import os
import select
import socket
import statistics
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from dronesem.config import load_config  # noqa: E402
from dronesem.vehicle import Vehicle  # noqa: E402
from dronesem.stats import percentile  # noqa: E402


def stats(xs: list[float]) -> dict:
    xs = sorted(xs)
    return {"n": len(xs), "median_ms": round(statistics.median(xs) * 1000, 3),
            "p95_ms": round(percentile(xs, 95) * 1000, 3), "max_ms": round(xs[-1] * 1000, 3)}


class Responder:
    """A minimal autopilot on UDP: heartbeats, and ACCEPTED for every COMMAND_LONG."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.url = f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.peer = None
        self.answer = True
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, msg) -> None:
        if self.peer is not None:
            self.sock.sendto(msg.pack(self.mav), self.peer)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.1
                self._send(self.mav.heartbeat_encode(2, 3, 1, 4, 4))
            r, _, _ = select.select([self.sock], [], [], 0.01)
            if not r:
                continue
            data, self.peer = self.sock.recvfrom(65535)
            if not self.answer:
                continue
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_LONG":
                    self._send(self.mav.command_ack_encode(m.command, 0))

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(1)
        self.sock.close()


def bench_encode(config: dict, n: int) -> dict:
    v = Vehicle(config, url="udpout:127.0.0.1:9")
    v.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        v.velocity_msg(0.3, -0.1, 0.2, 0.05).pack(v.mav)
        out.append(time.perf_counter() - t0)
    return stats(out)


def bench_udp(config: dict, n: int) -> dict:
    r = Responder()
    r.answer = False
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    v = Vehicle(config, url=f"udpout:127.0.0.1:{sink.getsockname()[1]}")
    v.connect(timeout_s=0)
    out = []
    try:
        for _ in range(n):
            # drain heartbeats so the next datagram read is ours
            while select.select([sink], [], [], 0)[0]:
                sink.recvfrom(65535)
            t0 = time.perf_counter()
            v.send_velocity(0.3, 0.0, 0.1, 0.0)
            while True:
                data, _ = sink.recvfrom(65535)
                if data[7:10] == bytes([84, 0, 0]):  # MAVLink 2 msgid 84 (little endian, 3 bytes)
                    break
            out.append(time.perf_counter() - t0)
    finally:
        v.close()
        sink.close()
        r.stop()
    return stats(out)


def bench_bridge(config: dict, n: int) -> dict:
    from dronesem.link.sensors import SensorsNode

    master, slave = os.openpty()
    tty.setraw(slave)
    cfg = copy.deepcopy(config)
    cfg["sensors"]["port"] = os.ttyname(slave)
    cfg["mavlink"]["url"] = "bridge"
    cfg["mavlink"]["heartbeat_hz"] = 0.01  # keep the serial side quiet but for our messages
    node = SensorsNode(cfg)
    th = threading.Thread(target=node.run, daemon=True)
    th.start()
    v = Vehicle(cfg)
    v.connect(timeout_s=0)
    out = []
    try:
        time.sleep(1.5)  # ZeroMQ joins, the sensors process opens the port
        while select.select([master], [], [], 0.05)[0]:
            os.read(master, 65536)
        for _ in range(n):
            t0 = time.perf_counter()
            v.send_velocity(0.3, 0.0, 0.1, 0.0)
            if not select.select([master], [], [], 1.0)[0]:
                raise RuntimeError("no bytes reached the serial port through the bridge in 1 s")
            os.read(master, 65536)
            out.append(time.perf_counter() - t0)
            time.sleep(0.002)
    finally:
        v.close()
        node.stop()
        th.join(2)
        os.close(master)
        os.close(slave)
    return stats(out)


def bench_ack(config: dict, n: int) -> dict:
    r = Responder()
    v = Vehicle(config, url=r.url)
    v.connect(timeout_s=3.0)
    out = []
    try:
        for _ in range(n):
            t0 = time.perf_counter()
            v.arm()
            out.append(time.perf_counter() - t0)
    finally:
        v.close()
        r.stop()
    return stats(out)


def main() -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("-n", type=int, default=300, help="samples per case")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as run_dir:
        config = load_config(overrides=["bus.port_offset=7300", f"run.dir={run_dir}"])
        config["mavlink"]["stream_hz"] = 0
        results = {
            "encode": bench_encode(config, args.n),
            "udp": bench_udp(config, args.n),
            "bridge": bench_bridge(config, args.n),
            "ack": bench_ack(config, max(20, args.n // 5)),
        }
    rows = [[k, r["n"], r["median_ms"], r["p95_ms"], r["max_ms"]] for k, r in results.items()]
    print_table("MAVLink vehicle layer latency", ["case", "n", "median ms", "p95 ms", "max ms"], rows,
                {"message": "SET_POSITION_TARGET_LOCAL_NED (MAVLink 2, 53-byte payload)", "ack": "arm() on loopback UDP"})
    if args.json:
        emit_json({"vehicle_latency": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
