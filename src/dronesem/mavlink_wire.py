"""MAVLink 1 or 2 on the wire (``mavlink.version``).

pymavlink's MAVLink 2 dialect (``dialects.v20``) parses packets of both
versions, so every reader here keeps it. For writing, its ``force_mavlink1``
switch only changes the header: the payload still carries the MAVLink 2
extension fields (COMMAND_ACK's progress, RC_CHANNELS_OVERRIDE's channels 9-18,
SET_ATTITUDE_TARGET's thrust_body ...), a length a MAVLink-1-only autopilot
(an APM 2.8 on ArduCopter 3.2, the paper's board) may reject. MAVLink 1 is
therefore packed by pymavlink's MAVLink 1 dialect (``dialects.v10``, the same
``WIRE_PROTOCOL_VERSION`` switch mavutil uses): the message re-built from its
MAVLink 1 fields, start byte 0xFE, the same CRC extra. A message MAVLink 1
cannot carry (id above 255) has no MAVLink 1 form.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v10 import ardupilotmega as mavlink1

VERSIONS = (1, 2)
MAGIC = {1: 0xFE, 2: 0xFD}  # the start byte of a packet of each version


def check_version(value: Any, key: str = "mavlink.version") -> int:
    """The MAVLink version a config asks for: 1 or 2, else ValueError saying so."""
    if not isinstance(value, bool) and value in (1, 2, "1", "2"):
        return int(value)
    raise ValueError(f"{key} is {value!r}; use 2 (MAVLink 2) or 1 (MAVLink 1, for old boards such as an APM 2.8)")


def packet_version(msg: Any) -> int | None:
    """The version of the packet a decoded message came in (from its start byte)."""
    try:
        buf = msg.get_msgbuf()
    except Exception:
        return None
    if not buf:
        return None
    return {0xFE: 1, 0xFD: 2}.get(buf[0])


def to_mavlink1(msg: Any) -> Any | None:
    """The MAVLink 1 dialect's message with msg's MAVLink 1 fields, or None when
    MAVLink 1 has no such message (id above 255)."""
    cls = mavlink1.mavlink_map.get(msg.get_msgId())
    if cls is None:
        return None
    # Text fields: the constructor takes the raw bytes, kept as _<name>_raw.
    return cls(*(getattr(msg, f"_{f}_raw", getattr(msg, f)) for f in cls.fieldnames))


def pack(msg: Any, mav: Any, version: int) -> bytes | None:
    """msg (built by pymavlink's MAVLink 2 dialect) as the bytes of one packet of
    ``version``, with mav's sequence number and ids; mav's sequence number moves on.
    None (and nothing moves) when MAVLink 1 cannot carry msg."""
    if version == 1:
        m1 = to_mavlink1(msg)
        if m1 is None:
            return None
        buf = m1.pack(mav, force_mavlink1=True)  # never signed: MAVLink 1 has no signing
    else:
        buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)
    return buf
