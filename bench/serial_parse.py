"""Frames parsed per second by the serial link parser (docs/architecture.md §7): a clean
stream, one with 10 % garbage bytes between the frames, and one with 10 % of
the frames damaged; also the whole per-sample path of the sensors process
(parse, invalid ToF to None, Sensors message, zlib(msgpack) encoding).
Target: >= 20,000 frames/s, 200x the 100 Hz sensor rate."""

from __future__ import annotations

import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from dronesem.bus import RateMeter, Subscriber, encode  # noqa: E402
from dronesem.config import load_config  # noqa: E402
from dronesem.link.sensors import SensorsNode  # noqa: E402
from dronesem.link import codec  # noqa: E402
from dronesem.link.text_format import TextLineParser, format_line  # noqa: E402
from dronesem.topics import topic  # noqa: E402

TARGET = 20_000
CHUNK = 4096  # what one read of the port returns at most


def frames(n: int, rng: random.Random) -> list[bytes]:
    """A realistic mix: sensor samples, a link status a second, MAVLink telemetry."""
    out = []
    for i in range(n):
        if i % 100 == 99:
            out.append(codec.encode_link_status(i, i // 50, -60))
        elif i % 10 == 5:
            out.append(codec.encode_mavlink(bytes(rng.getrandbits(8) for _ in range(40)))[0])
        else:
            tof = [rng.randrange(30, 4000) for _ in range(6)]
            out.append(codec.encode_sensor(i, i * 10, tof, [0.1, -0.2, 9.8], [0.01, 0.02, -0.03]))
    return out


def with_garbage(fr: list[bytes], share: float, rng: random.Random) -> bytes:
    """Random bytes (sync bytes included) between frames, `share` of all bytes."""
    total = sum(map(len, fr))
    budget = int(total * share / (1 - share))
    per = budget / len(fr)
    out = bytearray()
    acc = 0.0
    for f in fr:
        acc += per
        k = int(acc)
        acc -= k
        out += bytes(rng.choice((0xA5, 0x5A, rng.getrandbits(8))) for _ in range(k))
        out += f
    return bytes(out)


def damaged(fr: list[bytes], share: float, rng: random.Random) -> tuple[bytes, int]:
    out = bytearray()
    good = 0
    for f in fr:
        if rng.random() < share:
            b = bytearray(f)
            if rng.random() < 0.5:
                b[rng.randrange(2, len(b))] ^= 0xFF
            else:
                b = b[: rng.randrange(1, len(b))]
            out += b
        else:
            out += f
            good += 1
    return bytes(out), good


def run_parser(stream: bytes, repeat: int) -> tuple[float, int, dict]:
    best = float("inf")
    n = 0
    errors = {}
    for _ in range(repeat):
        p = codec.FrameParser()
        t0 = time.perf_counter()
        n = 0
        for i in range(0, len(stream), CHUNK):
            n += len(p.feed(stream[i : i + CHUNK]))
        n += len(p.flush())
        best = min(best, time.perf_counter() - t0)
        errors = {k: v for k, v in p.errors.items() if v}
    return n / best, n, errors


class _EncodeOnly:
    """Stands where the node's publisher would: encodes each message, sends nothing."""

    def __init__(self, name: str):
        self.topic = topic(name)
        self.meter = RateMeter()

    def send(self, msg) -> None:
        msg.stamp = msg.stamp or time.time()
        encode(self.topic, msg)
        self.meter.tick()

    def close(self) -> None:
        pass


def run_node_path(stream: bytes, repeat: int) -> tuple[float, int]:
    """The sensors process's own per-chunk code (parse, ToF validity, IMU decimals,
    Sensors message, zlib(msgpack)), minus only the socket write."""
    config = load_config()
    best = float("inf")
    n = 0
    for _ in range(repeat):
        pub = _EncodeOnly("sensors")
        node = SensorsNode(config, sensors_pub=pub, telemetry_pub=_EncodeOnly("telemetry"),
                           mavlink_sub=Subscriber("mavlink_tx", config, address="inproc://bench-mavlink"),
                           health=_EncodeOnly("health"))
        t0 = time.perf_counter()
        for i in range(0, len(stream), CHUNK):
            node._dispatch(node.parser.feed(stream[i : i + CHUNK]), time.time())
        best = min(best, time.perf_counter() - t0)
        n = node.samples
        node.close()
    return n / best, n


def run_text(n: int, repeat: int) -> tuple[float, int]:
    s = codec.SensorSample(0, 0, (870, 655, 1911, 1243, 412, 8190), (-0.11, 0.07, 9.81), (0.01, -0.02, -0.09))
    stream = ((format_line(s) + "\r\n") * n).encode()
    best = float("inf")
    got = 0
    for _ in range(repeat):
        p = TextLineParser()
        t0 = time.perf_counter()
        got = 0
        for i in range(0, len(stream), CHUNK):
            got += len(p.feed(stream[i : i + CHUNK]))
        best = min(best, time.perf_counter() - t0)
    return got / best, got


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--frames", type=int, default=50_000, help="frames per stream (default 50000)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case, best kept (default 3)")
    args = ap.parse_args()
    rng = random.Random(0)
    fr = frames(args.frames, rng)
    clean = b"".join(fr)
    garbage = with_garbage(fr, 0.10, rng)
    broken, n_good = damaged(fr, 0.10, rng)

    rows, figures = [], {}
    for name, stream, expect in (("clean", clean, len(fr)), ("garbage 10 %", garbage, len(fr)),
                                 ("damaged 10 %", broken, n_good)):
        rate, n, errors = run_parser(stream, args.repeat)
        lost = expect - min(n, expect)
        rows.append([name, len(stream), n, lost, f"{rate:,.0f}", f"{rate / TARGET:.1f}x",
                     ", ".join(f"{k} {v}" for k, v in errors.items()) or "-"])
        figures[name.split()[0] + ("_10pct" if "%" in name else "")] = {
            "frames_per_s": round(rate), "frames": n, "good_frames_lost": lost, "bytes": len(stream), "errors": errors}
    rate, n = run_node_path(clean, args.repeat)
    rows.append(["sensors path (clean)", len(clean), n, 0, f"{rate:,.0f}", f"{rate / TARGET:.1f}x",
                 "the node's code: parse + Sensors + zlib(msgpack), no socket"])
    figures["node_path_samples_per_s"] = round(rate)
    rate, n = run_text(args.frames // 5, args.repeat)
    rows.append(["text lines (paper)", "-", n, 0, f"{rate:,.0f}", "-", "format: text (target is for frames)"])
    figures["text_lines_per_s"] = round(rate)
    print_table("serial link parser throughput (Python, one thread)",
                ["stream", "bytes", "frames out", "good lost", "frames/s", "vs target", "errors counted"],
                rows, {"frames": args.frames, "chunk": CHUNK, "mix": "89 % sensor, 10 % MAVLink, 1 % link status",
                       "repeat": f"best of {args.repeat}"})
    worst = min(figures["clean"]["frames_per_s"], figures["garbage_10pct"]["frames_per_s"])
    print(f"target: >= {TARGET:,} frames/s clean and with 10 % garbage: "
          f"{'met' if worst >= TARGET else 'NOT met'} (worst {worst:,})")
    figures["target_frames_per_s"] = TARGET
    figures["target_met"] = worst >= TARGET
    if args.json:
        emit_json(figures)


if __name__ == "__main__":
    main()
