"""The vehicle layer against a fake ArduCopter: real MAVLink 2 bytes over UDP,
a pseudo-terminal and the sensor bridge's ZeroMQ topics, decoded by pymavlink."""

from __future__ import annotations

import copy
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from dronesem.vehicle import (
    TYPE_MASK_VEL_YAW,
    TYPE_MASK_VEL_YAW_RATE,
    Vehicle,
    VehicleCommandError,
    VehicleLinkError,
)
from test_vehicle_fake import FakeCopter, PtyLink, UdpLink, ZmqLink, all_finite


def fast(config: dict, **mav) -> dict:
    cfg = copy.deepcopy(config)
    cfg["mavlink"].update({"ack_timeout_s": 0.25, "retries": 2, "stream_hz": 0})
    cfg["mavlink"].update(mav)
    return cfg


@pytest.fixture
def udp_fake():
    fake = FakeCopter(UdpLink()).start()
    yield fake
    fake.stop()


@pytest.fixture
def connected(bus_config, udp_fake):
    v = Vehicle(fast(bus_config), url=udp_fake.link.url)
    v.connect(timeout_s=3.0)
    yield v, udp_fake
    v.close()


def test_gcs_heartbeat_about_1hz_over_udp(bus_config, udp_fake):
    v = Vehicle(fast(bus_config), url=udp_fake.link.url)
    v.connect(timeout_s=3.0)
    try:
        t0 = time.monotonic()
        time.sleep(2.5)
        beats = [(t, m) for t, m in udp_fake.stamped("HEARTBEAT") if t >= t0]
    finally:
        v.close()
    assert 2 <= len(beats) <= 4, f"{len(beats)} GCS heartbeats in 2.5 s"
    gaps = [b[0] - a[0] for a, b in zip(beats, beats[1:])]
    assert all(0.6 < g < 1.4 for g in gaps), gaps
    hb = beats[0][1]
    assert hb.type == mavlink.MAV_TYPE_GCS
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert hb.get_srcSystem() == 255 and hb.get_srcComponent() == 190


def test_velocity_frame_type_mask_and_signs(connected):
    v, fake = connected
    v.send_velocity(0.3, -0.2, 0.2, 0.5)  # forward, left, UP, turn right
    m = fake.wait_for("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert m.coordinate_frame == mavlink.MAV_FRAME_BODY_OFFSET_NED == 9
    assert m.type_mask == TYPE_MASK_VEL_YAW == 0b0000100111000111
    assert (m.target_system, m.target_component) == (1, 1)
    assert m.vx == pytest.approx(0.3) and m.vy == pytest.approx(-0.2)
    assert m.vz == pytest.approx(-0.2)  # up is negative z in NED
    assert m.yaw == pytest.approx(0.5)  # right = clockwise = positive NED yaw
    assert m.yaw_rate == 0.0

    v.hover()
    h = fake.wait_for("SET_POSITION_TARGET_LOCAL_NED", 2)[-1]
    assert h.type_mask == TYPE_MASK_VEL_YAW_RATE == 0b0000010111000111
    assert (h.vx, h.vy, h.vz, h.yaw_rate) == (0.0, 0.0, 0.0, 0.0)


def test_yaw_rate_mode_and_body_ned_frame(bus_config, udp_fake):
    v = Vehicle(fast(bus_config, yaw_mode="rate", yaw_rate_period_s=0.5, frame="body_ned"),
                url=udp_fake.link.url)
    v.connect(timeout_s=3.0)
    try:
        v.send_velocity(0.0, 0.1, -0.1, -0.4)
        m = udp_fake.wait_for("SET_POSITION_TARGET_LOCAL_NED")[-1]
    finally:
        v.close()
    assert m.coordinate_frame == mavlink.MAV_FRAME_BODY_NED
    assert m.type_mask == TYPE_MASK_VEL_YAW_RATE
    assert m.vz == pytest.approx(0.1)  # down
    assert m.yaw_rate == pytest.approx(-0.8)  # -0.4 rad over 0.5 s, to the left


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), None, "fast"])
def test_non_finite_velocity_is_never_sent(connected, bad):
    v, fake = connected
    for args in ((bad, 0, 0, 0), (0, bad, 0, 0), (0, 0, bad, 0), (0, 0, 0, bad)):
        with pytest.raises(ValueError):
            v.send_velocity(*args)
    v.send_velocity(0.1, 0.0, 0.0, 0.0)  # a marker after the rejected ones
    got = fake.wait_for("SET_POSITION_TARGET_LOCAL_NED")
    time.sleep(0.05)
    got = fake.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert len(got) == 1 and got[0].vx == pytest.approx(0.1)
    assert all(all_finite(m) for m in got)


def test_ack_lost_once_is_retried(connected):
    v, fake = connected
    fake.drop_first.add(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    v.arm()
    sent = [m for m in fake.of_type("COMMAND_LONG") if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [m.confirmation for m in sent] == [0, 1]
    assert sent[1].param1 == 1.0
    assert v.state.last_ack.result == mavlink.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 2
    while not v.state.armed and time.monotonic() < deadline:
        time.sleep(0.02)
    assert v.state.armed


def test_info_is_json_friendly(connected):
    import json

    v, fake = connected
    v.arm()
    info = v.info()
    json.dumps(info)
    assert info["connected"] and info["url"] == fake.link.url and info["control"] == "guided"
    assert info["commands"][-1]["command"] == "arm()" and info["commands"][-1]["result"] == "ACCEPTED"
    assert info["system"] == [1, 1]


def test_denied_raises_without_retry(connected):
    v, fake = connected
    fake.deny.add(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    with pytest.raises(VehicleCommandError) as e:
        v.arm()
    assert e.value.command == "arm()" and e.value.result_name == "DENIED"
    assert "arm()" in str(e.value) and "DENIED" in str(e.value)
    assert len(fake.of_type("COMMAND_LONG")) == 1


def test_no_ack_times_out_after_retries(connected):
    v, fake = connected
    fake.ignore.add(mavlink.MAV_CMD_NAV_TAKEOFF)
    with pytest.raises(VehicleCommandError) as e:
        v.takeoff(1.0)
    assert e.value.result is None and "TIMEOUT" in str(e.value) and "takeoff" in str(e.value)
    sent = fake.of_type("COMMAND_LONG")
    assert [m.confirmation for m in sent] == [0, 1, 2]  # retries = 2
    assert all(m.param7 == pytest.approx(1.0) for m in sent)


def test_in_progress_waits_without_resend(connected):
    v, fake = connected
    fake.in_progress.add(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    fake.in_progress_s = 0.4  # longer than ack_timeout_s
    v.arm()
    assert len(fake.of_type("COMMAND_LONG")) == 1


def test_set_mode_command_and_heartbeat(connected):
    v, fake = connected
    v.set_mode("guided")
    m = fake.of_type("COMMAND_LONG")[-1]
    assert m.command == mavlink.MAV_CMD_DO_SET_MODE
    assert m.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and m.param2 == 4
    deadline = time.monotonic() + 2
    while v.state.mode != "GUIDED" and time.monotonic() < deadline:
        time.sleep(0.02)
    assert v.state.mode == "GUIDED"
    with pytest.raises(ValueError, match="unknown ArduCopter mode"):
        v.set_mode("WARP")


def test_set_mode_falls_back_to_set_mode_message(connected):
    v, fake = connected
    fake.unsupported.add(mavlink.MAV_CMD_DO_SET_MODE)  # old firmware
    v.set_mode("ALT_HOLD")
    sm = fake.wait_for("SET_MODE")[-1]
    assert sm.custom_mode == 2 and sm.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert v.state.mode == "ALT_HOLD"


def test_set_mode_message_refused(connected):
    v, fake = connected
    fake.ignore.add(mavlink.MAV_CMD_DO_SET_MODE)
    fake.set_mode_result = mavlink.MAV_RESULT_FAILED
    with pytest.raises(VehicleCommandError) as e:
        v.set_mode("GUIDED_NOGPS")
    assert e.value.result_name == "FAILED" and "GUIDED_NOGPS" in str(e.value)
    assert fake.mode_name() == "STABILIZE"
    log = v.command_log()
    assert [(c["command"], c["result"], c["tries"]) for c in log] == [
        ("set_mode(GUIDED_NOGPS)", "TIMEOUT", 3), ("set_mode(GUIDED_NOGPS)", "FAILED", 1)]


def test_state_kept_from_telemetry(connected):
    v, fake = connected
    fake.alt = 0.7
    fake.armed = True
    fake.yaw = 1.25
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline and not (v.state.armed and abs(v.state.alt_m - 0.7) < 1e-3):
        time.sleep(0.02)
    st = v.state
    assert st.connected and st.armed and st.mode == "STABILIZE"
    assert st.alt_m == pytest.approx(0.7) and st.alt_source == "local"
    assert st.roll == pytest.approx(0.01) and st.pitch == pytest.approx(-0.02)
    assert st.yaw == pytest.approx(1.25)
    assert st.heartbeat_age_s is not None and st.heartbeat_age_s < 1.0
    assert (st.target_system, st.target_component) == (1, 1)


def test_rc_override_pwm_mapping(bus_config, udp_fake):
    v = Vehicle(fast(bus_config, control="rc_override"), url=udp_fake.link.url)
    v.connect(timeout_s=3.0)
    try:
        v.send_velocity(0.2, 0.1, 0.1, 0.5)
        m = udp_fake.wait_for("RC_CHANNELS_OVERRIDE")[-1]
        assert (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw) == (1530, 1440, 1550, 1575)
        assert (m.chan5_raw, m.chan8_raw) == (65535, 65535)  # untouched
        v.send_velocity(5.0, -5.0, -5.0, 9.0)  # clamped to rc_limit_pwm
        m = udp_fake.wait_for("RC_CHANNELS_OVERRIDE", 2)[-1]
        assert (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw) == (1100, 1100, 1100, 1900)
        v.hover()
        m = udp_fake.wait_for("RC_CHANNELS_OVERRIDE", 3)[-1]
        assert (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw) == (1500, 1500, 1500, 1500)
        v.release_rc()
        m = udp_fake.wait_for("RC_CHANNELS_OVERRIDE", 4)[-1]
        assert m.chan1_raw == 0 and m.chan8_raw == 0
    finally:
        v.close()


def test_guided_nogps_attitude_target(bus_config, udp_fake):
    v = Vehicle(fast(bus_config, control="guided_nogps"), url=udp_fake.link.url)
    v.connect(timeout_s=3.0)
    try:
        v.send_velocity(0.5, 0.0, 0.3, 0.0)
        m = udp_fake.wait_for("SET_ATTITUDE_TARGET")[-1]
    finally:
        v.close()
    w, x, y, z = m.q
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    assert pitch == pytest.approx(-math.radians(5.0), abs=1e-4)  # nose down to fly forward
    assert m.thrust == pytest.approx(0.5 + 0.5 * 0.3 / 2.5)
    assert m.type_mask == 0b111


def test_pty_serial_link(bus_config):
    """The vehicle opens the pty's slave path as a serial device; the fake reads the master fd."""
    fake = FakeCopter(PtyLink()).start()
    v = Vehicle(fast(bus_config), url=fake.link.url)
    try:
        v.connect(timeout_s=3.0)
        hb = fake.wait_for("HEARTBEAT")[0]
        assert hb.type == mavlink.MAV_TYPE_GCS
        fake.drop_first.add(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        v.arm()
        assert [m.confirmation for m in fake.of_type("COMMAND_LONG")] == [0, 1]
        v.send_velocity(0.0, 0.25, 0.2, -0.3)
        m = fake.wait_for("SET_POSITION_TARGET_LOCAL_NED")[-1]
        assert (m.coordinate_frame, m.type_mask) == (9, TYPE_MASK_VEL_YAW)
        assert (m.vy, m.vz, m.yaw) == pytest.approx((0.25, -0.2, -0.3))
    finally:
        v.close()
        fake.stop()


def test_bridge_transport_over_zeromq(bus_config):
    """url: bridge: bytes out on mavlink_tx, in as Telemetry.raw on telemetry."""
    fake = FakeCopter(ZmqLink(bus_config)).start()
    v = Vehicle(fast(bus_config, url="bridge"))
    try:
        v.connect(timeout_s=5.0)
        fake.wait_for("HEARTBEAT", timeout=5.0)
        fake.drop_first.add(mavlink.MAV_CMD_DO_SET_MODE)
        v.set_mode("GUIDED")
        v.arm()
        v.send_velocity(0.4, 0.0, -0.1, 0.2)
        m = fake.wait_for("SET_POSITION_TARGET_LOCAL_NED")[-1]
        assert (m.vx, m.vz, m.yaw) == pytest.approx((0.4, 0.1, 0.2))
        modes = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_DO_SET_MODE]
        assert [c.confirmation for c in modes] == [0, 1]
        deadline = time.monotonic() + 2
        while not (v.state.armed and v.state.mode == "GUIDED") and time.monotonic() < deadline:
            time.sleep(0.02)
        assert v.state.armed and v.state.mode == "GUIDED"
    finally:
        v.close()
        fake.stop()


def test_bridge_telemetry_without_raw_bytes(bus_config):
    """A bridge that decoded MAVLink itself (fields only) still feeds the state."""
    from dronesem.bus import Publisher
    from dronesem.messages import Telemetry

    pub = Publisher("telemetry", bus_config)
    v = Vehicle(fast(bus_config, url="bridge"))
    try:
        v.connect(timeout_s=0)
        deadline = time.monotonic() + 3
        while not v.state.connected and time.monotonic() < deadline:
            pub.send(Telemetry(msg_type="HEARTBEAT", fields={
                "type": 2, "autopilot": 3, "base_mode": 128 | 1, "custom_mode": 9, "system_status": 4}))
            pub.send(Telemetry(msg_type="GLOBAL_POSITION_INT", fields={"relative_alt": 1500}))
            time.sleep(0.05)
        time.sleep(0.1)
        st = v.state
        assert st.connected and st.armed and st.mode == "LAND" and st.alt_m == pytest.approx(1.5)
    finally:
        v.close()
        pub.close()


def test_no_heartbeat_raises_link_error(bus_config):
    link = UdpLink()  # bound, but nobody answers
    v = Vehicle(fast(bus_config), url=link.url)
    try:
        with pytest.raises(VehicleLinkError, match="no HEARTBEAT"):
            v.connect(timeout_s=0.3)
        assert not v.state.connected
    finally:
        v.close()
        link.close()


def test_bad_settings_are_named(bus_config):
    with pytest.raises(ValueError, match="mavlink.control"):
        Vehicle(fast(bus_config, control="joystick"))
    with pytest.raises(ValueError, match="mavlink.frame"):
        Vehicle(fast(bus_config, frame="local_ned"))
    with pytest.raises(ValueError, match="mavlink.yaw_mode"):
        Vehicle(fast(bus_config, yaw_mode="absolute"))
    v = Vehicle(fast(bus_config), url="/nonexistent/ttyX")
    with pytest.raises(OSError, match="cannot open MAVLink link"):
        v.connect(timeout_s=0)


def test_command_before_connect_is_an_error(bus_config):
    v = Vehicle(fast(bus_config), url="udpout:127.0.0.1:9")
    with pytest.raises(VehicleLinkError, match="connect"):
        v.arm()
    with pytest.raises(ValueError):
        v.takeoff(float("nan"))


def test_data_streams_requested_after_first_heartbeat(bus_config, udp_fake):
    v = Vehicle(fast(bus_config, stream_hz=7), url=udp_fake.link.url)
    v.connect(timeout_s=3.0)
    try:
        req = udp_fake.wait_for("REQUEST_DATA_STREAM", timeout=3.0)[0]
    finally:
        v.close()
    assert (req.target_system, req.req_message_rate, req.start_stop) == (1, 7, 1)
    assert req.req_stream_id == mavlink.MAV_DATA_STREAM_ALL


def test_altitude_sources_in_order(bus_config):
    from dronesem.bus import Publisher
    from dronesem.messages import Telemetry

    pub = Publisher("telemetry", bus_config)
    v = Vehicle(fast(bus_config, url="bridge"))

    def feed(msg_type, **fields):
        pub.send(Telemetry(msg_type=msg_type, fields=fields))

    def settle(pred):
        deadline = time.monotonic() + 3
        while not pred(v.state) and time.monotonic() < deadline:
            time.sleep(0.02)
        return v.state

    try:
        v.connect(timeout_s=0)
        # VFR_HUD is above sea level: counted from the disarmed reading.
        st = settle(lambda st: (feed("VFR_HUD", alt=112.0), st.alt_source == "hud")[1])
        assert st.alt_m == pytest.approx(0.0)
        feed("HEARTBEAT", type=2, autopilot=3, base_mode=128, custom_mode=4, system_status=4)
        settle(lambda st: st.armed)
        st = settle(lambda st: (feed("VFR_HUD", alt=113.5), st.alt_m > 1.0)[1])
        assert st.alt_m == pytest.approx(1.5)
        st = settle(lambda st: (feed("DISTANCE_SENSOR", orientation=25, current_distance=120), st.alt_source == "rangefinder")[1])
        assert st.alt_m == pytest.approx(1.2)
        st = settle(lambda st: (feed("GLOBAL_POSITION_INT", relative_alt=1300), st.alt_source == "relative")[1])
        assert st.alt_m == pytest.approx(1.3)
        st = settle(lambda st: (feed("LOCAL_POSITION_NED", z=-1.4), st.alt_source == "local")[1])
        assert st.alt_m == pytest.approx(1.4)
    finally:
        v.close()
        pub.close()
    with pytest.raises(ValueError, match="mavlink.alt_source"):
        Vehicle(fast(bus_config, alt_source="baro"))
