"""The paper's mission sequence against the fake ArduCopter over UDP (real MAVLink bytes)."""

from __future__ import annotations

import copy
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from dronesem.messages import DetectedObject, Detections
from dronesem.vehicle import Mission, Vehicle
from test_vehicle_fake import FakeCopter, UdpLink, all_finite


def cfg_for(config: dict, mav: dict | None = None, **mission) -> dict:
    cfg = copy.deepcopy(config)
    cfg["mavlink"].update({"ack_timeout_s": 0.25, "retries": 2, "stream_hz": 0, **(mav or {})})
    cfg["mission"].update({"sync_s": 0.3, "takeoff_m": 1.0, "pad_confirm": 2, "connect_timeout_s": 3.0,
                           "takeoff_timeout_s": 5.0, "land_timeout_s": 5.0, "hover_hz": 20.0,
                           "climb_mps": 2.0})
    cfg["mission"].update(mission)
    return cfg


def pad(score=0.9, dist=2.0, name="landing_pad") -> Detections:
    return Detections(frame_id=1, objects=[
        DetectedObject(bbox=[0, 0, 10, 10], score=score, class_id=78, class_name=name, distance_m=dist)])


def nothing() -> Detections:
    return Detections(frame_id=1, objects=[
        DetectedObject(bbox=[0, 0, 10, 10], score=0.9, class_id=3, class_name="sofa", distance_m=1.0)])


def wait_phase(mission: Mission, phase: str, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while mission.phase != phase and time.monotonic() < deadline:
        if mission.phase == "failed" and phase != "failed":
            raise AssertionError(f"mission failed: {mission.error}")
        time.sleep(0.01)
    assert mission.phase == phase, f"phase {mission.phase!r} ({mission.error}), wanted {phase!r}"


@pytest.fixture
def fake():
    f = FakeCopter(UdpLink()).start()
    yield f
    f.stop()


def test_full_sequence_lands_on_the_pad(bus_config, fake):
    cfg = cfg_for(bus_config)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        assert not m.exploring()
        m.start()
        wait_phase(m, "explore")
        assert m.exploring()
        assert v.state.alt_m >= 0.9 and v.state.armed and v.state.mode == "GUIDED"
        # The orchestrator's loop: velocities while exploring, the pad lands it.
        for det in (nothing(), pad(), nothing(), pad(), pad()):
            if m.pad_seen(det):
                m.request_land("landing pad seen")
                break
            v.send_velocity(0.3, 0.0, 0.0, 0.1)
        assert not m.exploring()
        wait_phase(m, "landed")
        assert not v.state.armed and fake.mode_name() == "LAND"
    finally:
        m.stop()
        v.close()

    phases = [p for _, p in m.history]
    assert phases == ["connecting", "arming", "takeoff", "sync", "explore", "landing", "landed"]
    assert m.reason == "landing pad seen"
    cmds = [(c.command, c.param1, c.param2, c.param7) for c in fake.of_type("COMMAND_LONG")]
    assert cmds == [
        (mavlink.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 0.0),  # GUIDED
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
        (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 1.0),
        (mavlink.MAV_CMD_DO_SET_MODE, 1.0, 9.0, 0.0),  # LAND
    ]
    targets = fake.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert targets and all(all_finite(t) for t in targets)
    # The sync hover is a stream of zero set-points holding heading.
    hovers = [t for t in targets if (t.vx, t.vy, t.vz, t.yaw_rate) == (0, 0, 0, 0) and t.type_mask == 1479]
    assert len(hovers) >= 3
    assert sum(1 for t in targets if t.vx == pytest.approx(0.3)) == 4  # one per loop before the 2nd pad in a row


def test_pad_seen_rules(bus_config):
    v = Vehicle(cfg_for(bus_config), url="udpout:127.0.0.1:9")
    m = Mission(v, cfg_for(bus_config, pad_confirm=2, pad_min_score=0.5, pad_max_distance_m=3.0))
    assert not m.pad_seen(None)
    assert not m.pad_seen(pad(name="sofa"))
    assert not m.pad_seen(pad(score=0.2))
    assert not m.pad_seen(pad(dist=4.0))  # too far
    assert not m.pad_seen(pad())  # 1 of 2
    assert m.pad_seen(pad())
    assert not m.pad_seen(nothing())  # the count restarts
    m2 = Mission(v, cfg_for(bus_config, land_on="never", pad_confirm=1))
    assert not m2.pad_seen(pad())
    m3 = Mission(v, cfg_for(bus_config, pad_class="H", pad_confirm=1))
    assert m3.pad_seen(pad(name="H")) and not m3.pad_seen(pad())


def test_denied_arm_fails_the_mission(bus_config, fake):
    fake.deny.add(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    cfg = cfg_for(bus_config)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        m.start()
        wait_phase(m, "failed")
        assert "arm()" in m.error and "DENIED" in m.error
        assert not m.exploring()
        assert not any(c.command == mavlink.MAV_CMD_NAV_TAKEOFF for c in fake.of_type("COMMAND_LONG"))
    finally:
        m.stop()
        v.close()


def test_land_request_during_sync_skips_explore(bus_config, fake):
    cfg = cfg_for(bus_config, sync_s=30.0)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        m.start()
        wait_phase(m, "sync")
        m.request_land("operator")
        wait_phase(m, "landed")
    finally:
        m.stop()
        v.close()
    assert "explore" not in [p for _, p in m.history]
    assert m.reason == "operator"


def test_max_flight_time_lands(bus_config, fake):
    cfg = cfg_for(bus_config, max_flight_s=0.3)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        m.start()
        wait_phase(m, "landed", timeout=8.0)
    finally:
        m.stop()
        v.close()
    assert "max flight time" in m.reason


def test_rc_override_mission_climbs_in_alt_hold(bus_config, fake):
    cfg = cfg_for(bus_config, mav={"control": "rc_override"}, climb_mps=0.8)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        m.start()
        wait_phase(m, "explore", timeout=8.0)
        assert fake.mode_name() == "ALT_HOLD" and v.state.alt_m >= 0.9
        m.request_land("test")
        wait_phase(m, "landed")
    finally:
        m.stop()
        v.close()
    cmds = [c.command for c in fake.of_type("COMMAND_LONG")]
    assert mavlink.MAV_CMD_NAV_TAKEOFF not in cmds  # no take-off command in ALT_HOLD
    rc = fake.of_type("RC_CHANNELS_OVERRIDE")
    assert any(r.chan3_raw == 1900 for r in rc)  # 0.8 m/s up * 500 PWM per m/s
    assert any(r.chan3_raw == 1500 for r in rc)  # the hover
    assert rc[-1].chan3_raw == 0  # released to the radio once landed


def test_takeoff_timeout_fails_and_lands(bus_config, fake):
    fake.climb_mps = 0.0  # never climbs
    cfg = cfg_for(bus_config, takeoff_timeout_s=0.4)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        m.start()
        wait_phase(m, "failed")
        assert "take-off" in m.error
        deadline = time.monotonic() + 2
        while fake.mode_name() != "LAND" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert fake.mode_name() == "LAND"  # a failure in the air lands
    finally:
        m.stop()
        v.close()


def test_takeoff_by_climb_in_guided(bus_config, fake):
    cfg = cfg_for(bus_config, takeoff="climb", climb_mps=0.8)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    try:
        m.start()
        wait_phase(m, "sync", timeout=5.0)
        m.request_land("test")
        wait_phase(m, "landed")
    finally:
        m.stop()
        v.close()
    assert mavlink.MAV_CMD_NAV_TAKEOFF not in [c.command for c in fake.of_type("COMMAND_LONG")]
    ups = [t for t in fake.of_type("SET_POSITION_TARGET_LOCAL_NED") if t.vz == pytest.approx(-0.8)]
    assert ups  # climbing is negative z


def test_bad_mission_settings_are_refused_on_the_ground(bus_config):
    v = Vehicle(cfg_for(bus_config), url="udpout:127.0.0.1:9")
    with pytest.raises(ValueError, match="mission.takeoff"):
        Mission(v, cfg_for(bus_config, takeoff="jump"))
    with pytest.raises(ValueError, match="mission.land_on"):
        Mission(v, cfg_for(bus_config, land_on="sometimes"))
    with pytest.raises(ValueError, match="mission.takeoff_m"):
        Mission(v, cfg_for(bus_config, takeoff_m=0.0))


def test_the_drone_stays_on_the_ground_until_perception_is_up(bus_config, fake):
    """Preflight: the mission arms only once its ready check has nothing missing,
    saying meanwhile what it waits for."""
    cfg = cfg_for(bus_config, preflight_timeout_s=5.0)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    answers = iter(["the depth map, the detections"] * 3 + ["the detections"] * 3)
    said = []

    def check():
        said.append(m.info()["reason"])
        return next(answers, None)

    m.ready_check = check
    try:
        m.start()
        wait_phase(m, "sync")
    finally:
        m.stop()
        v.close()
    phases = [p for _, p in m.history]
    assert phases[:4] == ["connecting", "preflight", "arming", "takeoff"]
    assert said[1] == "waiting for the depth map, the detections before arming"  # [0]: asked before it waits
    assert "waiting for the detections before arming" in said
    assert m.info()["reason"] == ""  # not left over from the wait


def test_perception_never_up_fails_on_the_ground_naming_what_is_missing(bus_config, fake):
    cfg = cfg_for(bus_config, preflight_timeout_s=0.5)
    v = Vehicle(cfg, url=fake.link.url)
    v.connect(timeout_s=3.0)
    m = Mission(v, cfg)
    m.ready_check = lambda: "the depth map"
    try:
        m.start()
        wait_phase(m, "failed")
    finally:
        m.stop()
        v.close()
    assert "the depth map not up within mission.preflight_timeout_s (0.5 s)" in m.error
    assert "arming" not in [p for _, p in m.history]
    assert not fake.of_type("COMMAND_LONG") and not v.state.armed  # never armed, nothing sent
