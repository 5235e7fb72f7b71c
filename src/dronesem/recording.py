"""Record every topic to a log file and play it back with its original timing.

The file is a msgpack stream: a header map, then one ``[t, topic, parts]``
record per message with ``t`` the receive time (s since epoch) and ``parts``
the message's ZeroMQ frames exactly as they were on the wire.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Iterable, Iterator

import msgpack
import zmq

from .bus import Subscriber, bind, bind_address, decode, encode
from .topics import TOPICS, Topic

FORMAT = "dronesem-log"
VERSION = 1


class RecordingError(ValueError):
    pass


class Recorder:
    """Subscribes to ``topics`` (all by default) and appends raw frames to ``path``."""

    def __init__(self, path: str | Path, config: dict, topics: Iterable[str] | None = None,
                 ctx: zmq.Context | None = None):
        self.path = Path(path)
        self.names = list(topics) if topics else list(TOPICS)
        # Keep everything: the recorder must not drop frames of large streams.
        self.subs = {n: Subscriber(n, config, ctx, hwm=10000) for n in self.names}
        self.poller = zmq.Poller()
        for s in self.subs.values():
            self.poller.register(s.sock, zmq.POLLIN)
        self.counts = {n: 0 for n in self.names}
        self._stop = threading.Event()

    def run(self, duration_s: float | None = None, max_messages: int | None = None) -> dict[str, int]:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        t_end = None if duration_s is None else time.monotonic() + duration_s
        total = 0
        with open(self.path, "wb") as f:
            f.write(msgpack.packb({"format": FORMAT, "version": VERSION, "started": time.time(),
                                   "topics": self.names}))
            while not self._stop.is_set():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if max_messages is not None and total >= max_messages:
                    break
                for sock, _ in self.poller.poll(100):
                    for n, s in self.subs.items():
                        if s.sock is sock:
                            while (parts := s.recv_raw()) is not None:
                                f.write(msgpack.packb([time.time(), n, parts]))
                                self.counts[n] += 1
                                total += 1
        for s in self.subs.values():
            s.close()
        return self.counts

    def stop(self) -> None:
        self._stop.set()


def read_log(path: str | Path) -> tuple[dict, Iterator[tuple[float, str, list[bytes]]]]:
    """The header and an iterator of (t, topic, parts)."""
    f = open(path, "rb")
    unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=2**31 - 1)
    try:
        header = next(unpacker)
    except (StopIteration, msgpack.ExtraData, ValueError):
        f.close()
        raise RecordingError(f"{path}: empty or not a dronesem log") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        f.close()
        raise RecordingError(f"{path}: not a dronesem log (record one with `dronesem record OUT`)")

    def records():
        try:
            for rec in unpacker:
                t, name, parts = rec
                yield float(t), name, [bytes(p) for p in parts]
        except (ValueError, msgpack.UnpackException):
            return  # a truncated tail (recorder killed): keep what was read
        finally:
            f.close()

    return header, records()


def messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[float, str, object]]:
    """Decoded messages of a log, for tests: (t, topic, message)."""
    wanted = set(topics) if topics else None
    _, recs = read_log(path)
    for t, name, parts in recs:
        if name in TOPICS and (wanted is None or name in wanted):
            yield t, name, decode(TOPICS[name], parts)


def _restamp(t: Topic, parts: list[bytes], shift: float) -> list[bytes]:
    msg = decode(t, parts)
    msg.stamp += shift
    if msg.src_stamp is not None:
        msg.src_stamp += shift
    return encode(t, msg)


class Player:
    """Publishes a log's messages on their topics with the original timing.

    Broker topics (health, control) are published by binding their out_port,
    standing in for the supervisor's broker. With ``restamp`` the stamps are
    moved to now so that consumers do not see the data as stale.
    """

    def __init__(self, path: str | Path, config: dict, topics: Iterable[str] | None = None,
                 speed: float = 1.0, restamp: bool = True, ctx: zmq.Context | None = None):
        self.path = Path(path)
        self.header, _ = read_log(self.path)
        self.names = [n for n in (list(topics) if topics else self.header["topics"]) if n in TOPICS]
        self.speed = speed
        self.restamp = restamp
        self.ctx = ctx or zmq.Context.instance()
        self.socks: dict[str, zmq.Socket] = {}
        for n in self.names:
            t = TOPICS[n]
            s = self.ctx.socket(zmq.PUB)
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.SNDHWM, 10000)
            bind(s, bind_address(t, config, out=t.pattern == "broker"))
            self.socks[n] = s
        self.sent = {n: 0 for n in self.names}
        self._stop = threading.Event()

    def run(self, loop: bool = False, warmup_s: float = 0.3) -> dict[str, int]:
        time.sleep(warmup_s)  # subscribers connect (ZeroMQ's slow joiner)
        try:
            while not self._stop.is_set():
                _, recs = read_log(self.path)
                t0_log = None
                t0 = time.time()
                for t, name, parts in recs:
                    if self._stop.is_set():
                        break
                    if name not in self.socks:
                        continue
                    if t0_log is None:
                        t0_log = t
                    wait = t0 + (t - t0_log) / self.speed - time.time()
                    if wait > 0:
                        self._stop.wait(wait)
                    if self.restamp:
                        try:
                            parts = _restamp(TOPICS[name], parts, t0 - t0_log)
                        except Exception:
                            pass  # a malformed record travels as it was recorded
                    self.socks[name].send_multipart(parts)
                    self.sent[name] += 1
                if not loop:
                    break
        finally:
            for s in self.socks.values():
                s.close(0)
        return self.sent

    def stop(self) -> None:
        self._stop.set()


__all__ = ["Recorder", "Player", "read_log", "messages", "RecordingError"]
