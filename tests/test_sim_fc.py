"""The simulated ArduCopter over real UDP, driven by pymavlink as a ground station."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("pybullet")
from pymavlink import mavutil  # noqa: E402

from dronesem.conventions import COPTER_MODES as MODES  # noqa: E402
from dronesem.sim.node import Simulation  # noqa: E402

M = mavutil.mavlink
VEL_YAW = 0b0000_1001_1100_0111  # position and acceleration ignored, yaw rate ignored: velocity + yaw
VEL_ONLY = VEL_YAW | (1 << 10)  # ... and yaw ignored: hold heading
VEL_RATE = 0b0000_0101_1100_0111  # velocity + yaw rate


class Gcs:
    def __init__(self, sim: Simulation):
        self.sim = sim
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.udp.port}", source_system=255)
        self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.seen: list = []

    def pump(self, seconds: float) -> None:
        end = self.sim.t + seconds
        while self.sim.t < end:
            self.sim.tick()
            self._read()

    def _read(self) -> None:
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            self.seen.append(m)

    def wait(self, kind: str, seconds: float = 2.0, cond=lambda m: True):
        self.seen.clear()
        end = self.sim.t + seconds
        while self.sim.t < end:
            self.sim.tick()
            self._read()
            for m in self.seen:
                if m.get_type() == kind and cond(m):
                    return m
            self.seen = [m for m in self.seen if m.get_type() != kind]
        raise AssertionError(f"no {kind} within {seconds} simulated s")

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", cond=lambda m: m.command == cmd).result

    def set_mode(self, mode: int) -> int:
        self.conn.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        return self.wait("COMMAND_ACK", cond=lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE).result

    def velocity(self, vx, vy, vz, yaw=0.0, yaw_rate=0.0, mask=VEL_YAW, frame=M.MAV_FRAME_BODY_OFFSET_NED):
        self.conn.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0,
                                                         yaw, yaw_rate)


@pytest.fixture
def gcs(bus_config, tmp_path):
    bus_config["sim"]["serial_link"] = str(tmp_path / "serial")
    bus_config["sim"]["mavlink_udp"] = "127.0.0.1:0"
    sim = Simulation(bus_config, camera=False, receiver=False)
    g = Gcs(sim)
    yield g
    g.conn.close()
    sim.close()


def flying(gcs: Gcs) -> Gcs:
    assert gcs.set_mode(MODES["GUIDED"]) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    gcs.pump(6.0)
    assert gcs.sim.vehicle.altitude == pytest.approx(1.0, abs=0.05)
    return gcs


def test_heartbeat_mode_and_armed_flag(gcs):
    hb = gcs.wait("HEARTBEAT")
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == MODES["STABILIZE"] and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert gcs.set_mode(MODES["GUIDED"]) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    hb = gcs.wait("HEARTBEAT", cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == MODES["GUIDED"] and hb.system_status == M.MAV_STATE_ACTIVE


class MavproxyFence:
    """MAVProxy's fence module on SYS_STATUS (mavproxy_fence.py): it starts out
    assuming a healthy fence and says "fence breach" when the health bit is clear."""

    def __init__(self):
        self.present, self.enabled, self.healthy = False, False, True
        self.said: list[str] = []

    def sys_status(self, m) -> None:
        bits = M.MAV_SYS_STATUS_GEOFENCE
        present = (m.onboard_control_sensors_present & bits) == bits
        enabled = (m.onboard_control_sensors_enabled & bits) == bits
        healthy = (m.onboard_control_sensors_health & bits) == bits
        if self.present != present:
            self.said.append("fence present" if present else "fence removed")
        if self.enabled != enabled:
            self.said.append("fence enabled" if enabled else "fence disabled")
        if self.healthy and not healthy:
            self.said.append("fence breach")
        elif not self.healthy and healthy:
            self.said.append("fence OK")
        self.present, self.enabled, self.healthy = present, enabled, healthy


def test_sys_status_is_what_arducopter_sends_without_a_fence(gcs):
    mavproxy = MavproxyFence()
    st = gcs.wait("SYS_STATUS")
    present, enabled, health = (st.onboard_control_sensors_present, st.onboard_control_sensors_enabled,
                                st.onboard_control_sensors_health)
    fence = M.MAV_SYS_STATUS_GEOFENCE
    # No fence: not present, not enabled, healthy (ArduPilot: health = !fence->sys_status_failed()).
    assert not present & fence and not enabled & fence and health & fence
    mavproxy.sys_status(st)
    assert mavproxy.said == []  # nothing about the fence, no "fence breach" at connect
    # Nothing that is present and enabled reads as unhealthy (a ground station's "Bad ... health").
    assert present & enabled & ~health == 0
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_MAG,
                M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, M.MAV_SYS_STATUS_AHRS,
                M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL, M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION):
        assert present & enabled & health & bit, hex(bit)
    assert not present & M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE  # a copter has no airspeed sensor
    # STABILIZE, disarmed: position controllers and motor outputs present but not enabled ...
    xy, z = M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL, M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    motors = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert present & xy and present & z and present & motors and not enabled & (xy | z | motors)
    # ... GUIDED and armed: both position controllers and the motors are.
    assert gcs.set_mode(MODES["GUIDED"]) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    st = gcs.wait("SYS_STATUS", seconds=2.5, cond=lambda m: m.onboard_control_sensors_enabled & motors)
    assert st.onboard_control_sensors_enabled & (xy | z) == xy | z
    mavproxy.sys_status(st)
    assert mavproxy.said == []


def test_arming_checks_and_refusals(gcs):
    assert gcs.set_mode(MODES["LAND"]) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert any("not armable" in t for t in gcs.sim.fc.statustexts)
    assert gcs.set_mode(MODES["AUTO"]) == M.MAV_RESULT_FAILED  # no mission in this simulation
    assert gcs.set_mode(MODES["GUIDED"]) == M.MAV_RESULT_ACCEPTED
    # take-off before arming is refused, as ArduCopter does
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_FAILED
    assert gcs.command(31999) == M.MAV_RESULT_UNSUPPORTED
    # the same through COMMAND_INT
    gcs.conn.mav.command_int_send(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, MODES["ALT_HOLD"], 0, 0, 0, 0, 0)
    assert gcs.wait("COMMAND_ACK", cond=lambda m: m.command == M.MAV_CMD_DO_SET_MODE).result == 0
    assert gcs.sim.fc.mode == MODES["ALT_HOLD"]


def test_auto_disarm_on_the_ground(gcs):
    gcs.set_mode(MODES["GUIDED"])
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.pump(10.5)
    assert not gcs.sim.fc.armed


def test_takeoff_and_local_position(gcs):
    flying(gcs)
    lp = gcs.wait("LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-1.0, abs=0.05)  # NED: up is negative z
    gp = gcs.wait("GLOBAL_POSITION_INT")
    assert gp.relative_alt == pytest.approx(1000, abs=50)
    hud = gcs.wait("VFR_HUD")
    assert hud.alt == pytest.approx(1.0, abs=0.05) and hud.heading == 90  # the porch start faces east


def test_body_frame_velocity_signs(gcs):
    flying(gcs)
    v = gcs.sim.vehicle
    x0, y0 = v.state.pos[:2]
    # Facing east: forward (+x body) is +x world (east), NED: north stays.
    gcs.velocity(0.5, 0.0, 0.0, mask=VEL_ONLY)
    gcs.pump(2.0)
    lp = gcs.wait("LOCAL_POSITION_NED")
    assert lp.vy == pytest.approx(0.5, abs=0.05) and abs(lp.vx) < 0.05  # east velocity
    assert v.state.pos[0] - x0 > 0.6
    # Right (+y body) while facing east is south.
    gcs.velocity(0.0, 0.4, 0.0, mask=VEL_ONLY)
    gcs.pump(2.0)
    assert v.state.pos[1] < y0 - 0.4
    # Body z is down: negative vz climbs.
    z0 = v.altitude
    gcs.velocity(0.0, 0.0, -0.3, mask=VEL_ONLY)
    gcs.pump(1.5)
    assert v.altitude > z0 + 0.25
    # Relative yaw in BODY_OFFSET_NED: +pi/2 turns clockwise (east -> south).
    gcs.velocity(0.0, 0.0, 0.0, yaw=math.pi / 2, mask=VEL_YAW)
    gcs.pump(3.0)
    att = gcs.wait("ATTITUDE")
    assert att.yaw == pytest.approx(math.pi, abs=0.05) or att.yaw == pytest.approx(-math.pi, abs=0.05)
    assert v.state.yaw == pytest.approx(-math.pi / 2, abs=0.05)
    # Now forward is south.
    y1 = v.state.pos[1]
    gcs.velocity(0.5, 0.0, 0.0, mask=VEL_ONLY)
    gcs.pump(1.5)
    assert v.state.pos[1] < y1 - 0.4
    # Yaw rate, positive = clockwise.
    yaw1 = v.state.yaw
    gcs.velocity(0.0, 0.0, 0.0, yaw_rate=0.5, mask=VEL_RATE)
    gcs.pump(1.0)
    assert v.state.yaw < yaw1 - 0.3
    att = gcs.wait("ATTITUDE")
    assert att.yawspeed == pytest.approx(0.5, abs=0.1)


def test_type_mask_yaw_ignored_keeps_heading(gcs):
    flying(gcs)
    v = gcs.sim.vehicle
    yaw0 = v.state.yaw
    gcs.velocity(0.3, 0.0, 0.0, yaw=1.0, yaw_rate=1.0, mask=VEL_ONLY)  # yaw fields must be ignored
    gcs.pump(1.5)
    assert v.state.yaw == pytest.approx(yaw0, abs=0.01)


def test_local_ned_frame_is_world_fixed(gcs):
    flying(gcs)
    v = gcs.sim.vehicle
    y0 = v.state.pos[1]
    gcs.velocity(0.4, 0.0, 0.0, mask=VEL_ONLY, frame=M.MAV_FRAME_LOCAL_NED)  # north
    gcs.pump(1.5)
    assert v.state.pos[1] > y0 + 0.3


def test_guided_timeout_and_land(gcs):
    flying(gcs)
    v = gcs.sim.vehicle
    gcs.velocity(0.3, 0.0, 0.0, mask=VEL_ONLY)
    gcs.pump(4.0)
    assert v.hover_timeouts == 1 and abs(v.state.vel[0]) < 0.05
    assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    hb = gcs.wait("HEARTBEAT", cond=lambda m: m.custom_mode == MODES["LAND"])
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # still armed while it descends
    gcs.wait("HEARTBEAT", 6.0, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert v.phase == "ground" and not gcs.sim.fc.armed  # LAND disarms on touchdown
    ext = gcs.wait("EXTENDED_SYS_STATE")
    assert ext.landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_setpoints_ignored_outside_guided(gcs):
    flying(gcs)
    assert gcs.set_mode(MODES["ALT_HOLD"]) == M.MAV_RESULT_ACCEPTED
    x0 = gcs.sim.vehicle.state.pos[0]
    gcs.velocity(0.5, 0.0, 0.0, mask=VEL_ONLY)
    gcs.pump(1.0)
    assert gcs.sim.vehicle.state.pos[0] == pytest.approx(x0, abs=0.02)
    # RC override in ALT_HOLD: pitch stick low = forward
    gcs.conn.mav.rc_channels_override_send(1, 1, 1500, 1300, 1500, 1500, 0, 0, 0, 0)
    gcs.pump(1.5)
    assert gcs.sim.vehicle.state.pos[0] > x0 + 0.2


def test_request_data_stream_sets_rates(gcs):
    gcs.wait("HEARTBEAT")
    gcs.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 4, 1)
    gcs.pump(0.2)
    assert gcs.sim.fc.intervals["ATTITUDE"] == pytest.approx(0.25)
    gcs.seen.clear()
    gcs.pump(2.0)
    n = sum(1 for m in gcs.seen if m.get_type() == "ATTITUDE")
    assert 7 <= n <= 9
    gcs.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0)
    gcs.pump(0.2)
    gcs.seen.clear()
    gcs.pump(1.5)
    assert {m.get_type() for m in gcs.seen} <= {"HEARTBEAT", "STATUSTEXT", "COMMAND_ACK"}


def test_fly_to_the_pad_and_land_on_it(bus_config, tmp_path):
    """A floor plan of one's own: two rooms, the pad in the second; GUIDED there, LAND,
    and the report says it landed on the pad after visiting both rooms."""
    world = tmp_path / "world.yaml"
    world.write_text(
        "rooms:\n"
        "  - {id: 1, name: start, x: [0, 3], y: [0, 3]}\n"
        "  - {id: 2, name: pad room, x: [3, 6], y: [0, 3]}\n"
        "doors:\n  - {rooms: [1, 2], width: 1.2}\n"
        "start: {x: 1.5, y: 1.5, yaw: 0}\n"
        "landing_pad: {room: 2, x: 4.5, y: 1.5, size: 1.0}\n"
    )
    bus_config["sim"].update({"serial_link": str(tmp_path / "serial"), "mavlink_udp": "127.0.0.1:0",
                              "world": str(world)})
    sim = Simulation(bus_config, camera=False, receiver=False)
    g = Gcs(sim)
    try:
        flying(g)
        for _ in range(6):  # 3 m east at 0.5 m/s, a set-point every second
            g.velocity(0.5, 0.0, 0.0, mask=VEL_ONLY)
            g.pump(1.0)
        g.velocity(0.0, 0.0, 0.0, mask=VEL_ONLY)
        g.pump(1.5)
        assert g.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
        g.pump(4.0)
        r = sim.report()
    finally:
        g.conn.close()
        sim.close()
    assert r["rooms_visited"] == [1, 2]
    assert r["landed"] and r["landed_on_pad"] and r["collisions"] == 0
    assert r["final_position"][0] == pytest.approx(4.5, abs=0.3)
