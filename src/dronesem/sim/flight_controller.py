"""A simulated ArduCopter speaking MAVLink 2 or 1 (pymavlink's ardupilotmega dialect).

It covers what dronesem's vehicle layer uses, the way ArduCopter 4.x answers:

- HEARTBEAT (1 Hz) with ``custom_mode`` and the armed flag; ATTITUDE and
  LOCAL_POSITION_NED (10 Hz), GLOBAL_POSITION_INT and VFR_HUD (5 Hz),
  SYS_STATUS (1 Hz), EXTENDED_SYS_STATE (landed state, 2 Hz), STATUSTEXT.
- COMMAND_LONG / COMMAND_INT: ARM_DISARM (with arming checks), NAV_TAKEOFF,
  NAV_LAND, DO_SET_MODE, CONDITION_YAW, DO_CHANGE_SPEED, SET_MESSAGE_INTERVAL,
  REQUEST_MESSAGE; each answered by COMMAND_ACK. SET_MODE is answered by a
  COMMAND_ACK whose command is SET_MODE's message id (11), as ArduPilot does.
- SET_POSITION_TARGET_LOCAL_NED in GUIDED: velocity or position, type_mask
  honoured, frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED
  (body frames: velocity rotated by the heading at receipt, yaw relative);
  yaw or yaw rate or neither (hold heading). No new set-point for 3 s: stop.
- SET_ATTITUDE_TARGET in GUIDED_NOGPS (lean angles, thrust 0.5 = hold height).
- RC_CHANNELS_OVERRIDE in STABILIZE / ALT_HOLD / LOITER / POSHOLD.
- LAND mode descends at LAND_SPEED and disarms on touchdown; an armed copter
  left on the ground disarms after 10 s (DISARM_DELAY).

Any number of links (UDP, the simulated receiver) feed bytes in; replies go
back on the link a request came on, streams go to every link that has heard
from a ground station. Each link writes the MAVLink version it last received
(a ground station set to ``mavlink.version: 1`` gets MAVLink 1 packets, start
byte 0xFE, as an ArduCopter answers a MAVLink 1 ground station), its
``version`` until it has heard one.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..mavlink_wire import check_version, packet_version
from ..mavlink_wire import pack as pack_packet
from ..conventions import COPTER_MODES as MODES, MODE_NAMES, wrap_pi
from .vehicle import Airframe

log = logging.getLogger("dronesem.sim.fc")

M = mavlink
# Modes this simulation flies; the others are refused as a copter without a
# mission, GPS or the needed sensors would refuse them.
SUPPORTED_MODES = {0, 2, 4, 5, 9, 16, 17, 20}
ARMABLE_MODES = {0, 2, 4, 5, 16, 20}
TAKEOFF_MODES = {2, 4, 5, 16, 20}
RC_MODES = {0, 2, 5, 16}
DISARM_DELAY_S = 10.0
FORCE_MAGIC = 21196

# SET_POSITION_TARGET type_mask bits
IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11


class Link:
    """One MAVLink channel: its own parser and sequence numbers. It writes the
    MAVLink version of the last packet it received, ``version`` before any."""

    def __init__(self, name: str, send: Callable[[bytes], None], system: int = 1, component: int = 1,
                 version: int = 2):
        self.name = name
        self._send = send
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)  # parses 1 and 2
        self.mav.robust_parsing = True
        self.version = check_version(version, "the simulated flight controller's MAVLink version")
        self.active = False  # a ground station has been heard on it
        self.rx = 0
        self.tx = 0
        self.bad = 0

    def feed(self, data: bytes) -> list:
        out = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad += 1
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad += 1
                continue
            self.rx += 1
            self.active = True
            self.version = packet_version(m) or self.version
            out.append(m)
        return out

    def send(self, msg) -> None:
        buf = pack_packet(msg, self.mav, self.version)  # moves the sequence number on
        if buf is None:  # no MAVLink 1 form: ArduPilot does not send it on a MAVLink 1 link either
            return
        try:
            self._send(buf)
            self.tx += 1
        except OSError as e:  # a peer that went away must not stop the simulation
            log.debug("link %s: send failed: %s", self.name, e)


class UdpLink(Link):
    """The FC's UDP port (like SITL's): answers whoever last sent to it."""

    def __init__(self, host: str, port: int, version: int = 2):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as e:
            self.sock.close()
            raise OSError(f"sim.mavlink_udp {host}:{port}: {e.strerror}; another simulator (or SITL) may be "
                          "using it: stop it or set sim.mavlink_udp to a free port") from None
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        super().__init__("udp", self._sendto, version=version)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _sendto(self, data: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(data, self.peer)

    def poll(self) -> list:
        msgs = []
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.peer = addr
            msgs += self.feed(data)
        return msgs

    def close(self) -> None:
        self.sock.close()


def parse_hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"sim.mavlink_udp must be host:port (e.g. 127.0.0.1:14551), got {s!r}")
    return host, int(port)


class FlightController:
    """ArduCopter's MAVLink behaviour on top of a simulated ``Airframe``."""

    def __init__(self, vehicle: Airframe, home_xy: tuple[float, float] = (0.0, 0.0), system: int = 1):
        self.v = vehicle
        self.home = home_xy
        self.system = system
        self.links: list[Link] = []
        self.mode = MODES["STABILIZE"]
        self.armed = False
        self.time = 0.0
        self.boot_time = 0.0
        self.armed_on_ground_since: float | None = None
        self.statustexts: list[str] = []
        self.received: list[tuple[float, str, str]] = []  # (t, link, msg type): every command that arrived
        self.command_log: list[dict] = []  # set-points and commands as applied
        self.intervals = {  # message -> period s
            "HEARTBEAT": 1.0, "ATTITUDE": 0.1, "LOCAL_POSITION_NED": 0.1, "GLOBAL_POSITION_INT": 0.2,
            "VFR_HUD": 0.2, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 0.5,
        }
        self._next: dict[str, float] = {k: 0.0 for k in self.intervals}
        self._rc: dict[int, int] = {}
        self._rc_t: float | None = None
        self._nogps_warned = False
        self.gcs_heartbeat_t: float | None = None

    # --- links -------------------------------------------------------------------------------
    def add_link(self, link: Link) -> Link:
        self.links.append(link)
        return link

    def feed(self, link: Link, data: bytes) -> None:
        for m in link.feed(data):
            self.handle(m, link)

    # --- sending ---------------------------------------------------------------------------------
    def _broadcast(self, build) -> None:
        for link in self.links:
            if link.active:
                link.send(build(link.mav))

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO, link: Link | None = None) -> None:
        self.statustexts.append(text)
        log.info("FC: %s", text)

        def build(mav):
            return mav.statustext_encode(severity, text.encode()[:50])
        if link is not None:
            link.send(build(link.mav))
        else:
            self._broadcast(build)

    def ack(self, link: Link, command: int, result: int) -> None:
        link.send(link.mav.command_ack_encode(command, result))

    def _ms(self) -> int:
        return int((self.time - self.boot_time) * 1000) & 0xFFFFFFFF

    def _heading_ned(self) -> float:
        return wrap_pi(math.pi / 2 - self.v.state.yaw)

    def build(self, mav, name: str):
        st, v = self.v.state, self.v
        if name == "HEARTBEAT":
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.mode in (4, 20):
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
            return mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status)
        if name == "ATTITUDE":
            return mav.attitude_encode(self._ms(), st.roll, st.pitch, self._heading_ned(), 0.0, 0.0, -st.yaw_rate)
        north, east = st.pos[1] - self.home[1], st.pos[0] - self.home[0]
        if name == "LOCAL_POSITION_NED":
            return mav.local_position_ned_encode(self._ms(), north, east, -v.altitude, st.vel[1], st.vel[0], -st.vel[2])
        if name == "GLOBAL_POSITION_INT":
            lat = int(north / 111_320.0 * 1e7)
            lon = int(east / 111_320.0 * 1e7)
            hdg = int(math.degrees(self._heading_ned()) % 360 * 100)
            return mav.global_position_int_encode(
                self._ms(), lat, lon, int(v.altitude * 1000), int(v.altitude * 1000),
                int(st.vel[1] * 100), int(st.vel[0] * 100), int(-st.vel[2] * 100), hdg,
            )
        if name == "VFR_HUD":
            gs = math.hypot(st.vel[0], st.vel[1])
            throttle = 50 if v.airborne else 0
            return mav.vfr_hud_encode(gs, gs, int(math.degrees(self._heading_ned()) % 360), throttle, v.altitude, st.vel[2])
        if name == "SYS_STATUS":
            present, enabled, health = self.sensor_flags()
            return mav.sys_status_encode(present, enabled, health, 200, 12600, 500, 90, 0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            if v.phase == "ground":
                landed = M.MAV_LANDED_STATE_ON_GROUND
            elif v.phase == "takeoff":
                landed = M.MAV_LANDED_STATE_TAKEOFF
            elif v.phase == "landing":
                landed = M.MAV_LANDED_STATE_LANDING
            else:
                landed = M.MAV_LANDED_STATE_IN_AIR
            return mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed)
        raise KeyError(name)

    def sensor_flags(self) -> tuple[int, int, int]:
        """SYS_STATUS's present / enabled / health bitmasks as ArduCopter 4.x fills them
        (GCS_Common.cpp, GCS_Copter::update_vehicle_sensor_status_flags) for this
        copter: IMU, compass, baro, GPS, AHRS, battery, motors (enabled when armed),
        the attitude controllers, the position controllers enabled by the mode, and
        no fence. With no fence ArduPilot sets only the fence's *health* bit
        (``!fence->sys_status_failed()``); a clear health bit is what a ground station
        reads as a breach (MAVProxy says "fence breach" at connect)."""
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS
                   | M.MAV_SYS_STATUS_SENSOR_BATTERY)
        attitude = (M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION)
        z, xy = M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL, M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        motors = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        present = sensors | attitude | z | xy | motors
        enabled = sensors | attitude | (motors if self.armed else 0)
        if self.mode in (MODES["GUIDED"], MODES["LOITER"], MODES["LAND"], MODES["POSHOLD"], MODES["BRAKE"]):
            enabled |= z | xy
        elif self.mode in (MODES["ALT_HOLD"], MODES["GUIDED_NOGPS"]):
            enabled |= z
        health = present | M.MAV_SYS_STATUS_GEOFENCE  # no fence: not present, not enabled, not failed
        return present, enabled, health

    # --- the loop -----------------------------------------------------------------------------
    def update(self, t: float) -> None:
        """Called at the physics rate: modes, timeouts, streams."""
        self.time = t
        v = self.v
        # RC override: sticks return to centre after 3 s without an update (RC_OVERRIDE_TIME).
        if self._rc_t is not None and t - self._rc_t > 3.0:
            self._rc = {}
            self._rc_t = None
            if self.mode in RC_MODES and v.phase == "flying":
                v.hold()
        if self.armed:
            if v.phase == "ground" and v.state.on_ground:
                if self.mode == MODES["LAND"] and v.landed_events:
                    self._disarm("landed")
                elif self.armed_on_ground_since is None:
                    self.armed_on_ground_since = t
                elif t - self.armed_on_ground_since > DISARM_DELAY_S:
                    self._disarm("auto disarm (on the ground 10 s)")
            else:
                self.armed_on_ground_since = None
        for name, period in self.intervals.items():
            if period > 0 and t >= self._next[name]:
                self._next[name] = t + period
                self._broadcast(lambda mav, n=name: self.build(mav, n))

    # --- arming and modes ----------------------------------------------------------------------
    def _arm(self, link: Link | None) -> tuple[bool, str]:
        if self.armed:
            return True, ""
        if self.mode not in ARMABLE_MODES:
            return False, f"Arm: Mode not armable ({MODE_NAMES.get(self.mode, self.mode)})"
        if not self.v.state.on_ground:
            return False, "Arm: not on the ground"
        self.armed = True
        self.armed_on_ground_since = self.time
        self.v.start_motors()
        self.v.landed_events = 0
        self.statustext("Arming motors", link=None)
        return True, ""

    def _disarm(self, why: str) -> None:
        if not self.armed:
            return
        self.armed = False
        self.armed_on_ground_since = None
        self.v.stop_motors()
        self.statustext(f"Disarming motors ({why})")

    def set_mode(self, mode: int) -> bool:
        if mode not in SUPPORTED_MODES:
            return False
        if mode == self.mode:
            return True
        v = self.v
        self.mode = mode
        if mode == MODES["LAND"]:
            v.land()
        elif v.phase in ("flying", "landing"):
            if v.phase == "landing":
                v.phase = "flying"
            v.hold()
        self.statustext(f"Mode {MODE_NAMES[mode]}")
        return True

    # --- incoming --------------------------------------------------------------------------------
    def handle(self, m, link: Link) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            self.gcs_heartbeat_t = self.time
            return
        target = getattr(m, "target_system", None)
        if target not in (None, 0, self.system):
            return
        self.received.append((self.time, link.name, kind))
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(m, link)
        elif kind == "SET_MODE":
            ok = self.set_mode(int(m.custom_mode))
            self.ack(link, M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(m, link)
        elif kind == "SET_ATTITUDE_TARGET":
            self._attitude_target(m, link)
        elif kind == "RC_CHANNELS_OVERRIDE":
            self._rc_override(m)
        elif kind == "REQUEST_DATA_STREAM":
            self._data_stream(int(m.req_stream_id), int(m.req_message_rate), int(m.start_stop))
        elif kind == "PARAM_REQUEST_LIST":
            link.send(link.mav.param_value_encode(b"SYSID_THISMAV", float(self.system), M.MAV_PARAM_TYPE_REAL32, 1, 0))

    STREAMS = {  # ArduPilot's SRn_ groups, for REQUEST_DATA_STREAM
        M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE"),
        M.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
        M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
        M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    }

    def _data_stream(self, stream: int, rate_hz: int, start: int) -> None:
        if stream == M.MAV_DATA_STREAM_ALL:
            names = [n for group in self.STREAMS.values() for n in group]
        else:
            names = list(self.STREAMS.get(stream, ()))
        for n in names:
            self.intervals[n] = 1.0 / rate_hz if start and rate_hz > 0 else 0.0

    def _command(self, m, link: Link) -> None:
        cmd = int(m.command)
        p = [m.param1, m.param2, m.param3, m.param4]
        p7 = m.param7 if m.get_type() == "COMMAND_LONG" else m.z
        v = self.v
        result = M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                ok, why = self._arm(link)
                if not ok:
                    self.statustext(why, M.MAV_SEVERITY_CRITICAL, link)
                    result = M.MAV_RESULT_FAILED
            else:
                if v.airborne and int(p[1]) != FORCE_MAGIC:
                    self.statustext("Disarm: vehicle is flying (force with 21196)", M.MAV_SEVERITY_CRITICAL, link)
                    result = M.MAV_RESULT_FAILED
                else:
                    self._disarm("command")
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                self.statustext("Takeoff: not armed", M.MAV_SEVERITY_WARNING, link)
                result = M.MAV_RESULT_FAILED
            elif self.mode not in TAKEOFF_MODES:
                result = M.MAV_RESULT_FAILED
            elif v.airborne:
                result = M.MAV_RESULT_FAILED  # ArduCopter: already flying
            else:
                v.takeoff(float(p7) if p7 and p7 > 0 else 1.0)
                self.statustext(f"Takeoff to {v.takeoff_alt:.2f} m")
        elif cmd == M.MAV_CMD_NAV_LAND:
            self.set_mode(MODES["LAND"])
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result = M.MAV_RESULT_ACCEPTED if self.set_mode(int(p[1])) else M.MAV_RESULT_FAILED
        elif cmd == M.MAV_CMD_CONDITION_YAW:
            if self.mode != MODES["GUIDED"] or not v.airborne:
                result = M.MAV_RESULT_FAILED
            else:
                angle = math.radians(p[0])
                direction = -1.0 if p[2] < 0 else 1.0  # -1 counter-clockwise, 1 clockwise
                if p[3] >= 0.5:  # relative
                    heading_ned = self._heading_ned() + direction * angle
                else:
                    heading_ned = angle
                v.set_yaw(heading=math.pi / 2 - heading_ned)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                v.params.speed_max = float(p[1])
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = self._msg_name(int(p[0]))
            if name is None:
                result = M.MAV_RESULT_UNSUPPORTED
            else:
                self.intervals[name] = 0.0 if p[1] < 0 else (p[1] / 1e6 if p[1] > 0 else self.intervals[name])
                self._next.setdefault(name, 0.0)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            name = self._msg_name(int(p[0]))
            if name is None:
                result = M.MAV_RESULT_UNSUPPORTED
            else:
                link.send(self.build(link.mav, name))
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self.command_log.append({"t": round(self.time, 3), "wall": round(time.time(), 3), "command": cmd, "params": [round(x, 4) for x in p] + [p7],
                                 "result": int(result), "link": link.name})
        self.ack(link, cmd, result)

    def _msg_name(self, msg_id: int) -> str | None:
        for name in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD",
                     "SYS_STATUS", "EXTENDED_SYS_STATE"):
            if getattr(M, f"MAVLINK_MSG_ID_{name}") == msg_id:
                return name
        return None

    def _position_target(self, m, link: Link) -> None:
        v = self.v
        if self.mode != MODES["GUIDED"]:
            if self.mode == MODES["GUIDED_NOGPS"] and not self._nogps_warned:
                self._nogps_warned = True
                self.statustext("GUIDED_NOGPS takes attitude targets only", M.MAV_SEVERITY_WARNING, link)
            return
        if not self.armed or v.phase == "ground":
            return
        mask = int(m.type_mask)
        frame = int(m.coordinate_frame)
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                         M.MAV_FRAME_BODY_OFFSET_NED):
            self.statustext(f"bad frame {frame} for SET_POSITION_TARGET_LOCAL_NED", M.MAV_SEVERITY_WARNING, link)
            return
        pos_ok = (mask & IGNORE_POS) != IGNORE_POS
        vel_ok = (mask & IGNORE_VEL) != IGNORE_VEL
        st = v.state
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        if pos_ok:
            n, e, d = m.x, m.y, m.z
            if body:  # forward, right, down relative to the copter
                dx, dy = n * c + e * s, n * s - e * c
                target = (st.pos[0] + dx, st.pos[1] + dy, v.altitude - d)
            elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
                target = (st.pos[0] + e, st.pos[1] + n, v.altitude - d)
            else:
                target = (self.home[0] + e, self.home[1] + n, -d)
            v.set_position_world(target, self.time)
        elif vel_ok:
            if body:
                v.set_velocity_body(m.vx, m.vy, -m.vz, self.time)
            else:
                v.set_velocity_world(m.vy, m.vx, -m.vz, self.time)
        yaw_ok = not mask & IGNORE_YAW
        rate_ok = not mask & IGNORE_YAW_RATE
        if yaw_ok:
            heading_ned = self._heading_ned() + m.yaw if body else m.yaw
            v.set_yaw(heading=math.pi / 2 - heading_ned)
        elif rate_ok:
            v.set_yaw(rate_ccw=-m.yaw_rate)
        elif pos_ok or vel_ok:
            v.set_yaw(None, None)
        self.command_log.append({
            "t": round(self.time, 3), "wall": round(time.time(), 3), "msg": "SET_POSITION_TARGET_LOCAL_NED",
            "frame": frame, "type_mask": mask,
            "vel": [round(m.vx, 3), round(m.vy, 3), round(m.vz, 3)], "yaw": round(m.yaw, 4),
            "yaw_rate": round(m.yaw_rate, 4), "link": link.name,
        })

    def _attitude_target(self, m, link: Link) -> None:
        v = self.v
        if self.mode != MODES["GUIDED_NOGPS"] or not self.armed or v.phase == "ground":
            return
        w, x, y, z = m.q
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        g = 9.80665
        climb = (float(m.thrust) - 0.5) * 2 * v.params.climb_max
        if abs(m.thrust - 0.5) < 0.05:
            climb = 0.0
        v.set_accel_body(-g * math.tan(pitch), g * math.tan(roll), climb, self.time)
        if not int(m.type_mask) & 0b100:  # yaw rate not ignored
            v.set_yaw(rate_ccw=-float(m.body_yaw_rate))

    def _rc_override(self, m) -> None:
        v = self.v
        for ch in range(1, 5):
            val = int(getattr(m, f"chan{ch}_raw"))
            if val in (0, 65535):
                self._rc.pop(ch, None)
            else:
                self._rc[ch] = val
        self._rc_t = self.time
        if self.mode not in RC_MODES or not self.armed:
            return

        def stick(ch: int) -> float:
            x = (self._rc.get(ch, 1500) - 1500) / 500.0
            return 0.0 if abs(x) < 0.06 else max(-1.0, min(1.0, x))
        throttle = stick(3)
        if v.phase == "ground":
            if throttle > 0.2:
                v.takeoff(v.altitude + 10.0)  # climbs while the stick is up
                v.phase = "flying"
            else:
                return
        vmax = v.params.speed_max
        # pitch stick low = nose down = forward; roll high = right; yaw high = clockwise
        v.set_velocity_body(-stick(2) * vmax, stick(1) * vmax, throttle * v.params.climb_max, self.time)
        v.set_yaw(rate_ccw=-stick(4) * v.params.yaw_rate_max)
        self.command_log.append({"t": round(self.time, 3), "msg": "RC_CHANNELS_OVERRIDE",
                                 "rc": [self._rc.get(c, 0) for c in range(1, 5)]})
