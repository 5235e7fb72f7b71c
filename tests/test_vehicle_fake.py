"""A small fake ArduCopter for the vehicle and mission tests (no tests here).

It speaks real MAVLink 2 (pymavlink's ardupilotmega encoder and parser) over
a UDP socket, a pseudo-terminal's master side, or the real ZeroMQ topics of
the sensor bridge, and models just enough of ArduCopter: heartbeats with the
armed flag and custom mode, COMMAND_LONG with COMMAND_ACK (arm, DO_SET_MODE,
NAV_TAKEOFF), the SET_MODE message, a climb to the take-off height, body
velocity in GUIDED, throttle in ALT_HOLD, LAND that descends and disarms.
Behaviour switches: ``drop_first`` (command ids whose first COMMAND_LONG is
ignored, as if its ACK were lost), ``deny`` (answered DENIED), ``ignore``
(never answered), ``unsupported``, ``in_progress`` (IN_PROGRESS, then
ACCEPTED after ``in_progress_s``).
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from dronesem.conventions import COPTER_MODES as MODES
from dronesem.conventions import MODE_NAMES


class UdpLink:
    """The autopilot's side of ``udpout:127.0.0.1:PORT``: bound, answers the last sender."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.peer = None

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.sock], [], [], timeout)
        if not r:
            return b""
        data, self.peer = self.sock.recvfrom(65535)
        return data

    def write(self, data: bytes, msg_type: str = "") -> None:
        if self.peer is not None:
            self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self.sock.close()


class PtyLink:
    """The master side of a pseudo-terminal; the vehicle opens the slave path as a serial device."""

    def __init__(self):
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no line discipline: MAVLink is binary
        self.url = os.ttyname(self.slave)

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.master], [], [], timeout)
        if not r:
            return b""
        try:
            return os.read(self.master, 4096)
        except OSError:
            return b""

    def write(self, data: bytes, msg_type: str = "") -> None:
        os.write(self.master, data)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class ZmqLink:
    """The sensor bridge's side: reads ``mavlink_tx``, publishes ``telemetry`` (one message each)."""

    def __init__(self, config: dict):
        from dronesem.bus import Publisher, Subscriber

        self.url = "bridge"
        self.pub = Publisher("telemetry", config)
        self.sub = Subscriber("mavlink_tx", config)

    def read(self, timeout: float) -> bytes:
        msg = self.sub.recv(max(1, int(timeout * 1000)))
        return msg.data if msg is not None else b""

    def write(self, data: bytes, msg_type: str = "") -> None:
        from dronesem.messages import Telemetry

        self.pub.send(Telemetry(msg_type=msg_type, raw=data))

    def close(self) -> None:
        self.pub.close()
        self.sub.close()


class _Sink:
    def __init__(self):
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf += data


class FakeCopter:
    def __init__(self, link, rate_hz: float = 20.0, climb_mps: float = 4.0):
        self.link = link
        self.rate_hz = rate_hz
        self.climb_mps = climb_mps
        self._sink = _Sink()
        self.enc = mavlink.MAVLink(self._sink, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser.robust_parsing = True
        self.lock = threading.Lock()
        self.received: list[tuple[float, object]] = []  # (monotonic, message) of everything decoded
        self.armed = False
        self.mode = MODES["STABILIZE"]
        self.alt = 0.0
        self.target_alt: float | None = None
        self.vel_ned = (0.0, 0.0, 0.0)
        self.yaw = 0.0
        self.drop_first: set[int] = set()
        self.deny: set[int] = set()
        self.ignore: set[int] = set()
        self.unsupported: set[int] = set()
        self.in_progress: set[int] = set()
        self.in_progress_s = 0.3
        self.set_mode_result: int | None = None  # None: SET_MODE unanswered (old firmware)
        self._dropped: set[int] = set()
        self._pending: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    # --- helpers for tests -----------------------------------------------------------
    def start(self) -> "FakeCopter":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.link.close()

    def of_type(self, name: str) -> list:
        with self.lock:
            return [m for _, m in self.received if m.get_type() == name]

    def stamped(self, name: str) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == name]

    def wait_for(self, name: str, n: int = 1, timeout: float = 3.0, pred=None) -> list:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = [m for m in self.of_type(name) if pred is None or pred(m)]
            if len(got) >= n:
                return got
            time.sleep(0.01)
        raise AssertionError(f"fake autopilot got {len(got)} {name}, wanted {n}")

    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    # --- autopilot ----------------------------------------------------------------------
    def _send(self, msg) -> None:
        self.enc.send(msg)
        data, self._sink.buf = self._sink.buf, b""
        self.link.write(data, msg.get_type())

    def _ack(self, cmd: int, result: int) -> None:
        self._send(self.enc.command_ack_encode(cmd, result))

    def _telemetry(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self._send(self.enc.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY))
        self._send(self.enc.attitude_encode(0, 0.01, -0.02, self.yaw, 0, 0, 0))
        self._send(self.enc.local_position_ned_encode(0, 0, 0, -self.alt, *self.vel_ned))

    def _physics(self, dt: float) -> None:
        if not self.armed:
            self.alt = 0.0
            return
        if self.mode == MODES["LAND"]:
            self.alt = max(0.0, self.alt - 2.0 * dt)
            if self.alt <= 0.0:
                self.armed = False
                self.target_alt = None
            return
        if self.target_alt is not None:
            step = self.climb_mps * dt
            self.alt = min(self.target_alt, self.alt + step)
            if self.alt >= self.target_alt:
                self.target_alt = None
            return
        self.alt = max(0.0, self.alt - self.vel_ned[2] * dt)

    def _command(self, m) -> None:
        cmd = m.command
        if cmd in self.drop_first and cmd not in self._dropped:
            self._dropped.add(cmd)
            return
        if cmd in self.ignore:
            return
        if cmd in self.deny:
            return self._ack(cmd, mavlink.MAV_RESULT_DENIED)
        if cmd in self.unsupported:
            return self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)
        if cmd in self.in_progress:
            self._ack(cmd, mavlink.MAV_RESULT_IN_PROGRESS)
            self._pending.append((time.monotonic() + self.in_progress_s, cmd))
            return
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 > 0.5
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            self.mode = int(m.param2)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.mode != MODES["GUIDED"]:
                return self._ack(cmd, mavlink.MAV_RESULT_FAILED)
            self.target_alt = float(m.param7)
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED)

    def _handle(self, m) -> None:
        t = m.get_type()
        if t == "COMMAND_LONG":
            self._command(m)
        elif t == "SET_MODE":
            if self.set_mode_result in (None, mavlink.MAV_RESULT_ACCEPTED):
                self.mode = int(m.custom_mode)
            if self.set_mode_result is not None:  # ArduPilot: ACK with the message id as command
                self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, self.set_mode_result)
        elif t == "SET_POSITION_TARGET_LOCAL_NED" and self.mode == MODES["GUIDED"]:
            if not (m.type_mask & 0b111000):  # velocity used
                self.vel_ned = (m.vx, m.vy, m.vz)
            if not (m.type_mask & 1024):
                self.yaw += m.yaw  # body frames: relative yaw
        elif t == "RC_CHANNELS_OVERRIDE" and self.mode == MODES["ALT_HOLD"]:
            climb = (m.chan3_raw - 1500) / 500.0 if 1000 <= m.chan3_raw <= 2000 else 0.0
            self.vel_ned = (0.0, 0.0, -climb)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_tick = time.monotonic()
        last = next_tick
        while not self._stop.is_set():
            data = self.link.read(max(0.001, min(0.01, next_tick - time.monotonic())))
            now = time.monotonic()
            if data:
                for m in self.parser.parse_buffer(data) or []:
                    if m.get_type() == "BAD_DATA":
                        continue
                    with self.lock:
                        self.received.append((now, m))
                    self._handle(m)
            for due, cmd in list(self._pending):
                if now >= due:
                    self._pending.remove((due, cmd))
                    self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED)
            if now >= next_tick:
                self._physics(now - last)
                last = now
                self._telemetry()
                next_tick += period


def all_finite(msg) -> bool:
    return all(math.isfinite(getattr(msg, f)) for f in ("vx", "vy", "vz", "yaw", "yaw_rate"))
