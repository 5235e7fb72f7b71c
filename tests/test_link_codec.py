"""The serial frame codec (docs/architecture.md §7): round trips, shared vectors, fuzzing."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dronesem.link import codec as c
from dronesem.link.text_format import TextLineParser, format_line, parse_line, TextLineError

VECTORS = json.loads((Path(__file__).parent / "vectors" / "serial_frames.json").read_text())


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --- CRC -----------------------------------------------------------------------------------------
def test_crc_check_value():
    assert c.crc16_ccitt_false(b"123456789") == 0x29B1
    assert c.crc16_ccitt_false_reference(b"123456789") == 0x29B1


@given(st.binary(max_size=300))
def test_crc_fast_matches_definition(data):
    assert c.crc16_ccitt_false(data) == c.crc16_ccitt_false_reference(data)


def test_crc_vectors():
    """Published check values of CRC-16/CCITT-FALSE, not values this code computed."""
    assert len(VECTORS["crc"]) >= 4
    for v in VECTORS["crc"]:
        data = v["ascii"].encode() if "ascii" in v else bytes.fromhex(v["hex"])
        assert c.crc16_ccitt_false(data) == v["crc"]
        assert c.crc16_ccitt_false_reference(data) == v["crc"]


# --- round trips -----------------------------------------------------------------------------------
def test_sensor_round_trip():
    frame = c.encode_sensor(7, 70, [1243, 1911, 0xFFFF, 8190, 29, 4000], [-0.11, 0.07, 9.81], [0.01, -0.02, -0.09])
    assert frame[:2] == c.SYNC and frame[2] == c.TYPE_SENSOR and frame[3] == 44 and len(frame) == 50
    d = c.decode_frame(frame)
    assert d.ftype == c.TYPE_SENSOR
    s = d.value
    assert (s.sender_seq, s.sender_ms) == (7, 70)
    assert s.tof_raw == (1243, 1911, 0xFFFF, 8190, 29, 4000)
    assert s.accel_mps2 == tuple(f32(v) for v in (-0.11, 0.07, 9.81))
    assert s.gyro_rps == tuple(f32(v) for v in (0.01, -0.02, -0.09))
    # 29 mm is below the 30 mm minimum range: too close (0), not unknown.
    assert s.tof_mm() == {"front": 1243, "back": 1911, "right": None, "left": None, "up": 0, "down": 4000}
    # Both nulls are unknown to the shield; only the left one saw nothing within its reach.
    assert s.tof_far() == ["left"]
    assert c.encode_decoded(d) == frame


def test_mavlink_round_trip_and_split():
    data = bytes(range(256)) * 3  # 768 bytes -> 250 + 250 + 250 + 18
    frames = c.encode_mavlink(data)
    assert [f[3] for f in frames] == [250, 250, 250, 18]
    p = c.FrameParser()
    out = p.feed(b"".join(frames))
    assert [d.ftype for d in out] == [c.TYPE_MAVLINK] * 4
    assert b"".join(d.value for d in out) == data
    assert p.total_errors() == 0
    assert c.encode_mavlink(b"") == []


def test_link_status_round_trip():
    d = c.decode_frame(c.encode_link_status(123, 4, -67))
    assert d == c.Decoded(c.TYPE_LINK_STATUS, c.LinkStatus(123, 4, -67))


def test_encode_rejects_bad_input():
    with pytest.raises(c.CodecError, match="6 ToF"):
        c.encode_sensor(0, 0, [1, 2, 3], [0, 0, 0], [0, 0, 0])
    with pytest.raises(c.CodecError, match="u16"):
        c.encode_sensor(0, 0, [70000, 0, 0, 0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(c.CodecError, match="i8"):
        c.encode_link_status(0, 0, -200)
    with pytest.raises(c.CodecError, match="split"):
        c.encode_frame(c.TYPE_MAVLINK, bytes(300))


@pytest.mark.parametrize("raw,expected", [
    (0xFFFF, None), (8190, None), (8191, None), (4001, None),  # unknown
    (0, 0), (1, 0), (29, 0),  # below the minimum range: touching reads as too close
    (30, 30), (1243, 1243), (4000, 4000),
])
def test_tof_meaning(raw, expected):
    assert c.tof_valid(raw) == expected


# --- shared vectors (the C host tests read the same file) -------------------------------------------
@pytest.mark.parametrize("v", VECTORS["frames"], ids=lambda v: v["name"])
def test_frame_vectors(v):
    frame = bytes.fromhex(v["hex"])
    d = c.decode_frame(frame)
    assert d.ftype == v["type"]
    if "sensor" in v:
        e = v["sensor"]
        s = d.value
        assert s.sender_seq == e["sender_seq"] and s.sender_ms == e["sender_ms"]
        assert list(s.tof_raw) == e["tof_raw"]
        assert [s.tof_mm()[k] for k in c.TOF_ORDER] == e["tof_mm"]
        assert list(s.accel_mps2) == e["accel_mps2"] and list(s.gyro_rps) == e["gyro_rps"]
        assert c.encode_sensor(e["sender_seq"], e["sender_ms"], e["tof_raw"], e["accel_mps2"], e["gyro_rps"]) == frame
    elif "mavlink_hex" in v:
        assert d.value == bytes.fromhex(v["mavlink_hex"])
        assert c.encode_mavlink(d.value) == [frame]
    else:
        e = v["link_status"]
        assert d.value == c.LinkStatus(e["espnow_ok"], e["espnow_fail"], e["rssi"])
        assert c.encode_link_status(e["espnow_ok"], e["espnow_fail"], e["rssi"]) == frame


def _names(decoded):
    by_hex = {v["hex"]: v["name"] for v in VECTORS["frames"]}
    return [by_hex[c.encode_decoded(d).hex()] for d in decoded]


@pytest.mark.parametrize("v", VECTORS["streams"], ids=lambda v: v["name"])
def test_stream_vectors_whole_and_bytewise(v):
    data = bytes.fromhex(v["hex"])
    for chunks in ([data], [data[i : i + 1] for i in range(len(data))]):
        p = c.FrameParser()
        got = [d for ch in chunks for d in p.feed(ch)]
        assert p.pending == v["pending_before_flush"]
        got += p.flush()
        assert _names(got) == v["frames"]
        assert p.errors == v["errors"]


def test_vectors_file_is_current():
    """The committed file is what vectors.py (hand-written expectations) builds."""
    from dronesem.link import vectors

    assert vectors.build() == VECTORS


def test_vectors_do_not_grade_the_codec_against_itself():
    """vectors.py lays the frames out by hand and writes the expected results down;
    it must not call the codec it is there to check."""
    import ast
    import inspect

    from dronesem.link import vectors

    tree = ast.parse(inspect.getsource(vectors))
    imported = {a.name for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)) for a in n.names}
    modules = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "codec" not in imported and not any(m and "codec" in m for m in modules), (imported, modules)


# --- fuzzing ------------------------------------------------------------------------------------
tof_raw = st.integers(0, 0xFFFF)
finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
sensor_frames = st.builds(
    lambda seq, ms, tof, a, g: c.encode_sensor(seq, ms, tof, a, g),
    st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
    st.lists(tof_raw, min_size=6, max_size=6),
    st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3),
)
mavlink_frames = st.binary(min_size=1, max_size=250).map(lambda b: c.encode_mavlink(b)[0])
link_frames = st.builds(c.encode_link_status, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
                        st.integers(-128, 127))
good_frames = st.one_of(sensor_frames, mavlink_frames, link_frames)


def _corrupt(frame: bytes, data) -> bytes:
    kind = data.draw(st.sampled_from(["flip", "truncate", "length"]))
    b = bytearray(frame)
    if kind == "flip":
        i = data.draw(st.integers(2, len(b) - 1))
        b[i] ^= data.draw(st.integers(1, 255))
        return bytes(b)
    if kind == "truncate":
        return bytes(b[: data.draw(st.integers(1, len(b) - 1))])
    b[3] = data.draw(st.integers(0, 255))
    return bytes(b)


def _split(data: bytes, cuts: list[int]) -> list[bytes]:
    cuts = sorted({x % (len(data) + 1) for x in cuts})
    out, last = [], 0
    for x in cuts + [len(data)]:
        out.append(data[last:x])
        last = x
    return out


def _is_subsequence(needles, haystack) -> bool:
    it = iter(haystack)
    return all(any(n == h for h in it) for n in needles)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2000), st.lists(st.integers(0, 5000), max_size=40))
def test_random_bytes_never_raise(data, cuts):
    p = c.FrameParser()
    got = [d for ch in _split(data, cuts) for d in p.feed(ch)]
    got += p.flush()
    good_bytes = sum(len(c.encode_decoded(d)) for d in got)
    # Every byte is accounted for: in a good frame or counted as garbage.
    assert good_bytes + p.errors["garbage_bytes"] == len(data)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_good_frames_recovered_among_corrupt_ones_and_garbage(data):
    items = data.draw(st.lists(st.tuples(good_frames, st.sampled_from(["good", "bad", "garbage"])),
                               min_size=1, max_size=25))
    stream = bytearray()
    good: list[bytes] = []
    n_bad = 0
    for frame, kind in items:
        if kind == "good":
            stream += frame
            good.append(frame)
        elif kind == "bad":
            bad = _corrupt(frame, data)
            if c.FrameParser().feed(bad):  # a corruption that is itself a valid frame is no corruption
                continue
            stream += bad
            n_bad += 1
        else:
            # Garbage with sync bytes in it, the hardest kind.
            stream += data.draw(st.binary(max_size=60).map(lambda b: b.replace(b"\x00", b"\xa5\x5a")))
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=30))
    p = c.FrameParser()
    got = [d for ch in _split(bytes(stream), cuts) for d in p.feed(ch)]
    got += p.flush()
    frames_out = [c.encode_decoded(d) for d in got]
    assert _is_subsequence(good, frames_out), "a good frame was lost"
    if n_bad:
        assert p.total_errors() > 0
    # Same result however the stream is chunked.
    q = c.FrameParser()
    assert [c.encode_decoded(d) for d in q.feed(bytes(stream)) + q.flush()] == frames_out
    assert q.errors == p.errors


# --- the paper's text lines ---------------------------------------------------------------------------
PAPER_LINE = ("Left: 1243 mm, Right: 1911 mm, Front: 870 mm, Back: 655 mm, Up: 412 mm, Bottom: 8190 mm, "
              "AccelX: -0.11 m/s^2, AccelY: 0.07 m/s^2, AccelZ: 9.81 m/s^2, "
              "GyroX: 0.01 rad/s, GyroY: -0.02 rad/s, GyroZ: -0.09 rad/s")


def test_text_line_parses_paper_format():
    s = parse_line(PAPER_LINE)
    assert s.tof_mm() == {"front": 870, "back": 655, "right": 1911, "left": 1243, "up": 412, "down": None}
    assert s.accel_mps2 == (-0.11, 0.07, 9.81) and s.gyro_rps == (0.01, -0.02, -0.09)
    assert parse_line(format_line(s)) == s


def test_text_line_too_close_is_zero_not_unknown():
    line = PAPER_LINE.replace("Left: 1243", "Left: 12").replace("Up: 412", "Up: -3").replace("Front: 870", "Front: 0")
    s = parse_line(line)
    assert s.tof_mm() == {"front": 0, "back": 655, "right": 1911, "left": 0, "up": 0, "down": None}
    # and a value that is no number stays unknown
    assert parse_line(PAPER_LINE.replace("Left: 1243 mm", "Left: Out of range")).tof_mm()["left"] is None


def test_text_line_stream_and_errors():
    p = TextLineParser()
    junk = b"Left: 12 mm, Right: 5\r\n" + b"x" * 600
    out = p.feed(PAPER_LINE.encode()[:50]) + p.feed(PAPER_LINE.encode()[50:] + b"\r\n" + junk)
    out += p.feed(b"\n" + PAPER_LINE.replace("Bottom", "Down").replace("Up: 412", "Up: Out of range").encode() + b"\n")
    assert len(out) == 2 and [s.sender_seq for s in out] == [0, 1]
    assert out[1].tof_mm()["up"] is None and out[1].tof_mm()["down"] is None
    assert p.errors == {"bad_line": 1, "long_line": 1}
    assert "lacks Front" in p.last_error
    with pytest.raises(TextLineError, match="AccelX is not a number"):
        parse_line(PAPER_LINE.replace("AccelX: -0.11", "AccelX: nope"))
    assert not math.isnan(out[0].accel_mps2[0])
