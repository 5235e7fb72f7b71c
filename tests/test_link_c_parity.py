"""The firmware's C parser and the Python parser give the same frames and the
same error counts on the same random streams (the C side is built with the
system compiler; skipped where there is none)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dronesem.link import codec as c

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"


@pytest.fixture(scope="module")
def c_parser() -> Path:
    if not (shutil.which("make") and (shutil.which("cc") or shutil.which("gcc"))):
        pytest.skip("no C compiler or make: the firmware parser cannot be built here")
    r = subprocess.run(["make", "-s", "-C", str(FIRMWARE), "parse-stdin"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return FIRMWARE / "build" / "parse_stdin"


def run_c(binary: Path, data: bytes, chunk: int) -> tuple[list[tuple[int, bytes]], dict, int]:
    out = subprocess.run([str(binary), str(chunk)], input=data, capture_output=True, check=True).stdout.decode()
    frames, errors, pending = [], {}, -1
    for line in out.splitlines():
        kind, *rest = line.split(" ")
        if kind == "F":
            frames.append((int(rest[0]), bytes.fromhex(rest[1]) if len(rest) > 1 else b""))
        else:
            vals = [int(v) for v in rest]
            errors = dict(zip(("garbage_bytes", "bad_type", "bad_length", "bad_crc", "truncated"), vals[:5]))
            pending = vals[5]
    return frames, errors, pending


def run_py(data: bytes) -> tuple[list[tuple[int, bytes]], dict, int]:
    p = c.FrameParser()
    got = p.feed(data)
    pending = p.pending
    got += p.flush()
    return [(d.ftype, c.encode_decoded(d)[4:-2]) for d in got], dict(p.errors), pending


pieces = st.one_of(
    st.binary(max_size=40),
    st.builds(lambda b: c.encode_mavlink(b)[0], st.binary(min_size=1, max_size=250)),
    st.builds(c.encode_link_status, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), st.integers(-128, 127)),
    st.builds(lambda s: c.encode_sensor(s, s, [s & 0xFFFF] * 6, [1.5, -2, 9.8], [0, 0.25, -1]), st.integers(0, 2**32 - 1)),
    st.sampled_from([b"\xa5", b"\xa5\x5a", b"\xa5\x5a\x01", b"\xa5\x5a\x01\x2c", b"\xa5\x5a\x02\x00", b"\xa5\x5a\x09\x01"]),
)


def mangle(data: bytes, flips: list[int]) -> bytes:
    b = bytearray(data)
    for f in flips:
        if b:
            b[f % len(b)] ^= 1 + (f % 255)
    return bytes(b)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(pieces, max_size=12), st.lists(st.integers(0, 10_000), max_size=4), st.integers(1, 300))
def test_c_and_python_parsers_agree(c_parser, parts, flips, chunk):
    data = mangle(b"".join(parts), flips)
    assert run_c(c_parser, data, chunk) == run_py(data)
