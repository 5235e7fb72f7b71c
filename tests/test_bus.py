"""The bus: every topic's payload round trip through real sockets, malformed
messages dropped and counted, liveness flags, newest-only large streams."""

import time

import msgspec
import numpy as np
import pytest
import zmq

from dronesem import clock
from dronesem import messages as m
from dronesem.bus import Broker, MalformedMessage, Publisher, Subscriber, SubMaster, bind_address, decode, encode
from dronesem.topics import TOPICS, topic


def sample(name: str):
    obj = m.DetectedObject(bbox=[10.0, 20.0, 110.0, 220.0], score=0.9, class_id=57, class_name="sofa",
                           track_id=3, center_m=[0.1, 0.2, 2.5], dims_m=[0.8, 0.9, 2.0], yaw_rad=0.3,
                           state=[0.0] * 11, corners_px=[[1.0, 2.0]] * 8, distance_m=2.5)
    return {
        "detections": m.Detections(frame_id=7, objects=[obj], depth_frame_id=6, src_stamp=1.5),
        "frames": m.Frame(frame_id=7, width=640, height=480, jpeg=b"\xff\xd8" + bytes(range(256)) * 40,
                          src_stamp=1.0, intrinsics=[600.0, 600.0, 320.0, 240.0]),
        "commands": m.Command(vx=0.2, vy=-0.1, vz=0.05, yaw=0.3, source="llm", reason="clear ahead",
                              llm_ms=120.0, e2e_ms=300.0, raw='{"output": {}}'),
        "scene": m.Scene(description="a sofa ahead", frame_id=7, objects=[obj]),
        "sensors": m.Sensors(tof_mm=m.Tof(front=3592, back=1531, right=1911, left=1243, up=1833, down=None),
                             accel_mps2=[-0.11, 0.02, 9.81], gyro_rps=[0.0, 0.01, -0.09],
                             sender_seq=12, sender_ms=120, src_stamp=2.0),
        "depth": m.Depth(frame_id=7, width=4, height=2, dtype="float32", scale=1.0, kind="metric",
                         data=np.arange(8, dtype=np.float32).tobytes()),
        "health": m.Health(process="x", pid=1, rate_hz={"frames": 30.0}, errors={"e": 1}, info={"a": [1, 2]},
                           processes=[m.ProcessState(name="x", pid=1, alive=True)]),
        "telemetry": m.Telemetry(msg_type="HEARTBEAT", fields={"custom_mode": 4}, raw=b"\xfd\x09"),
        "mavlink_tx": m.MavlinkBytes(data=b"\xfd\x01\x02"),
        "control": m.Control(action="hover", origin="test"),
        "sim_camera": m.SimFrame(frame_id=1, width=2, height=1, intrinsics=[1.0, 1.0, 1.0, 0.5],
                                 objects=[m.SimObject(uid=4, class_name="bed", dims_m=[0.6, 1.5, 2.0],
                                                      center_world=[1.0, 2.0, 0.3])],
                                 rgb=bytes(6), depth=bytes(8), seg=bytes(8)),
    }[name]


def test_every_topic_has_a_sample():
    for name in TOPICS:
        assert isinstance(sample(name), TOPICS[name].payload)


@pytest.mark.parametrize("name", list(TOPICS))
def test_round_trip_through_real_sockets(name, bus_config):
    broker = Broker(bus_config) if TOPICS[name].pattern == "broker" else None
    try:
        pub = Publisher(name, bus_config)
        sub = Subscriber(name, bus_config)
        msg = sample(name)
        got = None
        for _ in range(50):  # slow joiner: resend until the subscription is up
            pub.send(msgspec.structs.replace(msg))
            got = sub.recv(timeout_ms=50)
            if got is not None:
                break
        assert got is not None, f"{name}: nothing received"
        assert got.stamp > 0 and got.seq >= 0
        expect = msgspec.to_builtins(msg)
        actual = msgspec.to_builtins(got)
        for k in ("seq", "stamp"):
            expect.pop(k), actual.pop(k)
        assert actual == expect
        assert sub.errors == 0
        pub.close()
        sub.close()
    finally:
        if broker:
            broker.close()


def test_encodings_follow_the_table():
    assert len(encode(topic("frames"), sample("frames"))) == 2
    assert len(encode(topic("sim_camera"), sample("sim_camera"))) == 4
    raw = encode(topic("sensors"), sample("sensors"))[0]
    import zlib
    assert msgspec.msgpack.decode(zlib.decompress(raw))["tof_mm"]["left"] == 1243
    with pytest.raises(TypeError):
        encode(topic("sensors"), sample("commands"))


@pytest.mark.parametrize("parts", [[b"\x00garbage"], [b"\x81\xa1x\x01"], [b"a", b"b", b"c"]])
def test_decode_rejects_malformed(parts):
    with pytest.raises(MalformedMessage):
        decode(topic("commands"), parts)


def test_malformed_message_is_dropped_and_counted(bus_config):
    t = topic("commands")
    ctx = zmq.Context.instance()
    raw = ctx.socket(zmq.PUB)
    raw.bind(bind_address(t, bus_config))
    sub = Subscriber("commands", bus_config)
    good = msgspec.msgpack.encode(m.Command(vx=0, vy=0, vz=0, yaw=0, source="hover", stamp=1.0))
    got = None
    for _ in range(50):
        raw.send(b"\xc1 not msgpack")
        raw.send_multipart([b"two", b"parts"])
        raw.send(good)
        got = sub.recv(timeout_ms=50)
        if got is not None:
            break
    assert got is not None and got.source == "hover"
    sub.drain()
    assert sub.errors >= 2
    assert "commands" in sub.last_error
    raw.close(0)
    sub.close()


@pytest.fixture
def virtual_clock():
    """The process's clock made virtual for one test: the bus's flags are read on
    it (docs/architecture.md §10), so time moves only when the test says."""
    vc = clock.VirtualClock()
    previous = clock.get()
    clock.use(vc)
    try:
        yield vc
    finally:
        clock.use(previous)


def _connected(pub, sub, vc):
    """Past ZeroMQ's slow joiner: send until one arrives (at virtual t = 0)."""
    for _ in range(200):
        pub.send(sample("sensors"))
        if sub.recv(50) is not None:
            sub.drain()
            return
    raise AssertionError("the subscriber never connected")


def _stream(pub, sub, vc, t0, hz, n):
    """n messages at hz in virtual time from t0, each received before time moves on."""
    for k in range(n):
        vc.advance_to(t0 + k / hz)
        pub.send(sample("sensors"))
        assert sub.recv(10_000) is not None, f"message {k} never arrived"
    return t0 + (n - 1) / hz


def test_alive_and_on_time_flip_when_the_stream_stops(bus_config, virtual_clock):
    vc = virtual_clock
    pub = Publisher("sensors", bus_config)
    sub = Subscriber("sensors", bus_config)
    assert not sub.alive and not sub.on_time and sub.age_s() is None
    _connected(pub, sub, vc)
    last = _stream(pub, sub, vc, 10.0, 100.0, 150)  # 1.5 s at the table's 100 Hz
    assert sub.alive
    assert sub.on_time, f"rate {sub.meter.rate():.1f} Hz"
    assert sub.age_s() == 0.0
    vc.advance_to(last + 0.49)  # alive for 10 periods, at least 0.5 s
    assert sub.alive and sub.age_s() == pytest.approx(0.49)
    vc.advance_to(last + 0.51)
    assert not sub.drain()
    assert not sub.alive and not sub.on_time
    pub.close()
    sub.close()


def test_slow_stream_is_alive_but_not_on_time(bus_config, virtual_clock):
    vc = virtual_clock
    pub = Publisher("sensors", bus_config)
    sub = Subscriber("sensors", bus_config)
    _connected(pub, sub, vc)
    _stream(pub, sub, vc, 10.0, 20.0, 20)  # 20 Hz where 100 Hz is expected
    assert sub.alive and not sub.on_time
    assert sub.meter.rate() == pytest.approx(20.0)
    # 89 Hz is still late, 91 Hz on time (90 % of the table's rate)
    _stream(pub, sub, vc, 20.0, 89.0, 200)
    assert sub.alive and not sub.on_time
    _stream(pub, sub, vc, 30.0, 91.0, 200)
    assert sub.alive and sub.on_time
    pub.close()
    sub.close()


def test_publisher_stamps_on_the_process_clock(bus_config, virtual_clock):
    pub = Publisher("sensors", bus_config)
    sub = Subscriber("sensors", bus_config)
    _connected(pub, sub, virtual_clock)
    virtual_clock.advance_to(3.0)
    pub.send(sample("sensors"))
    got = sub.recv(10_000)
    assert got.stamp == virtual_clock.epoch + 3.0
    pub.close()
    sub.close()


def test_large_stream_keeps_only_the_newest_and_a_bounded_queue(bus_config):
    pub = Publisher("frames", bus_config)
    sm = SubMaster(["frames"], bus_config)
    for _ in range(50):
        pub.send(sample("frames"))
        if sm.update(20):
            break
    # A consumer busy for 100 frames gets the newest one, not a backlog.
    for i in range(100):
        f = sample("frames")
        f.frame_id = 1000 + i
        pub.send(f)
    deadline = time.monotonic() + 20.0  # a bound for a loaded machine, not a timing window
    while sm["frames"].frame_id != 1099 and time.monotonic() < deadline:
        if sm.update(100):
            assert len(sm.msgs["frames"]) == 1
    assert sm["frames"].frame_id == 1099
    # A consumer that stops reading holds at most a bounded queue.
    hwm = topic("frames").hwm
    before = sm.subs["frames"].meter.count
    for i in range(3 * hwm):
        f = sample("frames")
        f.frame_id = 5000 + i
        pub.send(f)
    time.sleep(0.5)
    sm.update(100)
    queued = sm.subs["frames"].meter.count - before
    assert queued <= 2 * hwm + 50, queued
    pub.close()
    sm.close()


def test_second_publisher_on_a_port_gets_a_clear_error(bus_config):
    pub = Publisher("commands", bus_config)
    with pytest.raises(OSError, match="already publishes"):
        Publisher("commands", bus_config)
    pub.close()


# --- the sensors stream's zlib: one stored block, read without inflating ---------------------------

def test_sensors_travel_as_one_stored_zlib_block():
    import zlib

    from dronesem.bus import zlib_inflate, zlib_stored

    msg = sample("sensors")
    (frame,) = encode(topic("sensors"), msg)
    body = msgspec.msgpack.encode(msg)
    assert len(frame) == len(body) + 11 and frame[:3] == b"\x78\x01\x01"  # zlib header, final stored block
    assert zlib.decompress(frame) == body  # any zlib reads it
    assert zlib_inflate(frame) == body
    # other writers' streams (compressed, or ISA-L's) are inflated
    from isal import isal_zlib

    for other in (zlib.compress(body, 6), zlib.compress(body, 0), isal_zlib.compress(body, 0)):
        assert zlib_inflate(other) == body
        assert decode(topic("sensors"), [other]).tof_mm.left == 1243
    big = bytes(range(256)) * 300  # beyond one stored block
    assert zlib.decompress(zlib_stored(big)) == big and zlib_inflate(zlib_stored(big)) == big
    assert zlib.decompress(zlib_stored(b"")) == b""


def test_a_bad_checksum_or_length_is_malformed():
    (frame,) = encode(topic("sensors"), sample("sensors"))
    bad_adler = frame[:-1] + bytes([frame[-1] ^ 1])
    bad_len = frame[:3] + bytes([frame[3] ^ 1]) + frame[4:]
    for bad in (bad_adler, bad_len, frame[:-3]):
        with pytest.raises(MalformedMessage, match="sensors"):
            decode(topic("sensors"), [bad])


def test_multipart_encoding_leaves_the_message_whole():
    msg = sample("frames")
    jpeg = msg.jpeg
    header, blob = encode(topic("frames"), msg)
    assert msg.jpeg is jpeg and blob is jpeg
    assert msgspec.msgpack.decode(header)["jpeg"] == b""


def test_rate_meter_keeps_a_bounded_history():
    from dronesem.bus import RateMeter

    rm = RateMeter(window_s=2.0)
    for k in range(10000):
        rm.tick(k * 0.0001)  # 10 kHz for 1 s
    assert len(rm._times) <= RateMeter.MAX_TIMES and rm.count == 10000
    assert rm.rate(1.0) == pytest.approx(10000, rel=0.01)
    assert rm.rate(10.0) == 0.0  # everything left the window


def test_wrong_payload_type_is_refused(bus_config):
    pub = Publisher("sensors", bus_config)
    try:
        with pytest.raises(TypeError, match="carries Sensors"):
            pub.send(sample("commands"))
    finally:
        pub.close()
