"""The shared test vectors (``tests/vectors/serial_frames.json``), written by hand.

The file is committed; the Python tests and the firmware's host C tests both
check their codecs against it. Nothing here calls the codec under test
(``dronesem.link.codec``): the frames are laid out byte by byte from the
format of docs/architecture.md §7, the CRCs are published check values or the
firmware's C ``df_crc16`` (``firmware/common/dronesem_frame.h``) run on each
frame's type, length and payload, and what the parser must make of each
stream (frames, error counts, bytes left pending) is worked out by hand in
the comments beside it. Regenerate the file after changing this one::

    python -m dronesem.link.vectors > tests/vectors/serial_frames.json
"""

from __future__ import annotations

import json
import struct
import sys

SENSOR, MAVLINK, LINK_STATUS = 0x01, 0x02, 0x03


def _f32(x: float) -> float:
    """The float32 nearest x, as the double that represents it exactly."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _le(nbytes: int, v: int) -> bytes:
    return int(v).to_bytes(nbytes, "little", signed=v < 0)


def _frame(ftype: int, payload: bytes, crc: int) -> bytes:
    """A5 5A | type | len | payload | crc (little-endian)."""
    return bytes((0xA5, 0x5A, ftype, len(payload))) + payload + _le(2, crc)


# --- CRC-16/CCITT-FALSE check values (poly 0x1021, init 0xFFFF, no reflection, xorout 0) ----------
# "123456789" is the catalogue's check value; "" is the init value itself; "A" and
# 256 x "A" are the classic published table for this CRC with init 0xFFFF.
CRC_CHECKS = [
    {"ascii": "123456789", "crc": 0x29B1},
    {"hex": "", "crc": 0xFFFF},
    {"ascii": "A", "crc": 0xB915},
    {"ascii": "A" * 256, "crc": 0xEA0B},
]


# --- frames: fields, the hand-written meaning of the ToF readings, and the C CRC ------------------
def _sensor(name, seq, ms, tof, tof_mm, accel, gyro, crc) -> dict:
    """u32 seq, u32 ms, u16 tof x6, f32 accel x3, f32 gyro x3, all little-endian (44 bytes)."""
    accel = [_f32(v) for v in accel]
    gyro = [_f32(v) for v in gyro]
    payload = _le(4, seq) + _le(4, ms) + b"".join(_le(2, t) for t in tof)
    payload += b"".join(struct.pack("<f", v) for v in accel + gyro)
    assert len(payload) == 44
    return {
        "name": name,
        "type": SENSOR,
        "hex": _frame(SENSOR, payload, crc).hex(),
        "sensor": {"sender_seq": seq, "sender_ms": ms, "tof_raw": tof, "tof_mm": tof_mm,
                   "accel_mps2": accel, "gyro_rps": gyro},
    }


def _mavlink(name: str, data: bytes, crc: int) -> dict:
    return {"name": name, "type": MAVLINK, "hex": _frame(MAVLINK, data, crc).hex(), "mavlink_hex": data.hex()}


def _link(name: str, ok: int, fail: int, rssi: int, crc: int) -> dict:
    """u32 ok, u32 fail, i8 rssi (9 bytes)."""
    payload = _le(4, ok) + _le(4, fail) + struct.pack("<b", rssi)
    return {"name": name, "type": LINK_STATUS, "hex": _frame(LINK_STATUS, payload, crc).hex(),
            "link_status": {"espnow_ok": ok, "espnow_fail": fail, "rssi": rssi}}


# A MAVLink v2 HEARTBEAT (GCS, system 255): fixed bytes so the vector does not
# depend on pymavlink's version.
HEARTBEAT_V2 = bytes.fromhex("fd09000000ffbe0000000000000006080000035c2b")

# ToF meaning (docs/architecture.md §7): None for 0xFFFF (no reading), 8190 (out of
# range) and anything beyond 4000 mm; 0 ("too close") below the 30 mm minimum range.
FRAMES = [
    _sensor("sensor_typical", 1, 10, [1243, 1911, 870, 655, 412, 998], [1243, 1911, 870, 655, 412, 998],
            [-0.11, 0.07, 9.81], [0.01, -0.02, -0.09], crc=0xFF50),
    _sensor("sensor_invalid_tof", 4294967295, 4294967290, [0xFFFF, 8190, 29, 4001, 30, 4000],
            [None, None, 0, None, 30, 4000], [0.0, -0.0, -19.6133], [3.5, -3.5, 0.0], crc=0x5055),
    _sensor("sensor_sync_in_payload", 0x5AA5, 0xA55AA55A, [0x5AA5, 0xA55A, 100, 200, 300, 400],
            [None, None, 100, 200, 300, 400], [1.0, 2.0, 3.0], [-1.0, -2.0, -3.0], crc=0xB4FA),
    _sensor("sensor_touching", 2, 20, [0, 1, 15, 29, 30, 8191], [0, 0, 0, 0, 30, None],
            [0.0, 0.0, 9.80665], [0.0, 0.0, 0.0], crc=0x4E27),
    _mavlink("mavlink_one_byte", b"\xfd", crc=0xAF7F),
    _mavlink("mavlink_heartbeat_v2", HEARTBEAT_V2, crc=0xE551),
    _mavlink("mavlink_max_250", bytes(range(250)), crc=0xD9F4),
    _link("link_status_typical", 12345, 17, -67, crc=0x2184),
    _link("link_status_extremes", 0, 4294967295, -128, crc=0xC5E3),
]


def _bytes(name: str) -> bytes:
    return next(bytes.fromhex(f["hex"]) for f in FRAMES if f["name"] == name)


def _errors(garbage_bytes=0, bad_type=0, bad_length=0, bad_crc=0, truncated=0) -> dict:
    return {"garbage_bytes": garbage_bytes, "bad_type": bad_type, "bad_length": bad_length,
            "bad_crc": bad_crc, "truncated": truncated}


def _streams() -> list[dict]:
    """Each stream with what the parser must return for it (after the end-of-stream flush).

    The parser's rules: a failed frame (unknown type, impossible length, wrong CRC)
    costs one garbage byte, its first, and the search restarts one byte later; every
    byte that ends up in no good frame counts as garbage; a wrong CRC counts as
    ``truncated`` when a valid header starts inside the failed frame, else ``bad_crc``;
    at the end of the stream a left-over partial frame counts as ``truncated``.
    """
    a, b = _bytes("sensor_typical"), _bytes("sensor_invalid_tof")  # 50 bytes each
    mav, link = _bytes("mavlink_heartbeat_v2"), _bytes("link_status_typical")  # 27 and 15 bytes
    bad_crc = bytearray(a)
    bad_crc[10] ^= 0x01  # a bit of sender_ms: the CRC no longer matches
    wrong_len = bytes([0xA5, 0x5A, SENSOR, 43]) + bytes(43) + b"\x00\x00"  # 49 bytes
    zero_mav = _frame(MAVLINK, b"", 0x7B6D)  # A5 5A 02 00 6D 7B: a MAVLink frame must carry 1..250 bytes
    assert b"\xa5\x5a" not in a[1:] and b"\xa5" not in a[1:30]  # no header hidden in sensor_typical
    specs = [
        # 3 bytes before the first frame and 3 between (FF A5 00: A5 00 is no sync word).
        ("garbage_between_frames", b"\x00\x13\x37" + a + b"\xff\xa5\x00" + b,
         ["sensor_typical", "sensor_invalid_tof"], _errors(garbage_bytes=6), 0, None),
        # The bad frame: its sync byte, then the 49 bytes after it (no header inside), all garbage.
        ("bad_crc_then_good", bytes(bad_crc) + b, ["sensor_invalid_tof"], _errors(garbage_bytes=50, bad_crc=1), 0, None),
        # 20 bytes of a frame whose 44-byte length swallows the next frame's header: truncated,
        # and those 20 bytes are garbage.
        ("truncated_then_good", a[:20] + b, ["sensor_invalid_tof"], _errors(garbage_bytes=20, truncated=1), 0, None),
        # A sensor frame of 43 bytes: bad length, its 49 bytes are garbage.
        ("wrong_length_then_good", wrong_len + mav, ["mavlink_heartbeat_v2"], _errors(garbage_bytes=49, bad_length=1),
         0, None),
        # Type 7 does not exist: 6 bytes of garbage.
        ("unknown_type_then_good", b"\xa5\x5a\x07\x02\x00\x00" + link, ["link_status_typical"],
         _errors(garbage_bytes=6, bad_type=1), 0, None),
        # A MAVLink frame of length 0: bad length, 6 bytes of garbage.
        ("zero_length_mavlink_then_good", zero_mav + a, ["sensor_typical"], _errors(garbage_bytes=6, bad_length=1),
         0, None),
        # A lone A5 at the end may be half a sync word: held back (1 pending), garbage at the flush.
        ("split_sync_at_end", a + b"\xa5", ["sensor_typical"], _errors(garbage_bytes=1), 1, "incomplete"),
        # 30 bytes of a 50-byte frame at the end: held back, then truncated and 30 bytes of garbage.
        ("partial_frame_at_end", b + a[:30], ["sensor_invalid_tof"], _errors(garbage_bytes=30, truncated=1), 30,
         "incomplete"),
    ]
    return [{"name": name, "hex": data.hex(), "frames": frames, "errors": errors,
             "pending_before_flush": pending, **({"note": note} if note else {})}
            for name, data, frames, errors, pending, note in specs]


def build() -> dict:
    return {
        "format": "docs/architecture.md section 7: A5 5A | type u8 | len u8 | payload | crc u16 LE, "
                  "CRC-16/CCITT-FALSE over type, len, payload",
        "crc": CRC_CHECKS,
        "tof_valid_range_mm": [30, 4000],
        "frames": FRAMES,
        "streams": _streams(),
    }


def main() -> int:
    json.dump(build(), sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
