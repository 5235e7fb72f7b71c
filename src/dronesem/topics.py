"""The topic table: every topic on the bus, in one place (docs/architecture.md §3).

``pattern`` says who binds:
- "pub": the single publisher binds ``port``; subscribers connect to it.
- "broker": many publishers connect to ``port`` (an XSUB), subscribers connect
  to ``out_port`` (an XPUB); the supervisor runs the forwarder.

``large`` streams are newest-only: every read drains the queue and keeps the
newest message (bus.Subscriber). ``hwm`` bounds each socket queue to a few
seconds of the stream; it must not be tiny: ZeroMQ returns queue credit in
batches, and a high-water mark of a few messages drops messages even when the
reader keeps up (seen with 2 and 20 in bench/bus.py).
"""

from __future__ import annotations

from dataclasses import dataclass

from . import messages as m


@dataclass(frozen=True)
class Topic:
    name: str
    port: int
    encoding: str  # "msgpack", "zlib-msgpack", "multipart"
    rate_hz: float  # expected rate; 0 = event driven (never "late")
    payload: type
    large: bool = False
    pattern: str = "pub"
    out_port: int | None = None
    hwm: int = 1000
    # multipart topics: the bytes fields carried as extra parts, in order
    blobs: tuple[str, ...] = ()


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("detections", 5555, "msgpack", 10.0, m.Detections),
        Topic("frames", 5556, "multipart", 30.0, m.Frame, large=True, hwm=300, blobs=("jpeg",)),
        Topic("commands", 5557, "msgpack", 0.0, m.Command),
        Topic("scene", 5558, "msgpack", 1.0, m.Scene),
        Topic("sensors", 5550, "zlib-msgpack", 100.0, m.Sensors),
        Topic("depth", 5559, "multipart", 5.0, m.Depth, large=True, hwm=100, blobs=("data",)),
        Topic("health", 5560, "msgpack", 1.0, m.Health, pattern="broker", out_port=5570),
        Topic("telemetry", 5561, "msgpack", 0.0, m.Telemetry),
        Topic("mavlink_tx", 5562, "msgpack", 0.0, m.MavlinkBytes),
        Topic("control", 5563, "msgpack", 0.0, m.Control, pattern="broker", out_port=5573),
        Topic(
            "sim_camera", 5580, "multipart", 30.0, m.SimFrame, large=True, hwm=90,
            blobs=("rgb", "depth", "seg"),
        ),
    )
}


def topic(name: str) -> Topic:
    try:
        return TOPICS[name]
    except KeyError:
        raise KeyError(f"unknown topic {name!r}; known topics: {', '.join(TOPICS)}") from None
