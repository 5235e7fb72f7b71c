"""Publishers and subscribers over ZeroMQ that encode through the topic table.

A daemon is short::

    pm = Publisher("detections", config)
    sm = SubMaster(["frames", "depth"], config)
    while True:
        sm.update(100)
        if sm.updated["frames"]:
            pm.send(Detections(...))

Malformed messages are dropped and counted (``errors``), never raised.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
import zlib
from collections import deque
from typing import Any, Iterable

import msgspec
import zmq
from isal import isal_zlib

from . import clock
from .topics import TOPICS, Topic, topic as lookup_topic

log = logging.getLogger(__name__)

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[str, msgspec.msgpack.Decoder] = {}


def _decoder(t: Topic) -> msgspec.msgpack.Decoder:
    dec = _decoders.get(t.name)
    if dec is None:
        dec = _decoders[t.name] = msgspec.msgpack.Decoder(t.payload)
    return dec


class MalformedMessage(ValueError):
    """A message that does not decode as its topic's payload."""


# --- encoding ----------------------------------------------------------------------------
# --- zlib(msgpack) ------------------------------------------------------------------------------
# A sensor sample is ~200 bytes of msgpack: deflate cannot shrink it (ISA-L's
# fastest level made it 300 bytes), and setting up a deflate or inflate stream
# costs more than the whole one-way trip through ZeroMQ. So the bus writes the
# sample as a zlib stream of one stored block (RFC 1950/1951: header 78 01, the
# final stored block 01 LEN ~LEN, the bytes, their Adler-32), which every zlib
# reads, and reads such a stream back by checking its header, lengths and
# Adler-32 (~0.5 us instead of ~1.5 us with ISA-L, ~9 us with zlib); any other
# zlib stream (another writer's, compressed) goes through ISA-L's inflate.
_STORED_HEAD = struct.Struct("<BBBHH")  # CMF, FLG, block header, LEN, NLEN
_ADLER = struct.Struct(">I")
_STORED_MAX = 0xFFFF


_stored_heads: dict[int, bytes] = {}


def zlib_stored(data: bytes) -> bytes:
    """data as a zlib stream of stored blocks (no compression)."""
    n = len(data)
    head = _stored_heads.get(n)
    if head is None:
        if n > _STORED_MAX:
            return zlib.compress(data, 0)
        head = _stored_heads[n] = _STORED_HEAD.pack(0x78, 0x01, 0x01, n, n ^ 0xFFFF)
    return head + data + _ADLER.pack(zlib.adler32(data))


def zlib_inflate(data: bytes) -> bytes:
    """The bytes of a zlib stream: a single stored block read directly, anything else inflated."""
    n = len(data) - 11
    if n >= 0:
        cmf, flg, block, length, nlength = _STORED_HEAD.unpack_from(data)
        if block == 0x01 and length == n and length ^ nlength == 0xFFFF and cmf == 0x78 and flg == 0x01:
            body = data[7:-4]
            if zlib.adler32(body) != _ADLER.unpack_from(data, n + 7)[0]:
                raise MalformedMessage("zlib stream: Adler-32 does not match")
            return body
    return isal_zlib.decompress(data)


def encode(t: Topic, msg: msgspec.Struct) -> list[bytes]:
    """Message -> list of ZeroMQ frames, by the topic's encoding."""
    if not isinstance(msg, t.payload):
        raise TypeError(f"topic {t.name!r} carries {t.payload.__name__}, not {type(msg).__name__}")
    if t.encoding == "msgpack":
        return [_encoder.encode(msg)]
    if t.encoding == "zlib-msgpack":
        return [zlib_stored(_encoder.encode(msg))]
    if t.encoding == "multipart":
        # The header without its blobs: they travel as parts of their own. Emptied
        # on the message for the encoding and put back (no copy of the message).
        blobs = [getattr(msg, f) for f in t.blobs]
        try:
            for f in t.blobs:
                setattr(msg, f, b"")
            header = _encoder.encode(msg)
        finally:
            for f, b in zip(t.blobs, blobs):
                setattr(msg, f, b)
        return [header, *blobs]
    raise ValueError(f"topic {t.name!r}: unknown encoding {t.encoding!r}")


_DECODE_ERRORS = (MalformedMessage, msgspec.DecodeError, msgspec.ValidationError, zlib.error, isal_zlib.error)


def decode(t: Topic, parts: list[bytes]) -> Any:
    """ZeroMQ frames -> message; raises MalformedMessage naming the topic and the reason."""
    try:
        return _decode(t, parts)
    except _DECODE_ERRORS as e:
        raise MalformedMessage(f"{t.name}: {e}") from None


def _fast_decoder(t: Topic):
    """decode for one topic as a closure, for the subscriber's hot path: the same
    result and the same errors (unwrapped: the caller names the topic)."""
    if t.encoding == "zlib-msgpack":
        dec = _decoder(t).decode
        head, adler, check = _STORED_HEAD.unpack_from, zlib.adler32, _ADLER.unpack_from

        def run(parts: list[bytes]) -> Any:
            if len(parts) != 1:
                raise MalformedMessage(f"expected 1 frame, got {len(parts)}")
            data = parts[0]
            n = len(data) - 11  # zlib_inflate, inlined: a 100 Hz stream
            if n >= 0:
                cmf, flg, block, length, nlength = head(data)
                if block == 0x01 and length == n and length ^ nlength == 0xFFFF and cmf == 0x78 and flg == 0x01:
                    body = data[7:-4]
                    if adler(body) != check(data, n + 7)[0]:
                        raise MalformedMessage("zlib stream: Adler-32 does not match")
                    return dec(body)
            return dec(isal_zlib.decompress(data))
        return run
    if t.encoding == "msgpack":
        dec = _decoder(t).decode

        def run(parts: list[bytes]) -> Any:
            if len(parts) != 1:
                raise MalformedMessage(f"expected 1 frame, got {len(parts)}")
            return dec(parts[0])
        return run
    return lambda parts: _decode(t, parts)


def _decode(t: Topic, parts: list[bytes]) -> Any:
    if t.encoding == "msgpack":
        if len(parts) != 1:
            raise MalformedMessage(f"expected 1 frame, got {len(parts)}")
        return _decoder(t).decode(parts[0])
    if t.encoding == "zlib-msgpack":
        if len(parts) != 1:
            raise MalformedMessage(f"expected 1 frame, got {len(parts)}")
        return _decoder(t).decode(zlib_inflate(parts[0]))
    if t.encoding == "multipart":
        if len(parts) != 1 + len(t.blobs):
            raise MalformedMessage(
                f"expected {1 + len(t.blobs)} frames (header, {', '.join(t.blobs)}), got {len(parts)}"
            )
        msg = _decoder(t).decode(parts[0])
        for f, blob in zip(t.blobs, parts[1:]):
            setattr(msg, f, blob)
        return msg
    raise MalformedMessage(f"topic {t.name!r}: unknown encoding {t.encoding!r}")


# --- endpoints ---------------------------------------------------------------------------------
def _bus_cfg(config: dict | None) -> dict:
    return (config or {}).get("bus", {}) if config else {}


def port_of(t: Topic, config: dict | None, out: bool = False) -> int:
    bus = _bus_cfg(config)
    base = t.out_port if out else t.port
    base = bus.get("ports", {}).get(t.name + ("_out" if out else ""), base)
    return int(base) + int(bus.get("port_offset", 0))


def bind_address(t: Topic, config: dict | None, out: bool = False) -> str:
    host = _bus_cfg(config).get("bind_host", "127.0.0.1")
    return f"tcp://{host}:{port_of(t, config, out)}"


def connect_address(t: Topic, config: dict | None, out: bool = False) -> str:
    bus = _bus_cfg(config)
    host = bus.get("hosts", {}).get(t.name, bus.get("connect_host", "127.0.0.1"))
    return f"tcp://{host}:{port_of(t, config, out)}"


def bind(sock: zmq.Socket, address: str, wait_s: float = 1.0) -> None:
    """Bind, waiting a moment when the port is still held by a socket just
    closed in this process (ZeroMQ releases it asynchronously)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            sock.bind(address)
            return
        except zmq.ZMQError as e:
            if e.errno != zmq.EADDRINUSE or time.monotonic() >= deadline:
                raise
            time.sleep(0.05)


def context() -> zmq.Context:
    return zmq.Context.instance()


# --- rate meter ----------------------------------------------------------------------------------------
class RateMeter:
    """Messages per second over a sliding window of recent arrival times.

    Times come from the process's clock (``clock.monotonic``: real time unless a
    virtual clock is in use, docs/architecture.md §10), or are passed in.
    """

    # Arrival times kept: enough for the window at up to 2,000 messages per second;
    # beyond that the rate is taken over the newest MAX_TIMES arrivals. Old times
    # leave on the next rate(), so tick() is an append.
    MAX_TIMES = 4096

    def __init__(self, window_s: float = 2.0):
        self.window_s = window_s
        self._times: deque[float] = deque(maxlen=self.MAX_TIMES)
        self.count = 0
        self.last: float | None = None

    def tick(self, now: float | None = None) -> None:
        now = clock.monotonic() if now is None else now
        self._times.append(now)
        self.count += 1
        self.last = now

    def _trim(self, now: float) -> None:
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    def rate(self, now: float | None = None) -> float:
        now = clock.monotonic() if now is None else now
        self._trim(now)
        n = len(self._times)
        if n < 2:
            return 0.0 if n == 0 else 1.0 / self.window_s
        span = max(now - self._times[0], self._times[-1] - self._times[0])
        return (n - 1) / span if span > 0 else 0.0


# --- publisher --------------------------------------------------------------------------------------------
class Publisher:
    def __init__(
        self,
        name: str,
        config: dict | None = None,
        ctx: zmq.Context | None = None,
        address: str | None = None,
    ):
        self.topic = lookup_topic(name)
        self.ctx = ctx or context()
        self.sock = self.ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, max(self.topic.hwm, 10))
        if address is not None:
            self.address = address
            bind(self.sock, address)
        elif self.topic.pattern == "broker":
            self.address = connect_address(self.topic, config)
            self.sock.connect(self.address)
        else:
            self.address = bind_address(self.topic, config)
            try:
                bind(self.sock, self.address)
            except zmq.ZMQError as e:
                self.sock.close(0)
                raise OSError(
                    f"cannot publish {self.topic.name!r} on {self.address}: {e.strerror}; "
                    f"another process already publishes it (is dronesem already running?) "
                    f"or set bus.ports.{self.topic.name} / bus.port_offset"
                ) from None
        self.seq = 0
        self.meter = RateMeter()
        # One frame (msgpack, zlib(msgpack)): encoded and sent here directly, the hot path
        # of the 100 Hz sensors; several (multipart): through encode(), blobs without a copy.
        t = self.topic
        self._one_frame = None
        if t.encoding == "msgpack":
            self._one_frame = _encoder.encode
        elif t.encoding == "zlib-msgpack":
            self._one_frame = lambda msg, enc=_encoder.encode: zlib_stored(enc(msg))

    def send(self, msg: msgspec.Struct) -> None:
        msg.seq = self.seq
        self.seq += 1
        if not msg.stamp:
            msg.stamp = clock.time()
        one = self._one_frame
        if one is not None and type(msg) is self.topic.payload:
            self.sock.send(one(msg))
        else:
            self.sock.send_multipart(encode(self.topic, msg), copy=False)  # also raises on a wrong type
        self.meter.tick()

    def send_raw(self, parts: list[bytes]) -> None:
        self.sock.send_multipart(parts, copy=False)
        self.meter.tick()

    def close(self) -> None:
        self.sock.close(0)


# --- subscriber ---------------------------------------------------------------------------------------------
class Liveness:
    """``alive``: a message within 10 periods (at least 0.5 s); ``on_time``: the
    measured rate at least 90 % of the expected one; from ``meter`` and
    ``expected_hz``, on the process's clock."""

    @property
    def alive(self) -> bool:
        last = self.meter.last
        if last is None:
            return False
        if self.expected_hz <= 0:
            return True
        return clock.monotonic() - last < max(10.0 / self.expected_hz, 0.5)

    @property
    def on_time(self) -> bool:
        if self.expected_hz <= 0:
            return self.alive
        return self.alive and self.meter.rate() >= 0.9 * self.expected_hz

    def age_s(self) -> float | None:
        return None if self.meter.last is None else clock.monotonic() - self.meter.last


class Subscriber(Liveness):
    """One topic. ``alive``: a message within 10 periods (at least 0.5 s);
    ``on_time``: the measured rate is at least 90 % of the expected one. Both,
    and ``age_s``, are read on the process's clock (``clock.monotonic``), so a
    virtual clock decides them in simulated time.

    Large streams are newest-only: their queue (``hwm`` messages, several
    seconds of the stream) is drained on every read and only the newest kept,
    so a consumer that was busy for a while gets the newest frame, not a
    backlog, and the queue stays bounded.
    """

    def __init__(
        self,
        name: str,
        config: dict | None = None,
        ctx: zmq.Context | None = None,
        address: str | None = None,
        rate_hz: float | None = None,
        hwm: int | None = None,
    ):
        self.topic = lookup_topic(name)
        self.name = name
        self.ctx = ctx or context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.RCVHWM, self.topic.hwm if hwm is None else hwm)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"")
        if address is None:
            out = self.topic.pattern == "broker"
            address = connect_address(self.topic, config, out=out)
        self.address = address
        self.sock.connect(address)
        self.expected_hz = self.topic.rate_hz if rate_hz is None else rate_hz
        self.meter = RateMeter()
        self.errors = 0
        self.last_error = ""
        self.latest: Any = None
        self._rcvtimeo = -1
        self._decode = _fast_decoder(self.topic)

    def _recv_parts(self) -> list[bytes] | None:
        try:
            return self.sock.recv_multipart(zmq.NOBLOCK)
        except zmq.Again:
            return None

    # Raw frames, for the recorder: no decoding, no counting of errors.
    def recv_raw(self, timeout_ms: int = 0) -> list[bytes] | None:
        if timeout_ms and not self.sock.poll(timeout_ms):
            return None
        return self._recv_parts()

    def _accept(self, parts: list[bytes]) -> Any:
        try:
            msg = self._decode(parts)
        except _DECODE_ERRORS as e:
            self.errors += 1
            self.last_error = f"{self.name}: {e}"
            if self.errors <= 3 or self.errors % 100 == 0:
                log.warning("dropped malformed %s message (%d so far): %s", self.name, self.errors, e)
            return None
        self.meter.tick()
        self.latest = msg
        return msg

    def drain(self) -> list[Any]:
        """Every message waiting now, oldest first (malformed ones dropped)."""
        out = []
        while (parts := self._recv_parts()) is not None:
            msg = self._accept(parts)
            if msg is not None:
                out.append(msg)
        return out

    def recv(self, timeout_ms: int = 1000) -> Any:
        """The next well-formed message, or None after timeout_ms."""
        deadline = time.monotonic() + timeout_ms / 1000
        left = max(int(timeout_ms), 0)
        while True:
            # A receive timeout instead of poll(): pyzmq builds a Poller per poll() call.
            if left != self._rcvtimeo:
                self.sock.setsockopt(zmq.RCVTIMEO, left)
                self._rcvtimeo = left
            try:
                parts = self.sock.recv_multipart()
            except zmq.Again:
                return None
            msg = self._accept(parts)
            if msg is not None:
                return msg
            left = int((deadline - time.monotonic()) * 1000)  # a malformed one: wait on
            if left <= 0:
                return None

    def recv_latest(self, timeout_ms: int = 0) -> Any:
        """Drain to the newest message; wait up to timeout_ms if none is waiting."""
        msgs = self.drain()
        if not msgs and timeout_ms:
            first = self.recv(timeout_ms)
            msgs = [first] + self.drain() if first is not None else []
        return msgs[-1] if msgs else None

    def close(self) -> None:
        self.sock.close(0)


class SubMaster:
    """Several topics polled together. After ``update``: ``updated[name]``,
    ``msgs[name]`` (everything received in this update, oldest first; only the
    newest for large streams) and ``sm[name]`` (the newest ever)."""

    def __init__(
        self,
        names: Iterable[str],
        config: dict | None = None,
        ctx: zmq.Context | None = None,
        addresses: dict[str, str] | None = None,
        rates: dict[str, float] | None = None,
    ):
        addresses = addresses or {}
        rates = rates or {}
        self.subs = {
            n: Subscriber(n, config, ctx, addresses.get(n), rates.get(n)) for n in names
        }
        self.poller = zmq.Poller()
        for s in self.subs.values():
            self.poller.register(s.sock, zmq.POLLIN)
        self.updated = {n: False for n in self.subs}
        self.msgs: dict[str, list[Any]] = {n: [] for n in self.subs}

    def update(self, timeout_ms: int = 100) -> bool:
        for n in self.subs:
            self.updated[n] = False
            self.msgs[n] = []
        if not dict(self.poller.poll(timeout_ms)):
            return False
        for n, s in self.subs.items():
            got = s.drain()
            if got:
                self.msgs[n] = got[-1:] if s.topic.large else got
                self.updated[n] = True
        return any(self.updated.values())

    def __getitem__(self, name: str) -> Any:
        return self.subs[name].latest

    def alive(self, name: str) -> bool:
        return self.subs[name].alive

    def on_time(self, name: str) -> bool:
        return self.subs[name].on_time

    @property
    def all_alive(self) -> bool:
        return all(s.alive for s in self.subs.values())

    def errors(self) -> dict[str, int]:
        return {n: s.errors for n, s in self.subs.items() if s.errors}

    def close(self) -> None:
        for s in self.subs.values():
            s.close()


# --- broker for many-publisher topics -------------------------------------------------------------------
class Broker:
    """XSUB/XPUB forwarders for every "broker" topic (health, control), in a thread."""

    def __init__(self, config: dict | None = None, ctx: zmq.Context | None = None):
        self.ctx = ctx or context()
        self._threads: list[threading.Thread] = []
        self._controls: list[zmq.Socket] = []
        self.addresses: dict[str, tuple[str, str]] = {}
        for t in TOPICS.values():
            if t.pattern != "broker":
                continue
            front = self.ctx.socket(zmq.XSUB)
            back = self.ctx.socket(zmq.XPUB)
            for s in (front, back):
                s.setsockopt(zmq.LINGER, 0)
            a_in, a_out = bind_address(t, config), bind_address(t, config, out=True)
            try:
                bind(front, a_in)
                bind(back, a_out)
            except zmq.ZMQError as e:
                front.close(0)
                back.close(0)
                self.close()
                raise OSError(
                    f"cannot run the {t.name!r} broker on {a_in} / {a_out}: {e.strerror}; "
                    "is another dronesem already running? (dronesem status)"
                ) from None
            ctl_addr = f"inproc://broker-{t.name}-{id(self)}"
            ctl = self.ctx.socket(zmq.PAIR)
            ctl.bind(ctl_addr)
            self._controls.append(ctl)
            self.addresses[t.name] = (a_in, a_out)
            th = threading.Thread(
                target=self._run, args=(front, back, ctl_addr), name=f"broker-{t.name}", daemon=True
            )
            th.start()
            self._threads.append(th)

    def _run(self, front: zmq.Socket, back: zmq.Socket, ctl_addr: str) -> None:
        ctl = self.ctx.socket(zmq.PAIR)
        ctl.connect(ctl_addr)
        try:
            zmq.proxy_steerable(front, back, None, ctl)
        except zmq.ZMQError:
            pass
        finally:
            for s in (front, back, ctl):
                s.close(0)

    def close(self) -> None:
        for ctl in self._controls:
            try:
                ctl.send(b"TERMINATE")
            except zmq.ZMQError:
                pass
        for th in self._threads:
            th.join(timeout=1.0)
        for ctl in self._controls:
            ctl.close(0)
        self._controls.clear()
        self._threads.clear()
