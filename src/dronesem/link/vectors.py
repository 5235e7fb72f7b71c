"""Builds the shared test vectors (``tests/vectors/serial_frames.json``).

The file is committed; the Python tests and the firmware's host C tests both
check their codecs against it, so the two cannot drift apart. Regenerate it
only when the frame format itself changes (docs/architecture.md §7)::

    python -m dronesem.link.vectors > tests/vectors/serial_frames.json
"""

from __future__ import annotations

import json
import struct
import sys

from . import codec as c


def _f32(x: float) -> float:
    """The float32 nearest x, as the double that represents it exactly."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _sensor(name: str, seq: int, ms: int, tof: list[int], accel: list[float], gyro: list[float]) -> dict:
    accel = [_f32(v) for v in accel]
    gyro = [_f32(v) for v in gyro]
    return {
        "name": name,
        "type": c.TYPE_SENSOR,
        "hex": c.encode_sensor(seq, ms, tof, accel, gyro).hex(),
        "sensor": {
            "sender_seq": seq,
            "sender_ms": ms,
            "tof_raw": tof,
            "tof_mm": [c.tof_valid(v) for v in tof],
            "accel_mps2": accel,
            "gyro_rps": gyro,
        },
    }


def _mavlink(name: str, data: bytes) -> dict:
    (frame,) = c.encode_mavlink(data)
    return {"name": name, "type": c.TYPE_MAVLINK, "hex": frame.hex(), "mavlink_hex": data.hex()}


def _link(name: str, ok: int, fail: int, rssi: int) -> dict:
    return {
        "name": name,
        "type": c.TYPE_LINK_STATUS,
        "hex": c.encode_link_status(ok, fail, rssi).hex(),
        "link_status": {"espnow_ok": ok, "espnow_fail": fail, "rssi": rssi},
    }


# A MAVLink v2 HEARTBEAT (GCS, system 255): fixed bytes so the vector does not
# depend on pymavlink's version.
HEARTBEAT_V2 = bytes.fromhex("fd09000000ffbe0000000000000006080000035c2b")


def build() -> dict:
    frames = [
        _sensor("sensor_typical", 1, 10, [1243, 1911, 870, 655, 412, 998],
                [-0.11, 0.07, 9.81], [0.01, -0.02, -0.09]),
        _sensor("sensor_invalid_tof", 4294967295, 4294967290, [0xFFFF, 8190, 29, 4001, 30, 4000],
                [0.0, -0.0, -19.6133], [3.5, -3.5, 0.0]),
        _sensor("sensor_sync_in_payload", 0x5AA5, 0xA55AA55A, [0x5AA5, 0xA55A, 100, 200, 300, 400],
                [1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]),
        _mavlink("mavlink_one_byte", b"\xfd"),
        _mavlink("mavlink_heartbeat_v2", HEARTBEAT_V2),
        _mavlink("mavlink_max_250", bytes(range(250))),
        _link("link_status_typical", 12345, 17, -67),
        _link("link_status_extremes", 0, 4294967295, -128),
    ]
    by = {f["name"]: bytes.fromhex(f["hex"]) for f in frames}
    good_a, good_b, mav, link = by["sensor_typical"], by["sensor_invalid_tof"], by["mavlink_heartbeat_v2"], by["link_status_typical"]
    bad_crc = bytearray(good_a)
    bad_crc[10] ^= 0x01
    wrong_len = bytes([0xA5, 0x5A, c.TYPE_SENSOR, 43]) + bytes(43) + b"\x00\x00"
    streams_spec = [
        ("garbage_between_frames", b"\x00\x13\x37" + good_a + b"\xff\xa5\x00" + good_b, None),
        ("bad_crc_then_good", bytes(bad_crc) + good_b, None),
        ("truncated_then_good", good_a[:20] + good_b, None),
        ("wrong_length_then_good", wrong_len + mav, None),
        ("unknown_type_then_good", b"\xa5\x5a\x07\x02\x00\x00" + link, None),
        ("zero_length_mavlink_then_good", c.encode_frame(c.TYPE_MAVLINK, b"") + good_a, None),
        ("split_sync_at_end", good_a + b"\xa5", "incomplete"),
        ("partial_frame_at_end", good_b + good_a[:30], "incomplete"),
    ]
    streams = []
    for name, data, note in streams_spec:
        p = c.FrameParser()
        got = p.feed(data)
        pending = p.pending
        got += p.flush()
        names = []
        for d in got:
            for f in frames:
                if bytes.fromhex(f["hex"]) == c.encode_decoded(d):
                    names.append(f["name"])
                    break
            else:
                raise AssertionError(f"stream {name}: decoded a frame that is not a vector")
        streams.append({
            "name": name,
            "hex": data.hex(),
            "frames": names,
            "errors": dict(p.errors),  # after flush (end of stream)
            "pending_before_flush": pending,
            **({"note": note} if note else {}),
        })
    return {
        "format": "docs/architecture.md section 7: A5 5A | type u8 | len u8 | payload | crc u16 LE, "
                  "CRC-16/CCITT-FALSE over type, len, payload",
        "crc": [
            {"ascii": "123456789", "crc": 0x29B1},
            {"hex": "", "crc": c.crc16_ccitt_false(b"")},
            {"hex": "012c" + "00" * 44, "crc": c.crc16_ccitt_false(bytes.fromhex("012c" + "00" * 44))},
        ],
        "tof_valid_range_mm": [c.TOF_MIN_MM, c.TOF_MAX_MM],
        "frames": frames,
        "streams": streams,
    }


def main() -> int:
    json.dump(build(), sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
