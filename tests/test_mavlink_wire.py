"""MAVLink 1 on the wire (mavlink.version: 1): packets a MAVLink-1-only autopilot accepts."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from dronesem import mavlink_wire
from dronesem.config import ConfigError, load_config

M = mavlink


def gcs() -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


# Each message the vehicle layer sends, with its MAVLink 1 payload length (from the
# MAVLink 1 message definitions: no extension fields).
SENT = [
    ("heartbeat", lambda m: m.heartbeat_encode(6, 8, 0, 0, 4), 9),
    ("command_long", lambda m: m.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 33),
    ("set_mode", lambda m: m.set_mode_encode(1, 1, 4), 6),
    ("set_position_target_local_ned",
     lambda m: m.set_position_target_local_ned_encode(0, 1, 1, 9, 2503, 0, 0, 0, 0.5, -0.2, 0.1, 0, 0, 0, 0.3, 0), 53),
    ("set_attitude_target", lambda m: m.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5), 39),
    ("rc_channels_override", lambda m: m.rc_channels_override_encode(1, 1, 1600, 1400, 1500, 1550, 0, 0, 0, 0), 18),
    ("request_data_stream", lambda m: m.request_data_stream_encode(1, 1, 0, 10, 1), 6),
    ("command_ack", lambda m: m.command_ack_encode(400, 0), 3),
    ("statustext", lambda m: m.statustext_encode(6, b"Arming motors"), 51),
]


@pytest.mark.parametrize("name,build,v1_len", SENT, ids=[s[0] for s in SENT])
def test_version_1_packets(name, build, v1_len):
    mav = gcs()
    msg = build(mav)
    buf = mavlink_wire.pack(msg, mav, 1)
    assert buf[0] == 0xFE  # MAVLink 1 start byte
    assert buf[1] == v1_len and len(buf) == 6 + v1_len + 2  # header, payload, CRC: no extension fields
    assert buf[3:5] == bytes([255, 190]) and buf[5] == msg.get_msgId()
    # A MAVLink 1 parser (pymavlink's v1.0 dialect) accepts it: length and CRC extra are right.
    from pymavlink.dialects.v10 import ardupilotmega as mavlink1

    (got1,) = mavlink1.MAVLink(None).parse_buffer(buf)
    (got2,) = mavlink.MAVLink(None).parse_buffer(buf)
    for got in (got1, got2):
        assert got.get_type() == msg.get_type()
        for f in got1.get_fieldnames():
            assert getattr(got, f) == pytest.approx(getattr(msg, f)), f
    assert mavlink_wire.packet_version(got2) == 1


def test_version_2_is_unchanged_and_sequence_numbers_advance():
    a = gcs()
    for i in range(3):
        v2 = mavlink_wire.pack(a.heartbeat_encode(6, 8, 0, 0, 4), a, 2)
        assert v2[0] == 0xFD and v2[4] == 2 * i  # MAVLink 2 header: seq is byte 4
        v1 = mavlink_wire.pack(a.heartbeat_encode(6, 8, 0, 0, 4), a, 1)
        assert v1[0] == 0xFE and v1[2] == 2 * i + 1  # MAVLink 1 header: seq is byte 2, one counter for both
    assert a.total_packets_sent == 6


def test_messages_mavlink_1_cannot_carry():
    mav = gcs()
    # BUTTON_CHANGE (id 257) does not fit MAVLink 1's one-byte id: nothing is packed, the sequence stays.
    msg = mav.button_change_encode(0, 0, 0)
    assert mavlink_wire.to_mavlink1(msg) is None
    assert mavlink_wire.pack(msg, mav, 1) is None and mav.seq == 0
    assert mavlink_wire.pack(msg, mav, 2)[0] == 0xFD and mav.seq == 1


def test_version_is_validated():
    assert load_config(overrides=["mavlink.version=1"])["mavlink"]["version"] == 1
    assert load_config()["mavlink"]["version"] == 2
    with pytest.raises(ConfigError, match="mavlink.version"):
        load_config(overrides=["mavlink.version=3"])
    with pytest.raises(ValueError, match="mavlink.version"):
        mavlink_wire.check_version(3)
    from dronesem.vehicle import Vehicle

    cfg = load_config()
    cfg["mavlink"]["version"] = 0
    with pytest.raises(ConfigError, match=r"^config key .mavlink.version. must be one of 1, 2, got 0$"):
        Vehicle(cfg)


def test_simulated_fc_answers_in_the_version_it_hears():
    from dronesem.sim.flight_controller import Link

    out: list[bytes] = []
    link = Link("test", out.append)
    g = gcs()
    hb = lambda: g.heartbeat_encode(6, 8, 0, 0, 4)  # noqa: E731
    link.send(hb())
    assert out[-1][0] == 0xFD  # MAVLink 2 until it hears otherwise
    link.feed(mavlink_wire.pack(hb(), g, 1))
    link.send(hb())
    link.send(link.mav.command_ack_encode(400, 0))
    assert out[-2][0] == 0xFE and out[-1][0] == 0xFE and out[-1][1] == 3  # COMMAND_ACK without extensions
    link.feed(mavlink_wire.pack(hb(), g, 2))
    link.send(hb())
    assert out[-1][0] == 0xFD
    # one sequence number per packet sent (a ground station counts gaps as lost packets)
    parser = mavlink.MAVLink(None)
    assert [m.get_seq() for d in out for m in parser.parse_buffer(d)] == [0, 1, 2, 3]
    assert Link("v1", out.append, version=1).version == 1
