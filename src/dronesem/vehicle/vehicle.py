"""The MAVLink vehicle layer: one object owns the link to the ArduPilot flight controller.

Frames and signs (the whole project uses these):

- The decision makers (LLM, rule policy, reflex) speak the body frame of
  docs/architecture.md §3: ``vx`` forward, ``vy`` right, ``vz`` UP, in m/s, and ``yaw``
  a heading change in rad, positive to the right (clockwise seen from above).
- MAVLink's body frame is FRD/NED: x forward, y right, z DOWN, and yaw is
  positive clockwise seen from above. So ``vx``, ``vy`` and ``yaw`` pass
  through unchanged and only z flips: ``vz_mavlink = -vz_up``.
- Velocity goes out as SET_POSITION_TARGET_LOCAL_NED in
  MAV_FRAME_BODY_OFFSET_NED (9). ArduCopter (GCS_MAVLink_Copter.cpp,
  handle_message_set_position_target_local_ned) rotates a velocity in either
  body frame (8 BODY_NED or 9 BODY_OFFSET_NED) by the current heading and
  treats a yaw in those frames as RELATIVE to the current heading, which is
  exactly the LLM's "heading change". A velocity target lapses after
  GUID_TIMEOUT (3 s) without a new one, ArduPilot's own link-loss guard.
- type_mask (bit set = ignore): position (1|2|4) and acceleration
  (64|128|256) are always ignored; ``yaw_mode: relative`` uses the yaw field
  and ignores yaw_rate (2048): mask 0x9C7 = 2503; ``yaw_mode: rate`` sends
  ``yaw / yaw_rate_period_s`` as yaw_rate and ignores yaw (1024): mask
  0x5C7 = 1479. A hover is zero velocity with a zero yaw rate (hold heading).
- ``control: guided_nogps`` sends SET_ATTITUDE_TARGET instead (GUIDED_NOGPS
  accepts attitude only): tilt proportional to the wanted velocity, thrust as
  a climb rate around 0.5 (ArduCopter's default reading of thrust).
- ``control: rc_override`` (old boards such as the paper's APM 2.8 in
  ALT_HOLD) sends RC_CHANNELS_OVERRIDE: roll = 1500 + gain*vy, pitch =
  1500 - gain*vx (stick forward is low PWM on ArduCopter's pitch channel),
  throttle = 1500 + gain*vz_up (mid stick holds altitude in ALT_HOLD),
  yaw = 1500 + gain*yaw.

- ``mavlink.version``: 2 (default) or 1 for a MAVLink-1-only autopilot (an APM
  2.8 on ArduCopter 3.2): everything sent is then a MAVLink 1 packet (start
  byte 0xFE, no MAVLink 2 extension fields; ``dronesem.mavlink_wire``); both
  versions are read either way.

Commands wait for COMMAND_ACK, re-send after ``mavlink.ack_timeout_s``
(``mavlink.retries`` times, with the confirmation field counting the re-sends
as the MAVLink command protocol asks), keep waiting while the autopilot says
IN_PROGRESS, and raise VehicleCommandError naming the command and the result.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, get_args

from .. import clock
from .. import mavlink_wire
from ..settings import AltSource, Control, MavlinkSettings
from .transport import Transport, open_transport

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402  (after the env set-up)

log = logging.getLogger("dronesem.vehicle")

from ..conventions import COPTER_MODES, MODE_NAMES  # noqa: E402  (ArduCopter/mode.h, Mode::Number)

# MAV_RESULT names, for errors people can read.
RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
    4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED",
}

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (POSITION_TARGET_TYPEMASK).
_IGNORE_POS = 1 | 2 | 4
_IGNORE_ACC = 64 | 128 | 256
_IGNORE_YAW = 1024
_IGNORE_YAW_RATE = 2048
TYPE_MASK_VEL_YAW = _IGNORE_POS | _IGNORE_ACC | _IGNORE_YAW_RATE  # 2503
TYPE_MASK_VEL_YAW_RATE = _IGNORE_POS | _IGNORE_ACC | _IGNORE_YAW  # 1479

FRAMES = {
    "body_offset_ned": mavlink.MAV_FRAME_BODY_OFFSET_NED,  # 9
    "body_ned": mavlink.MAV_FRAME_BODY_NED,  # 8
}
CONTROLS: tuple[str, ...] = get_args(Control)  # mavlink.control (settings.MavlinkSettings)
# Altitude above the take-off point, best first: the EKF's local position, the
# relative altitude of GLOBAL_POSITION_INT, a downward rangefinder, VFR_HUD.
ALT_SOURCES: tuple[str, ...] = tuple(a for a in get_args(AltSource) if a != "auto")
CONTROL_MODE = {"guided": "GUIDED", "guided_nogps": "GUIDED_NOGPS", "rc_override": "ALT_HOLD"}

GCS_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190


class VehicleCommandError(RuntimeError):
    """A vehicle command failed: ``command`` (its name), ``result`` (MAV_RESULT
    number, or None on a timeout) and ``result_name``."""

    def __init__(self, command: str, result: int | None, detail: str = ""):
        self.command = command
        self.result = result
        self.result_name = "TIMEOUT" if result is None else RESULT_NAMES.get(result, str(result))
        msg = f"{command} failed: {self.result_name}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)


class VehicleLinkError(RuntimeError):
    """No heartbeat from the flight controller (wrong URL, wiring, baud rate, or it is off)."""


@dataclass(frozen=True)
class Ack:
    command: int
    result: int
    t: float  # clock.monotonic() of arrival

    @property
    def result_name(self) -> str:
        return RESULT_NAMES.get(self.result, str(self.result))


@dataclass(frozen=True)
class VehicleState:
    connected: bool = False
    armed: bool = False
    mode: str = ""
    roll: float = 0.0  # rad, right wing down positive
    pitch: float = 0.0  # rad, nose up positive
    yaw: float = 0.0  # rad, heading, clockwise from north
    alt_m: float = 0.0  # above home / take-off point, up positive
    heartbeat_age_s: float | None = None
    last_ack: Ack | None = None
    custom_mode: int = -1
    system_status: int = 0
    alt_source: str = ""
    target_system: int = 0
    target_component: int = 0
    statustext: tuple[str, ...] = ()
    rx_messages: int = 0
    tx_messages: int = 0
    rx_errors: int = 0
    control: str = "guided"
    url: str = ""


def _finite(name: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{name} must be finite, got {v!r}; the vehicle never flies a NaN or infinite set-point")
    return f


def _clamp(v: float, lim: float) -> float:
    return max(-lim, min(lim, v))


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


class Vehicle:
    """The one owner of the MAVLink link. See the module text for frames and signs.

    ``connect()`` opens the link and starts the I/O thread (reads MAVLink, keeps
    ``state``, sends the GCS HEARTBEAT at ``mavlink.heartbeat_hz``). Every
    public method is thread-safe.
    """

    def __init__(self, config: dict, ctx=None, url: str | None = None,
                 transport_factory: Callable[[dict, str], Transport] | None = None):
        self.config = config
        # The typed mavlink section: a wrong value raises ConfigError naming the key.
        m = self.settings = MavlinkSettings.from_config(config)
        self.url = url if url is not None else m.url
        self.ctx = ctx
        self.control = m.control
        self.frame = FRAMES[m.frame]
        self.yaw_mode = m.yaw_mode
        self.ack_timeout_s = m.ack_timeout_s
        self.retries = m.retries
        # After IN_PROGRESS a long action (a take-off, a calibration) may take a
        # while; the final ACK is awaited this long after each progress update.
        self.progress_timeout_s = m.progress_timeout_s
        self.heartbeat_period_s = 1.0 / m.heartbeat_hz
        self.link_timeout_s = m.link_timeout_s
        self.mav_version = m.version
        self._transport_factory = transport_factory
        self.transport: Transport | None = None
        self.mav: mavlink.MAVLink | None = None

        self._send_lock = threading.Lock()  # one writer at a time on the link
        self._cmd_lock = threading.Lock()  # one command in flight at a time
        self._cond = threading.Condition()  # guards the state fields below
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._boot = clock.monotonic()
        self._changes = 0  # bumped with every notify of _cond

        self._hb_time: float | None = None
        self._target = (m.target_system, m.target_component)
        self._armed = False
        self._custom_mode = -1
        self._system_status = 0
        self._att = (0.0, 0.0, 0.0)
        self._alt: dict[str, float] = {}
        self._hud_ground: float | None = None
        self.alt_source = m.alt_source
        self._last_ack: Ack | None = None
        self._acks: deque[Ack] = deque(maxlen=32)
        self._statustext: deque[str] = deque(maxlen=8)
        self._command_log: deque[dict] = deque(maxlen=100)
        self._rx = 0
        self._tx = 0
        self._streams_asked: float | None = None  # monotonic time of the last REQUEST_DATA_STREAM
        self._att_time: float | None = None
        self._pos = (0.0, 0.0)  # LOCAL_POSITION_NED north, east (m)
        self._pos_time: float | None = None
        self.listeners: list[Callable[[Any], None]] = []  # called with each decoded message (I/O thread)

    # --- link ----------------------------------------------------------------------
    def connect(self, timeout_s: float = 10.0) -> None:
        """Open the link, start the I/O thread, and wait up to ``timeout_s`` for
        the autopilot's heartbeat (0: do not wait). On no heartbeat it raises
        VehicleLinkError and leaves the link open, so a late flight controller
        still connects; call ``close()`` to give up."""
        if self._thread is None:
            self.transport = open_transport(self.config, self.url, self.ctx, self._transport_factory)
            self.mav = mavlink.MAVLink(
                _Writer(self), srcSystem=self.settings.source_system,
                srcComponent=self.settings.source_component,
            )
            self.mav.robust_parsing = True
            self._stop.clear()
            self._thread = clock.start_thread(self._run, "vehicle-io")
            log.info("MAVLink link open: %s (control %s)", self.transport.describe, self.control)
        if timeout_s > 0 and not self.wait_heartbeat(timeout_s):
            raise VehicleLinkError(
                f"no HEARTBEAT from the flight controller on {self.url!r} within {timeout_s:.1f} s; "
                "check mavlink.url (and mavlink.baud for a serial device), the wiring, and that "
                "the autopilot's SERIALn_PROTOCOL is MAVLink (2; or 1 with mavlink.version: 1 for an old board)"
            )

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def __enter__(self) -> "Vehicle":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def wait_heartbeat(self, timeout_s: float) -> bool:
        """True as soon as the autopilot's heartbeat is fresh (younger than
        ``mavlink.link_timeout_s``); False after ``timeout_s`` without one."""
        deadline = clock.monotonic() + timeout_s
        with self._cond:
            while self._hb_time is None or clock.monotonic() - self._hb_time >= self.link_timeout_s:
                left = deadline - clock.monotonic()
                if left <= 0:
                    return False
                self._cond_wait(left)
        return True

    @property
    def state(self) -> VehicleState:
        now = clock.monotonic()
        with self._cond:
            age = None if self._hb_time is None else now - self._hb_time
            alt, src = self._altitude()
            return VehicleState(
                connected=age is not None and age < self.link_timeout_s,
                armed=self._armed,
                mode=MODE_NAMES.get(self._custom_mode, "" if self._custom_mode < 0 else str(self._custom_mode)),
                roll=self._att[0], pitch=self._att[1], yaw=self._att[2],
                alt_m=alt, alt_source=src,
                heartbeat_age_s=age,
                last_ack=self._last_ack,
                custom_mode=self._custom_mode,
                system_status=self._system_status,
                target_system=self._target[0], target_component=self._target[1],
                statustext=tuple(self._statustext),
                rx_messages=self._rx, tx_messages=self._tx,
                rx_errors=getattr(self.mav, "total_receive_errors", 0) if self.mav else 0,
                control=self.control, url=self.url,
            )

    def heading(self, max_age_s: float = 0.5) -> float | None:
        """The flight controller's heading (rad, clockwise from north; ATTITUDE's
        yaw), or None when no ATTITUDE came within ``max_age_s``."""
        with self._cond:
            if self._att_time is None or clock.monotonic() - self._att_time > max_age_s:
                return None
            return self._att[2]

    def position(self, max_age_s: float = 0.5) -> tuple[float, float] | None:
        """The flight controller's local position (north, east in m; LOCAL_POSITION_NED,
        what its EKF makes of optical flow or another position source), or None when
        none came within ``max_age_s`` (a board with no position estimate sends none)."""
        with self._cond:
            if self._pos_time is None or clock.monotonic() - self._pos_time > max_age_s:
                return None
            return self._pos

    def _altitude(self) -> tuple[float, str]:
        order = ALT_SOURCES if self.alt_source == "auto" else (self.alt_source,)
        for src in order:
            if src in self._alt:
                return self._alt[src], src
        return 0.0, ""

    def _notify(self) -> None:
        """Wake the waiters on ``_cond`` (called with it held)."""
        self._changes += 1
        self._cond.notify_all()

    def _cond_wait(self, timeout_s: float) -> None:
        """``_cond.wait`` on the process's clock (called with ``_cond`` held). In
        synchronous mode the wait ends at the first change the I/O thread
        makes, at a simulated instant, so a trial replays exactly."""
        if not clock.virtual():
            self._cond.wait(timeout_s)
            return
        seen = self._changes
        self._cond.release()
        try:
            clock.wait_until(lambda: self._changes != seen, timeout_s)
        finally:
            self._cond.acquire()

    # --- I/O thread ------------------------------------------------------------------------
    def _run(self) -> None:
        next_hb = clock.monotonic()
        assert self.transport is not None and self.mav is not None
        while not self._stop.is_set():
            now = clock.monotonic()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = max(next_hb + self.heartbeat_period_s, now)
            if self._hb_time is not None and self._streams_due(now):
                self._request_streams(now)
            try:
                data = self.transport.read(min(0.05, max(next_hb - clock.monotonic(), 0.001)))
            except Exception as e:  # a failing link must not kill the thread
                log.warning("MAVLink read failed: %s", e)
                clock.sleep(0.05)
                continue
            if data:
                try:
                    msgs = self.mav.parse_buffer(data) or []
                except mavlink.MAVError as e:
                    log.debug("MAVLink parse error: %s", e)
                    msgs = []
                for msg in msgs:
                    self._handle(msg.get_type(), msg.to_dict(), msg)
            for msg_type, fields in self.transport.take_decoded():
                self._handle(msg_type, fields, None)

    def _handle(self, t: str, f: dict, msg: Any) -> None:
        if t == "BAD_DATA":
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent()) if msg is not None else None
        with self._cond:
            self._rx += 1
            if t == "HEARTBEAT":
                # Only the autopilot's heartbeat counts: not another GCS, not a gimbal.
                if f.get("type") == mavlink.MAV_TYPE_GCS or f.get("autopilot") == mavlink.MAV_AUTOPILOT_INVALID:
                    return
                if src is not None and self._target[0] == 0:
                    self._target = (src[0], src[1])
                    log.info("flight controller: system %d component %d", *src)
                self._hb_time = clock.monotonic()
                self._armed = bool(int(f.get("base_mode", 0)) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self._custom_mode = int(f.get("custom_mode", -1))
                self._system_status = int(f.get("system_status", 0))
                self._notify()
            elif t == "ATTITUDE":
                self._att = (float(f["roll"]), float(f["pitch"]), float(f["yaw"]))
                self._att_time = clock.monotonic()
            elif t == "LOCAL_POSITION_NED":
                self._alt["local"] = -float(f["z"])  # NED z is down
                if "x" in f and "y" in f:
                    self._pos = (float(f["x"]), float(f["y"]))
                    self._pos_time = clock.monotonic()
            elif t == "GLOBAL_POSITION_INT":
                self._alt["relative"] = float(f["relative_alt"]) / 1000.0  # mm
            elif t == "VFR_HUD":
                # ArduCopter 4.x reports altitude above sea level here: it counts
                # from where the drone stood while disarmed.
                hud = float(f["alt"])
                if not self._armed or self._hud_ground is None:
                    self._hud_ground = hud
                self._alt["hud"] = hud - self._hud_ground
            elif t == "RANGEFINDER":
                self._alt["rangefinder"] = float(f["distance"])  # m
            elif t == "DISTANCE_SENSOR" and int(f.get("orientation", -1)) == mavlink.MAV_SENSOR_ROTATION_PITCH_270:
                self._alt["rangefinder"] = float(f["current_distance"]) / 100.0  # cm, facing down
            elif t == "COMMAND_ACK":
                ack = Ack(int(f["command"]), int(f["result"]), clock.monotonic())
                self._last_ack = ack
                self._acks.append(ack)
                self._notify()
            elif t == "STATUSTEXT":
                text = f.get("text", "")
                if isinstance(text, bytes):
                    text = text.decode("utf-8", "replace")
                self._statustext.append(str(text).rstrip("\x00"))
                log.info("autopilot: %s", text)
        for cb in list(self.listeners):
            try:
                cb(msg if msg is not None else (t, f))
            except Exception as e:  # a listener's bug must not stop the link
                log.warning("vehicle listener failed: %s", e)

    # --- sending ------------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        if self.mav is None:
            raise VehicleLinkError("the vehicle is not connected; call connect() first")
        with self._send_lock:
            if self.mav_version == 1:
                buf = mavlink_wire.pack(msg, self.mav, 1)
                if buf is None:
                    raise VehicleLinkError(f"{msg.get_type()} does not exist in MAVLink 1; set mavlink.version: 2")
                self._write(buf)
            else:
                self.mav.send(msg)
            self._tx += 1

    def _write(self, data: bytes) -> None:
        if self.transport is not None:
            self.transport.write(data)

    def _send_heartbeat(self) -> None:
        try:
            self._send(self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
        except Exception as e:
            log.debug("heartbeat send failed: %s", e)

    def _streams_due(self, now: float) -> bool:
        if self.settings.stream_hz <= 0:
            return False
        if self._streams_asked is None:
            return True
        # Ask again when attitude stopped coming (the autopilot rebooted, or a
        # request was lost on the radio), at most every 5 s.
        quiet = self._att_time is None or now - self._att_time > 5.0
        return quiet and now - self._streams_asked > 5.0

    def _request_streams(self, now: float) -> None:
        hz = self.settings.stream_hz
        self._streams_asked = now
        ts, tc = self._target
        # ArduPilot streams by its SRn_ parameters; asking keeps a fresh board
        # (SRn_ all zero on USB) talking. Old firmware (APM 2.8) knows only this.
        self._send(self.mav.request_data_stream_encode(ts, tc, mavlink.MAV_DATA_STREAM_ALL, hz, 1))

    def _ms(self) -> int:
        return int((clock.monotonic() - self._boot) * 1000) & 0xFFFFFFFF

    # --- commands -------------------------------------------------------------------------------
    def command(self, cmd: int, *params: float, name: str | None = None,
                timeout_s: float | None = None, retries: int | None = None) -> Ack:
        """COMMAND_LONG ``cmd`` with up to 7 params; waits for its COMMAND_ACK.

        Re-sent ``retries`` times when no ACK comes within ``timeout_s``;
        IN_PROGRESS extends the wait without a re-send. Raises
        VehicleCommandError unless the result is ACCEPTED."""
        name = name or f"command {cmd}"
        timeout_s = self.ack_timeout_s if timeout_s is None else timeout_s
        retries = self.retries if retries is None else retries
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for i, v in enumerate(p):
            if not math.isfinite(v):
                raise ValueError(f"{name}: param{i + 1} is {v}; command parameters must be finite")
        if self.mav is None:
            raise VehicleLinkError(f"{name}: the vehicle is not connected; call connect() first")
        with self._cmd_lock:
            for attempt in range(retries + 1):
                ts, tc = self._target
                sent = clock.monotonic()
                self._send(self.mav.command_long_encode(ts, tc, cmd, min(attempt, 255), *p))
                if attempt:
                    log.info("%s: no ACK, re-sent (%d/%d)", name, attempt, retries)
                ack = self._wait_ack(cmd, sent, timeout_s)
                if ack is None:
                    continue
                self._log_command(name, ack.result, attempt + 1)
                if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                    return ack
                raise VehicleCommandError(name, ack.result)
        self._log_command(name, None, retries + 1)
        raise VehicleCommandError(name, None, f"no COMMAND_ACK after {retries + 1} tries of {timeout_s:.2f} s")

    def _log_command(self, name: str, result: int | None, tries: int) -> None:
        entry = {"t": clock.time(), "command": name,
                 "result": "TIMEOUT" if result is None else RESULT_NAMES.get(result, str(result)),
                 "tries": tries}
        with self._cond:
            self._command_log.append(entry)
        (log.info if result == 0 else log.warning)("%s -> %s (%d tries)", name, entry["result"], tries)

    def info(self, commands: int = 10) -> dict:
        """A JSON-friendly summary for health / the API / the GUI (Node.info["vehicle"])."""
        st = self.state
        return {
            "url": st.url, "control": st.control, "connected": st.connected, "armed": st.armed,
            "mode": st.mode, "alt_m": round(st.alt_m, 3), "alt_source": st.alt_source,
            "attitude_rad": [round(st.roll, 4), round(st.pitch, 4), round(st.yaw, 4)],
            "heartbeat_age_s": None if st.heartbeat_age_s is None else round(st.heartbeat_age_s, 2),
            "system": [st.target_system, st.target_component],
            "rx": st.rx_messages, "tx": st.tx_messages, "rx_errors": st.rx_errors,
            "statustext": list(st.statustext[-3:]),
            "commands": self.command_log()[-commands:],
        }

    def command_log(self) -> list[dict]:
        """The latest commands with their results, oldest first (for the GUI / API)."""
        with self._cond:
            return list(self._command_log)

    def _wait_ack(self, cmd: int, since: float, timeout_s: float) -> Ack | None:
        deadline = since + timeout_s
        with self._cond:
            while True:
                for ack in self._acks:
                    if ack.command == cmd and ack.t >= since:
                        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            # The autopilot is working on it: wait on without re-sending.
                            since = ack.t + 1e-9
                            deadline = ack.t + self.progress_timeout_s
                            break
                        self._acks.remove(ack)
                        return ack
                left = deadline - clock.monotonic()
                if left <= 0:
                    return None
                self._cond_wait(left)

    def arm(self, force: bool | None = None) -> None:
        force = self.settings.force_arm if force is None else force
        # 21196 is ArduPilot's magic number that skips the pre-arm checks.
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0, name="arm()")

    def disarm(self, force: bool = False) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0, name="disarm()")

    def set_mode(self, name: str) -> None:
        """ArduCopter flight mode by name (GUIDED, GUIDED_NOGPS, LAND, ALT_HOLD, ...).

        MAV_CMD_DO_SET_MODE with the custom mode; a board that answers
        UNSUPPORTED or never ACKs it (old firmware) gets the SET_MODE message
        and the mode is confirmed from its heartbeat."""
        key = name.strip().upper()
        if key not in COPTER_MODES:
            raise ValueError(f"unknown ArduCopter mode {name!r}; known modes: {', '.join(COPTER_MODES)}")
        num = COPTER_MODES[key]
        label = f"set_mode({key})"
        try:
            self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num, name=label)
            return
        except VehicleCommandError as e:
            if e.result not in (None, mavlink.MAV_RESULT_UNSUPPORTED):
                raise
            log.info("%s: %s; falling back to the SET_MODE message", label, e.result_name)
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the
        # message id (11); old firmware answers nothing, so the heartbeat decides.
        sent = clock.monotonic()
        self._send(self.mav.set_mode_encode(self._target[0], mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num))
        deadline = sent + self.ack_timeout_s * (self.retries + 1)
        with self._cond:
            while self._custom_mode != num:
                for ack in self._acks:
                    if ack.command == mavlink.MAVLINK_MSG_ID_SET_MODE and ack.t >= sent:
                        self._acks.remove(ack)
                        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                            self._log_command(label, ack.result, 1)
                            raise VehicleCommandError(label, ack.result, "SET_MODE message")
                        break
                left = deadline - clock.monotonic()
                if left <= 0:
                    self._log_command(label, None, 1)
                    raise VehicleCommandError(label, None, f"heartbeat still reports mode {MODE_NAMES.get(self._custom_mode, self._custom_mode)}")
                self._cond_wait(min(left, 0.1))
        self._log_command(label, mavlink.MAV_RESULT_ACCEPTED, 1)

    def takeoff(self, alt_m: float) -> None:
        alt = _finite("takeoff altitude", alt_m)
        if not 0.1 <= alt <= 100.0:
            raise ValueError(f"takeoff altitude {alt} m is out of range; use 0.1 .. 100 m")
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt, name=f"takeoff({alt:g} m)")

    def land(self) -> None:
        self.set_mode("LAND")

    # --- motion -------------------------------------------------------------------------------------
    def send_velocity(self, vx: float, vy: float, vz_up: float, yaw: float) -> None:
        """Body-frame set-point: vx forward, vy right, vz_up UP (m/s); yaw a
        heading change (rad, positive right). Non-blocking; raises ValueError
        on a non-finite value and never sends one."""
        vx = _finite("vx", vx)
        vy = _finite("vy", vy)
        vz_up = _finite("vz", vz_up)
        yaw = _finite("yaw", yaw)
        if self.control == "rc_override":
            self._send(self.rc_override_msg(vx, vy, vz_up, yaw))
        elif self.control == "guided_nogps":
            self._send(self.attitude_target_msg(vx, vy, vz_up, yaw))
        else:
            self._send(self.velocity_msg(vx, vy, vz_up, yaw))

    def hover(self) -> None:
        """Zero velocity, hold heading."""
        if self.control == "guided":
            ts, tc = self._target
            self._send(self.mav.set_position_target_local_ned_encode(
                self._ms(), ts, tc, self.frame, TYPE_MASK_VEL_YAW_RATE,
                0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0))
        else:
            self.send_velocity(0.0, 0.0, 0.0, 0.0)

    def release_rc(self) -> None:
        """Hand channels 1-8 back to the radio (0 = release, in MAVLink 2)."""
        ts, tc = self._target
        self._send(self.mav.rc_channels_override_encode(ts, tc, *([0] * 8)))

    # Encoders, public so tests and benches can see exactly what goes out.
    def velocity_msg(self, vx: float, vy: float, vz_up: float, yaw: float):
        ts, tc = self._target
        vz_ned = -vz_up  # MAVLink z is down
        if self.yaw_mode == "relative":
            mask, yaw_f, rate_f = TYPE_MASK_VEL_YAW, _clamp(yaw, math.pi), 0.0
        else:
            mask, yaw_f, rate_f = TYPE_MASK_VEL_YAW_RATE, 0.0, yaw / self.settings.yaw_rate_period_s
        return self.mav.set_position_target_local_ned_encode(
            self._ms(), ts, tc, self.frame, mask,
            0, 0, 0, vx, vy, vz_ned, 0, 0, 0, yaw_f, rate_f)

    def attitude_target_msg(self, vx: float, vy: float, vz_up: float, yaw: float):
        ts, tc = self._target
        s = self.settings
        k = math.radians(s.nogps_tilt_deg_per_mps)
        lim = math.radians(s.nogps_max_tilt_deg)
        pitch = _clamp(-k * vx, lim)  # nose down flies forward
        roll = _clamp(k * vy, lim)  # right wing down flies right
        thrust = min(1.0, max(0.0, 0.5 + 0.5 * vz_up / s.nogps_climb_mps))
        with self._cond:
            heading = self._att[2]
        q = _euler_to_quat(roll, pitch, heading + _clamp(yaw, math.pi))
        # Body rates ignored (ArduCopter wants all three or none).
        return self.mav.set_attitude_target_encode(self._ms(), ts, tc, 0b00000111, q, 0, 0, 0, thrust)

    def rc_override_msg(self, vx: float, vy: float, vz_up: float, yaw: float):
        ts, tc = self._target
        s = self.settings
        gxy, gz, gyaw, lim = s.rc_gain_xy, s.rc_gain_z, s.rc_gain_yaw, s.rc_limit_pwm
        rc_map = s.rc_map  # roll, pitch, throttle, yaw

        def pwm(delta: float) -> int:
            return int(round(1500 + _clamp(delta, lim)))

        values = {
            rc_map[0]: pwm(gxy * vy),
            rc_map[1]: pwm(-gxy * vx),
            rc_map[2]: pwm(gz * vz_up),
            rc_map[3]: pwm(gyaw * yaw),
        }
        ch = [values.get(i, 65535) for i in range(1, 9)]  # UINT16_MAX: leave this channel alone
        return self.mav.rc_channels_override_encode(ts, tc, *ch)


class _Writer:
    """The file the pymavlink encoder writes to: the vehicle's transport."""

    def __init__(self, vehicle: Vehicle):
        self._v = vehicle

    def write(self, data: bytes) -> int:
        self._v._write(data)
        return len(data)


__all__ = [
    "Ack", "COPTER_MODES", "MODE_NAMES", "TYPE_MASK_VEL_YAW", "TYPE_MASK_VEL_YAW_RATE",
    "Vehicle", "VehicleCommandError", "VehicleLinkError", "VehicleState",
]
