"""Latency and throughput of `frames` (a 640x480 JPEG) and `sensors` (one
100 Hz sample) through the dronesem bus, beside a bare pyzmq PUB/SUB of the
same bytes in the same run. Target: the bus adds under 20 % to bare latency.

A shared machine's load comes and goes within seconds, so one long run of each
says more about the load than about the bus. Instead both paths keep their
sockets open and take turns: ``--rounds`` rounds, each timing ``--messages``
messages one way through bare pyzmq and then through the bus (the order
alternating from round to round). Each round gives a median per path; the
figure is the minimum of those medians (the least disturbed round) with their
spread (the highest round median over the lowest), and the ratio is bus over
bare of the minima. Throughput takes turns the same way (the best round).

Run: .venv/bin/python bench/bus.py [--rounds 15] [--messages 300] [--json]
"""

from __future__ import annotations

import os
import statistics
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from dronesem.bus import Publisher, Subscriber, encode  # noqa: E402
from dronesem.config import load_config  # noqa: E402
from dronesem.messages import Frame, Sensors, Tof  # noqa: E402
from dronesem.topics import topic  # noqa: E402
from dronesem.stats import percentile  # noqa: E402

OFFSET = 23000  # bus ports 28550.. and bare ports 40100.. (nothing of a running system)


def sample_jpeg() -> bytes:
    rng = np.random.default_rng(0)
    img = np.zeros((480, 640, 3), np.uint8)
    img[:] = np.linspace(40, 200, 640, dtype=np.uint8)[None, :, None]
    for _ in range(40):
        x, y = rng.integers(0, 600), rng.integers(0, 440)
        cv2.rectangle(img, (int(x), int(y)), (int(x) + 60, int(y) + 40), rng.integers(0, 255, 3).tolist(), -1)
    img = cv2.add(img, rng.integers(0, 25, img.shape, dtype=np.uint8))
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()


def make(name: str, jpeg: bytes):
    if name == "frames":
        return Frame(frame_id=1, width=640, height=480, jpeg=jpeg, src_stamp=time.time())
    return Sensors(tof_mm=Tof(front=3592, back=1531, right=1911, left=1243, up=1833, down=1627),
                   accel_mps2=[-0.11, 0.02, 9.81], gyro_rps=[0.0, 0.01, -0.09], sender_seq=1,
                   sender_ms=10, src_stamp=time.time())


class BarePair:
    """A bare pyzmq PUB/SUB sending the bytes the bus would send."""

    def __init__(self, name: str, jpeg: bytes, port: int):
        ctx = zmq.Context.instance()
        self.pub, self.sub = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
        self.pub.bind(f"tcp://127.0.0.1:{port}")
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        self.sub.setsockopt(zmq.RCVHWM, 1000)
        self.sub.connect(f"tcp://127.0.0.1:{port}")
        self.parts = encode(topic(name), make(name, jpeg))
        for _ in range(200):  # until the subscription is up
            self.pub.send_multipart(self.parts)
            if self.sub.poll(20):
                break
        while self.sub.poll(0):
            self.sub.recv_multipart()

    def latency(self, n: int) -> list[float]:
        out = []
        send, recv, parts = self.pub.send_multipart, self.sub.recv_multipart, self.parts
        for _ in range(n):
            t0 = time.perf_counter()
            send(parts)
            recv()
            out.append(time.perf_counter() - t0)
        return out

    def sender(self):
        return lambda: self.pub.send_multipart(self.parts)

    def receiver(self):
        return lambda: self.sub.recv_multipart() if self.sub.poll(100) else None

    def close(self) -> None:
        self.pub.close(0)
        self.sub.close(0)


class BusPair:
    """The dronesem bus: a Publisher and a Subscriber of the topic."""

    def __init__(self, name: str, jpeg: bytes, config: dict):
        self.name, self.jpeg = name, jpeg
        self.pub, self.sub = Publisher(name, config), Subscriber(name, config)
        for _ in range(200):
            self.pub.send(make(name, jpeg))
            if self.sub.recv(20) is not None:
                break
        self.sub.drain()

    def latency(self, n: int) -> list[float]:
        out = []
        msgs = [make(self.name, self.jpeg) for _ in range(n)]  # built outside the timing
        send, recv = self.pub.send, self.sub.recv
        for msg in msgs:
            t0 = time.perf_counter()
            send(msg)
            got = recv(1000)
            out.append(time.perf_counter() - t0)
            assert got is not None
        return out

    def sender(self):
        return lambda: self.pub.send(make(self.name, self.jpeg))

    def receiver(self):
        return lambda: self.sub.recv(100)

    def close(self) -> None:
        self.pub.close()
        self.sub.close()


def throughput(pair, seconds: float) -> float:
    """Messages per second received while the publisher sends as fast as it can."""
    send, recv = pair.sender(), pair.receiver()
    stop = threading.Event()

    def sender():
        while not stop.is_set():
            send()
            time.sleep(0)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    count = 0
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        if recv() is not None:
            count += 1
    stop.set()
    th.join()
    while recv() is not None:  # empty the queue for the next round
        pass
    return count / seconds


def measure(name: str, config: dict, jpeg: bytes, rounds: int, n: int, thr_rounds: int,
            thr_s: float, port: int) -> dict:
    bare, bus = BarePair(name, jpeg, port), BusPair(name, jpeg, config)
    med = {"bare": [], "bus": []}
    p95 = {"bare": [], "bus": []}
    try:
        for r in range(rounds):
            order = (("bare", bare), ("bus", bus)) if r % 2 == 0 else (("bus", bus), ("bare", bare))
            for key, pair in order:
                xs = sorted(pair.latency(n))
                med[key].append(statistics.median(xs) * 1e6)
                p95[key].append(percentile(xs, 95) * 1e6)
        thr = {"bare": [], "bus": []}
        for r in range(thr_rounds):
            order = (("bare", bare), ("bus", bus)) if r % 2 == 0 else (("bus", bus), ("bare", bare))
            for key, pair in order:
                thr[key].append(throughput(pair, thr_s))
    finally:
        bare.close()
        bus.close()
    out = {"bytes": sum(len(p) for p in encode(topic(name), make(name, jpeg)))}
    for key in ("bare", "bus"):
        lo = min(med[key])
        out[f"{key}_median_us"] = round(lo, 2)  # the minimum of the round medians
        out[f"{key}_spread"] = round(max(med[key]) / lo, 3)  # highest round median / lowest
        out[f"{key}_p95_us"] = round(min(p95[key]), 1)
        out[f"{key}_msgs_per_s"] = round(max(thr[key]))
    out["latency_ratio"] = round(out["bus_median_us"] / out["bare_median_us"], 3)
    # Cross-check: the ratio within each round (both paths under the same load).
    out["round_ratio_median"] = round(statistics.median(b / a for a, b in zip(med["bare"], med["bus"])), 3)
    return out


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=15, help="latency rounds, bare and bus taking turns")
    p.add_argument("--messages", type=int, default=300, help="messages per path and round")
    p.add_argument("--throughput-rounds", type=int, default=4)
    p.add_argument("--throughput-s", type=float, default=0.4, help="seconds per path and throughput round")
    args = p.parse_args()
    config = load_config(overrides=[f"bus.port_offset={OFFSET}"])
    jpeg = sample_jpeg()
    load0 = os.getloadavg()[0]
    figures = {}
    for i, name in enumerate(("frames", "sensors")):
        figures[name] = measure(name, config, jpeg, args.rounds, args.messages, args.throughput_rounds,
                                args.throughput_s, 40100 + i)
    rows = [[name, f["bytes"], f"{f['bare_median_us']:.1f} ({f['bare_spread']:.2f}x)",
             f"{f['bus_median_us']:.1f} ({f['bus_spread']:.2f}x)", f"{f['latency_ratio']:.2f}",
             f"{f['round_ratio_median']:.2f}", f"{f['bare_p95_us']:.0f}", f"{f['bus_p95_us']:.0f}",
             f["bare_msgs_per_s"], f["bus_msgs_per_s"]] for name, f in figures.items()]
    inputs = {"rounds": args.rounds, "messages_per_round": args.messages,
              "throughput": f"{args.throughput_rounds} rounds x {args.throughput_s} s",
              "frame": "640x480 JPEG q80", "sensors": "one 100 Hz sample, zlib(msgpack)",
              "load_avg_1min": f"{load0:.1f} at start, {os.getloadavg()[0]:.1f} at end"}
    print_table("bus vs bare pyzmq (one-way, same process, tcp loopback; min of round medians, (spread))",
                ["topic", "bytes", "bare us", "bus us", "ratio", "ratio per round", "bare p95", "bus p95",
                 "bare msg/s", "bus msg/s"], rows, inputs)
    ok = all(f["latency_ratio"] < 1.2 for f in figures.values())
    print(f"target: ratio < 1.20 (the bus adds under 20 % to bare pyzmq latency): {'met' if ok else 'NOT met'}")
    if args.json:
        emit_json({"inputs": inputs, **figures, "target_ratio": 1.2, "target_met": ok})


if __name__ == "__main__":
    main()
