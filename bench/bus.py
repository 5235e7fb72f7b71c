"""Latency and throughput of `frames` (a 640x480 JPEG) and `sensors` (one
100 Hz sample) through the dronesem bus, beside a bare pyzmq PUB/SUB of the
same bytes in the same run. Target: the bus adds under 20 % to bare latency."""

from __future__ import annotations

import statistics
import sys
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


def bus_latency(name: str, config: dict, jpeg: bytes, n: int) -> list[float]:
    pub, sub = Publisher(name, config), Subscriber(name, config)
    for _ in range(100):  # connect
        pub.send(make(name, jpeg))
        if sub.recv(20) is not None:
            break
    sub.drain()
    out = []
    for _ in range(n):
        msg = make(name, jpeg)
        t0 = time.perf_counter()
        pub.send(msg)
        got = sub.recv(1000)
        out.append(time.perf_counter() - t0)
        assert got is not None
    pub.close()
    sub.close()
    return out


def bare_latency(name: str, config: dict, jpeg: bytes, n: int, port: int) -> list[float]:
    ctx = zmq.Context.instance()
    pub, sub = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
    pub.bind(f"tcp://127.0.0.1:{port}")
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(f"tcp://127.0.0.1:{port}")
    parts = encode(topic(name), make(name, jpeg))  # the same bytes the bus sends
    for _ in range(100):
        pub.send_multipart(parts)
        if sub.poll(20):
            break
    while sub.poll(0):
        sub.recv_multipart()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        pub.send_multipart(parts)
        sub.recv_multipart()
        out.append(time.perf_counter() - t0)
    pub.close(0)
    sub.close(0)
    return out


def throughput(name: str, config: dict, jpeg: bytes, seconds: float, bare: bool, port: int) -> float:
    """Messages per second received when the publisher sends as fast as it can."""
    import threading
    ctx = zmq.Context.instance()
    if bare:
        pub = ctx.socket(zmq.PUB)
        pub.bind(f"tcp://127.0.0.1:{port}")
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.setsockopt(zmq.RCVHWM, 1000)
        sub.connect(f"tcp://127.0.0.1:{port}")
        parts = encode(topic(name), make(name, jpeg))
        send = lambda: pub.send_multipart(parts)  # noqa: E731
        recv = lambda: sub.recv_multipart() if sub.poll(100) else None  # noqa: E731
    else:
        pub = Publisher(name, config)
        sub = Subscriber(name, config)
        send = lambda: pub.send(make(name, jpeg))  # noqa: E731
        recv = lambda: sub.recv(100)  # noqa: E731
    time.sleep(0.3)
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
    pub.close() if not bare else pub.close(0)
    sub.close() if not bare else sub.close(0)
    return count / seconds


def main() -> None:
    args = parser(__doc__).parse_args()
    config = load_config(overrides=["bus.port_offset=23000"])
    jpeg = sample_jpeg()
    n = 2000
    rows, figures = [], {}
    for i, name in enumerate(("frames", "sensors")):
        bare = bare_latency(name, config, jpeg, n, 40100 + i)
        bus = bus_latency(name, config, jpeg, n)
        med_bare, med_bus = statistics.median(bare) * 1e6, statistics.median(bus) * 1e6
        p95 = lambda xs: sorted(xs)[int(0.95 * len(xs))] * 1e6  # noqa: E731
        thr_bare = throughput(name, config, jpeg, 1.5, True, 40200 + i)
        thr_bus = throughput(name, config, jpeg, 1.5, False, 0)
        size = sum(len(p) for p in encode(topic(name), make(name, jpeg)))
        ratio = med_bus / med_bare
        rows.append([name, size, f"{med_bare:.0f}", f"{med_bus:.0f}", f"{ratio:.2f}",
                     f"{p95(bare):.0f}", f"{p95(bus):.0f}", f"{thr_bare:.0f}", f"{thr_bus:.0f}"])
        figures[name] = {"bytes": size, "bare_median_us": round(med_bare, 1), "bus_median_us": round(med_bus, 1),
                         "latency_ratio": round(ratio, 3), "bare_p95_us": round(p95(bare), 1),
                         "bus_p95_us": round(p95(bus), 1), "bare_msgs_per_s": round(thr_bare),
                         "bus_msgs_per_s": round(thr_bus)}
    print_table("bus vs bare pyzmq (one-way, same process, tcp loopback)",
                ["topic", "bytes", "bare med us", "bus med us", "ratio", "bare p95", "bus p95",
                 "bare msg/s", "bus msg/s"], rows,
                {"messages": n, "frame": "640x480 JPEG q80", "sensors": "one 100 Hz sample, zlib(msgpack)"})
    print("target: ratio < 1.20 (the bus adds under 20 % to bare pyzmq latency)")
    if args.json:
        emit_json(figures)


if __name__ == "__main__":
    main()
