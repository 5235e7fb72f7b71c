"""Frames of the serial link between the laptop and the ESP32 receiver (docs/architecture.md §7).

Little-endian, both directions::

    0xA5 0x5A | type u8 | len u8 | payload[len] | crc u16

The CRC is CRC-16/CCITT-FALSE over type, len and payload. The C side
(``firmware/common/dronesem_frame.h``) implements the same format; both are
checked against ``tests/vectors/serial_frames.json``.

``FrameParser`` takes arbitrary chunks of bytes, resynchronises on the sync
word after garbage, truncated frames and bad CRCs, and counts each kind of
error instead of raising.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence, Union

SYNC = b"\xa5\x5a"
SYNC0, SYNC1 = 0xA5, 0x5A
HEADER_LEN = 4  # sync (2), type, len
CRC_LEN = 2
OVERHEAD = HEADER_LEN + CRC_LEN
MAX_PAYLOAD = 255  # len is one byte
MAVLINK_CHUNK = 250  # docs/architecture.md §7: MAVLink payloads are 1..250 bytes

TYPE_SENSOR = 0x01
TYPE_MAVLINK = 0x02
TYPE_LINK_STATUS = 0x03

TOF_ORDER = ("front", "back", "right", "left", "up", "down")
TOF_NO_READING = 0xFFFF
TOF_OUT_OF_RANGE = 8190
TOF_MIN_MM = 30  # the sensor's minimum range: a reading below it means "too close"
TOF_MAX_MM = 4000
TOF_TOO_CLOSE_MM = 0  # what a reading below the minimum range becomes on the host

_SENSOR = struct.Struct("<II6H3f3f")
_LINK = struct.Struct("<IIb")
_CRC = struct.Struct("<H")
SENSOR_LEN = _SENSOR.size  # 44
LINK_STATUS_LEN = _LINK.size  # 9

ERROR_KINDS = ("garbage_bytes", "bad_type", "bad_length", "bad_crc", "truncated")


class CodecError(ValueError):
    """A value that cannot be encoded into a frame."""


# --- CRC ---------------------------------------------------------------------------------------
def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0.

    ``binascii.crc_hqx`` is exactly this polynomial without reflection, in C;
    seeded with 0xFFFF it is CCITT-FALSE ("123456789" -> 0x29B1).
    """
    return binascii.crc_hqx(data, 0xFFFF)


def crc16_ccitt_false_reference(data: bytes) -> int:
    """Bit-by-bit definition, kept to check the fast one (and the C one) against."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --- decoded values ------------------------------------------------------------------------------
@dataclass(slots=True)
class SensorSample:
    """One type 0x01 frame: raw values as the sender measured them."""

    sender_seq: int
    sender_ms: int
    tof_raw: tuple[int, ...]  # u16 in TOF_ORDER, 0xFFFF / 8190 untouched
    accel_mps2: tuple[float, float, float]
    gyro_rps: tuple[float, float, float]

    def tof_mm(self) -> dict[str, int | None]:
        """ToF readings by side (``tof_valid``): None for no reading or out of range,
        0 for "too close" (below the minimum range), else mm."""
        return {side: tof_valid(v) for side, v in zip(TOF_ORDER, self.tof_raw)}

    def tof_far(self) -> list[str]:
        """The sides out of range: the sensor saw nothing within its reach (8190, or
        beyond 4000 mm), which is not the same as no reading (0xFFFF)."""
        return [side for side, v in zip(TOF_ORDER, self.tof_raw) if tof_out_of_range(v)]


@dataclass(slots=True)
class LinkStatus:
    """One type 0x03 frame: the receiver's ESP-NOW counters and signal strength."""

    espnow_ok: int
    espnow_fail: int
    rssi: int  # dBm


Value = Union[SensorSample, bytes, LinkStatus]


class Decoded(NamedTuple):
    ftype: int
    value: Value


def tof_out_of_range(raw: int) -> bool:
    """The sensor saw nothing within its reach: 8190, or anything beyond 4000 mm
    but 0xFFFF (no reading)."""
    return raw != TOF_NO_READING and (raw == TOF_OUT_OF_RANGE or raw > TOF_MAX_MM)


def tof_valid(raw: int) -> int | None:
    """What a raw ToF reading means, in mm.

    - None (unknown): 0xFFFF (no reading), 8190 (out of range) and anything
      beyond 4000 mm;
    - 0 (``TOF_TOO_CLOSE_MM``): anything below the sensor's 30 mm minimum range.
      A drone pressed against a wall reads "too close", never "unknown", so
      the shield's reflex triggers (a missing reading counts as far);
    - else the reading itself.

    ``df_tof_host_mm`` in ``firmware/common/dronesem_frame.h`` is the same.
    """
    if raw == TOF_NO_READING or tof_out_of_range(raw):
        return None
    if raw < TOF_MIN_MM:
        return TOF_TOO_CLOSE_MM
    return int(raw)


# --- encoding -------------------------------------------------------------------------------------
def encode_frame(ftype: int, payload: bytes) -> bytes:
    """sync | type | len | payload | crc."""
    if not 0 <= ftype <= 0xFF:
        raise CodecError(f"frame type {ftype} does not fit in a byte")
    n = len(payload)
    if n > MAX_PAYLOAD:
        raise CodecError(f"payload of {n} bytes is longer than {MAX_PAYLOAD}; split it first")
    body = bytes((ftype, n)) + bytes(payload)
    return SYNC + body + _CRC.pack(crc16_ccitt_false(body))


def encode_sensor(
    sender_seq: int,
    sender_ms: int,
    tof_mm: Sequence[int],
    accel: Sequence[float],
    gyro: Sequence[float],
) -> bytes:
    """A type 0x01 frame. ``tof_mm``: raw u16 in the order front, back, right, left, up, down
    (0xFFFF no reading, 8190 out of range)."""
    if len(tof_mm) != 6 or len(accel) != 3 or len(gyro) != 3:
        raise CodecError(
            f"a sensor sample needs 6 ToF, 3 accel and 3 gyro values, got "
            f"{len(tof_mm)}, {len(accel)}, {len(gyro)}"
        )
    try:
        payload = _SENSOR.pack(
            sender_seq & 0xFFFFFFFF, sender_ms & 0xFFFFFFFF,
            *(int(v) for v in tof_mm), *(float(v) for v in accel), *(float(v) for v in gyro),
        )
    except struct.error as e:
        raise CodecError(f"sensor sample out of range ({e}); ToF values are u16 (0..65535)") from None
    return encode_frame(TYPE_SENSOR, payload)


def encode_mavlink(data: bytes) -> list[bytes]:
    """MAVLink bytes as type 0x02 frames of at most 250 payload bytes each."""
    data = bytes(data)
    return [
        encode_frame(TYPE_MAVLINK, data[i : i + MAVLINK_CHUNK])
        for i in range(0, len(data), MAVLINK_CHUNK)
    ]


def encode_link_status(ok: int, fail: int, rssi: int) -> bytes:
    """A type 0x03 frame: ESP-NOW sends that succeeded, failed, and the RSSI in dBm."""
    try:
        payload = _LINK.pack(ok & 0xFFFFFFFF, fail & 0xFFFFFFFF, int(rssi))
    except struct.error:
        raise CodecError(f"rssi {rssi} does not fit in an i8 (-128..127)") from None
    return encode_frame(TYPE_LINK_STATUS, payload)


def encode_decoded(d: Decoded) -> bytes:
    """The frame a decoded value came from (the inverse of parsing one frame)."""
    if d.ftype == TYPE_SENSOR:
        s = d.value
        return encode_sensor(s.sender_seq, s.sender_ms, s.tof_raw, s.accel_mps2, s.gyro_rps)
    if d.ftype == TYPE_MAVLINK:
        return encode_frame(TYPE_MAVLINK, d.value)
    if d.ftype == TYPE_LINK_STATUS:
        s = d.value
        return encode_link_status(s.espnow_ok, s.espnow_fail, s.rssi)
    raise CodecError(f"unknown frame type 0x{d.ftype:02x}")


# --- decoding --------------------------------------------------------------------------------------
def _length_ok(ftype: int, n: int) -> bool | None:
    """True/False for a known type, None for an unknown type."""
    if ftype == TYPE_SENSOR:
        return n == SENSOR_LEN
    if ftype == TYPE_MAVLINK:
        return 1 <= n <= MAVLINK_CHUNK
    if ftype == TYPE_LINK_STATUS:
        return n == LINK_STATUS_LEN
    return None


def decode_payload(ftype: int, payload: bytes) -> Value:
    if ftype == TYPE_SENSOR:
        v = _SENSOR.unpack(payload)
        return SensorSample(v[0], v[1], v[2:8], v[8:11], v[11:14])
    if ftype == TYPE_MAVLINK:
        return bytes(payload)
    if ftype == TYPE_LINK_STATUS:
        return LinkStatus(*_LINK.unpack(payload))
    raise CodecError(f"unknown frame type 0x{ftype:02x}")


def decode_frame(frame: bytes) -> Decoded:
    """Exactly one whole frame -> Decoded; raises CodecError saying what is wrong."""
    p = FrameParser()
    out = p.feed(frame)
    out += p.flush()
    if len(out) != 1 or p.total_errors():
        raise CodecError(f"not exactly one valid frame ({len(out)} decoded, errors {p.errors})")
    return out[0]


@dataclass
class FrameParser:
    """Streaming parser: ``feed`` any chunk, get the frames completed by it.

    Errors are counted in ``errors`` by kind:
    - ``garbage_bytes``: every byte that ended up in no good frame (so the bytes
      fed = bytes of good frames + garbage_bytes + ``pending``);
    - ``bad_type``: a sync word followed by an unknown type;
    - ``bad_length``: a known type with a length it cannot have;
    - ``bad_crc``: a whole frame whose CRC does not match;
    - ``truncated``: a frame cut short by the start of the next one (its CRC
      fails and a valid header starts inside it), or left incomplete at ``flush``.
    After any error the parser restarts the search one byte past the failed sync
    word, so a good frame hidden inside a bad one is still found.
    """

    errors: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_KINDS, 0))
    frames: int = 0
    _buf: bytearray = field(default_factory=bytearray, repr=False)

    def feed(self, chunk: bytes) -> list[Decoded]:
        buf = self._buf
        buf += chunk
        out: list[Decoded] = []
        errors = self.errors
        pos = 0
        n = len(buf)
        while True:
            start = buf.find(SYNC, pos)
            if start < 0:
                # Keep a trailing 0xA5: it may be the first half of the next sync word.
                keep = 1 if n > pos and buf[n - 1] == SYNC0 else 0
                errors["garbage_bytes"] += n - pos - keep
                pos = n - keep
                break
            if start > pos:
                errors["garbage_bytes"] += start - pos
                pos = start
            if n - pos < HEADER_LEN:
                break
            ftype = buf[pos + 2]
            length = buf[pos + 3]
            ok = _length_ok(ftype, length)
            if not ok:
                errors["bad_type" if ok is None else "bad_length"] += 1
                errors["garbage_bytes"] += 1
                pos += 1
                continue
            end = pos + HEADER_LEN + length + CRC_LEN
            if end > n:
                break
            body = buf[pos + 2 : end - CRC_LEN]
            crc = buf[end - 2] | (buf[end - 1] << 8)
            if binascii.crc_hqx(body, 0xFFFF) != crc:
                errors["truncated" if self._restarts_inside(buf, pos + 2, end) else "bad_crc"] += 1
                errors["garbage_bytes"] += 1
                pos += 1
                continue
            payload = bytes(body[2:])
            if ftype == TYPE_SENSOR:
                v = _SENSOR.unpack(payload)
                out.append(Decoded(TYPE_SENSOR, SensorSample(v[0], v[1], v[2:8], v[8:11], v[11:14])))
            elif ftype == TYPE_MAVLINK:
                out.append(Decoded(TYPE_MAVLINK, payload))
            else:
                out.append(Decoded(TYPE_LINK_STATUS, LinkStatus(*_LINK.unpack(payload))))
            pos = end
        if pos:
            del buf[:pos]
        self.frames += len(out)
        return out

    @staticmethod
    def _restarts_inside(buf: bytearray, lo: int, hi: int) -> bool:
        """Whether a plausible frame header lies wholly inside buf[lo:hi]. Only bytes
        inside the failed frame are looked at, so the verdict never depends on how
        the stream was split into chunks."""
        i = buf.find(SYNC, lo, hi)
        while i >= 0:
            if i + 3 < hi and _length_ok(buf[i + 2], buf[i + 3]):
                return True
            i = buf.find(SYNC, i + 1, hi)
        return False

    def flush(self) -> list[Decoded]:
        """End of stream (port closed): a partial frame left over counts as truncated,
        and the bytes after its sync word are searched again, so a short good frame
        that arrived behind a cut-off header is still returned."""
        out: list[Decoded] = []
        while self._buf:
            if len(self._buf) >= 2 and self._buf.startswith(SYNC):
                self.errors["truncated"] += 1
            self.errors["garbage_bytes"] += 1
            rest = bytes(self._buf[1:])
            self._buf.clear()
            out += self.feed(rest)
        return out

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def total_errors(self) -> int:
        return sum(self.errors.values())
