"""The ``sensors`` process: the bridge between the ESP32 receiver's serial link and the bus.

- serial -> ``sensors`` (5550): every type 0x01 frame (or text line, with
  ``sensors.format: text``) becomes one ``Sensors`` message, invalid ToF
  readings as None, ``src_stamp`` = when the host received the bytes;
- serial -> ``telemetry``: type 0x02 payloads are parsed by pymavlink, one
  ``Telemetry`` per MAVLink message (its raw bytes included);
- ``mavlink_tx`` -> serial: MAVLink bytes from the orchestrator leave as type
  0x02 frames;
- type 0x03 link status frames, parser error counts and port outages go into
  the heartbeat on ``health`` (``info["link"]``, ``info["port"]``, ``errors``).

A port that fails (USB unplugged, the simulator restarted) is closed and
reopened every ``sensors.reopen_s`` until it returns; the process never dies of it.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import serial
import zmq

from .. import endpoints
from ..bus import Publisher, Subscriber
from ..config import ConfigError
from ..messages import Sensors, Telemetry, Tof
from ..node import Node
from . import codec
from .text_format import TextLineParser

READ_CHUNK = 4096
POLL_MS = 5  # longest wait per step for serial or mavlink_tx input


def port_url(config: dict) -> str:
    """The pyserial URL or device path that ``sensors.port`` names ("sim": the simulator's link)."""
    port = config["sensors"]["port"]
    if port == "sim":
        return str(endpoints.serial_link(config))  # sim.serial_link, {port_offset} filled in
    return port


class SensorsNode(Node):
    name = "sensors"
    rate_hz = None  # step waits on the serial fd and mavlink_tx itself

    def __init__(
        self,
        config: dict,
        *,
        sensors_pub: Publisher | None = None,
        telemetry_pub: Publisher | None = None,
        mavlink_sub: Subscriber | None = None,
        port: Any = None,
        **kw,
    ):
        super().__init__(config, **kw)
        cfg = config["sensors"]
        fmt = cfg["format"]
        if fmt not in ("binary", "text"):
            raise ConfigError(f"sensors.format must be 'binary' (docs/architecture.md §7 frames) or 'text' "
                              f"(the paper's text lines), got {fmt!r}")
        self.fmt = fmt
        self.url = port_url(config)
        self.baud = int(cfg["baud"])
        self.reopen_s = float(cfg["reopen_s"])
        self.expected_hz = float(cfg["rate_hz"])  # the sender's rate: below 90 % of it the link is "slow"
        self.pub_sensors = self.publisher("sensors", sensors_pub)
        self.pub_telemetry = self.publisher("telemetry", telemetry_pub)
        self.sub_mavlink = self.subscriber("mavlink_tx", mavlink_sub)
        self.parser: codec.FrameParser | TextLineParser = (
            codec.FrameParser() if fmt == "binary" else TextLineParser()
        )
        self._injected_port = port
        self.port: Any = None
        self._port_target: str | None = None  # what a "sim" symlink pointed to when opened
        self._next_open = 0.0
        self._last_check = 0.0
        self._down_since: float | None = time.time()
        self._last_seq: int | None = None
        self._mav = None
        self._poller = zmq.Poller()
        self._poller.register(self.sub_mavlink.sock, zmq.POLLIN)
        self._polled_fd: int | None = None
        self.samples = 0
        self.info["port"] = {"url": self.url, "format": fmt, "open": False, "opens": 0,
                             "down_s": 0.0, "last_error": "not opened yet", "sample_hz": 0.0,
                             "expected_hz": self.expected_hz, "on_time": False}
        self.info["link"] = None

    # --- port ------------------------------------------------------------------------------
    def _open(self) -> None:
        now = time.monotonic()
        if now < self._next_open:
            return
        self._next_open = now + self.reopen_s
        pinfo = self.info["port"]
        try:
            if self._injected_port is not None:
                port = self._injected_port
            else:
                # A path that is not there yet (USB unplugged, simulator not started) is
                # reported plainly; names like COM3 are left to pyserial.
                if "://" not in self.url and "/" in self.url and not os.path.exists(self.url):
                    raise serial.SerialException(f"{self.url} does not exist")
                port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0, write_timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as e:
            pinfo["last_error"] = _one_line(e)
            self._update_down()
            self.count_error("port_open_failed", f"cannot open serial port {self.url} "
                             f"({pinfo['last_error']}); retrying every {self.reopen_s:.1f} s")
            return
        self.port = port
        self._port_target = _link_target(self.url)
        if pinfo["opens"]:
            self.log.info("serial port %s open again after %.1f s down", self.url,
                          time.time() - (self._down_since or time.time()))
        else:
            self.log.info("serial port %s open (%s format)", self.url, self.fmt)
        pinfo["opens"] += 1
        pinfo.update(open=True, down_s=0.0, last_error="", opened_at=time.time())
        self._down_since = None
        fd = _fileno(port)
        if fd is not None:
            self._poller.register(fd, zmq.POLLIN)
            self._polled_fd = fd

    def _lost(self, why: str) -> None:
        """The port failed: close it, show the outage, retry from the next step on."""
        self.count_error("port_lost", f"serial port {self.url} lost ({why}); reopening every {self.reopen_s:.1f} s")
        self._close_port()
        self.info["port"].update(open=False, last_error=why, sample_hz=0.0, on_time=False)
        self._down_since = time.time()
        self._next_open = time.monotonic() + min(self.reopen_s, 0.2)

    def _close_port(self) -> None:
        if self._polled_fd is not None:
            try:
                self._poller.unregister(self._polled_fd)
            except (KeyError, ValueError):
                pass
            self._polled_fd = None
        if self.port is not None:
            # A frame cut by the outage is truncated, not carried over to the next port.
            self._dispatch(self.parser.flush(), time.time())
            if self._injected_port is None:
                try:
                    self.port.close()
                except Exception:  # noqa: BLE001 - closing a dead port may fail any way
                    pass
            self.port = None
        self._sync_errors()

    def _update_down(self) -> None:
        if self._down_since is not None:
            self.info["port"]["down_s"] = round(time.time() - self._down_since, 2)

    def _target_moved(self) -> bool:
        """A symlinked port (the simulator's) now points to another existing device:
        the simulator restarted with a new pty. A link merely removed is left alone
        while the open port still works (a dead one fails on read anyway)."""
        if not self._port_target:
            return False
        now = _link_target(self.url)
        return bool(now) and now != self._port_target

    # --- loop ---------------------------------------------------------------------------------
    def step(self) -> None:
        if self.port is None:
            self._open()
            if self.port is None:
                self._update_down()
                self._service_mavlink(wait_ms=50)
                return
        events = dict(self._poller.poll(POLL_MS if self._polled_fd is not None else 1))
        if self._polled_fd is None and not events:
            time.sleep(0.001)  # loop:// and friends have no fd to wait on
        self._read()
        if self.port is not None:
            self._service_mavlink(wait_ms=0)
        now = time.monotonic()
        if now - self._last_check > self.reopen_s and self.port is not None:
            self._last_check = now
            rate = self.pub_sensors.meter.rate()
            self.info["port"]["sample_hz"] = round(rate, 1)
            self.info["port"]["on_time"] = rate >= 0.9 * self.expected_hz
            if self._target_moved():
                self._lost(f"{self.url} now points elsewhere")

    def _read(self) -> None:
        try:
            data = self.port.read(READ_CHUNK)
        except (serial.SerialException, OSError) as e:
            self._lost(_one_line(e))
            return
        if not data:
            return
        self._dispatch(self.parser.feed(data), time.time())

    def _dispatch(self, decoded: list, t_rx: float) -> None:
        if self.fmt == "binary":
            for d in decoded:
                if d.ftype == codec.TYPE_SENSOR:
                    self._publish_sample(d.value, t_rx)
                elif d.ftype == codec.TYPE_MAVLINK:
                    self._publish_mavlink(d.value, t_rx)
                else:
                    s = d.value
                    self.info["link"] = {"espnow_ok": s.espnow_ok, "espnow_fail": s.espnow_fail,
                                         "rssi_dbm": s.rssi, "at": t_rx}
        else:
            for s in decoded:
                self._publish_sample(s, t_rx)
        self._sync_errors()

    def _publish_sample(self, s: codec.SensorSample, t_rx: float) -> None:
        if self.fmt == "binary" and self._last_seq is not None:
            gap = (s.sender_seq - self._last_seq - 1) & 0xFFFFFFFF
            if 0 < gap < 1_000_000:  # a huge "gap" is a sender reboot, not a loss
                self.errors["samples_lost"] = self.errors.get("samples_lost", 0) + gap
        self._last_seq = s.sender_seq
        msg = sensors_message(s, t_rx)
        if not all(map(math.isfinite, msg.accel_mps2 + msg.gyro_rps)):
            self.count_error("imu_nonfinite", "the sender's IMU reading is not finite (NaN/inf); check the MPU6050")
        self.pub_sensors.send(msg)
        self.samples += 1

    def _mavlink_parser(self):
        if self._mav is None:
            from pymavlink.dialects.v20 import ardupilotmega

            self._mav = ardupilotmega.MAVLink(None)
            self._mav.robust_parsing = True  # bad bytes become BAD_DATA, never an exception
        return self._mav

    def _publish_mavlink(self, payload: bytes, t_rx: float) -> None:
        mav = self._mavlink_parser()
        try:
            msgs = mav.parse_buffer(payload) or []
        except Exception as e:  # noqa: BLE001 - pymavlink raises a variety on bad input
            self.count_error("mavlink_bad", f"undecodable MAVLink bytes from the link: {_one_line(e)}")
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                self.count_error("mavlink_bad", "bad MAVLink bytes from the link")
                continue
            self.pub_telemetry.send(
                Telemetry(msg_type=mtype, fields=_plain(m.to_dict()), raw=bytes(m.get_msgbuf()), src_stamp=t_rx)
            )

    def _service_mavlink(self, wait_ms: int) -> None:
        if wait_ms:
            self.sub_mavlink.sock.poll(wait_ms)
        for m in self.sub_mavlink.drain():
            if self.port is None:
                self.count_error("mavlink_dropped", "MAVLink bytes dropped: serial port is down")
                continue
            if self.fmt == "text":
                self.count_error("mavlink_dropped", "MAVLink bytes dropped: a text-format link carries no MAVLink")
                continue
            try:
                for frame in codec.encode_mavlink(m.data):
                    self.port.write(frame)
            except serial.SerialTimeoutException:
                self.count_error("serial_write_timeout", "serial write timed out; MAVLink bytes dropped")
            except (serial.SerialException, OSError) as e:
                self._lost(_one_line(e))
                return

    def _sync_errors(self) -> None:
        for kind, n in self.parser.errors.items():
            if n:
                self.errors[f"link_{kind}"] = n
        self.info["port"]["samples"] = self.samples

    def teardown(self) -> None:
        self._close_port()


def sensors_message(s: codec.SensorSample, t_rx: float) -> Sensors:
    """The ``sensors`` message of one parsed sample, received at ``t_rx``."""
    return Sensors(
        tof_mm=Tof(**s.tof_mm()),
        tof_far=s.tof_far(),
        accel_mps2=_imu(s.accel_mps2),
        gyro_rps=_imu(s.gyro_rps),
        sender_seq=s.sender_seq,
        sender_ms=s.sender_ms,
        src_stamp=t_rx,
    )


def _imu(values) -> list[float]:
    """float32 readings as the short decimals they stand for (9.81, not 9.8100004196167):
    7 significant digits is all a float32 holds."""
    return [float(f"{v:.7g}") for v in values]


def _one_line(e: BaseException) -> str:
    return (str(e) or type(e).__name__).splitlines()[0]


def _fileno(port: Any) -> int | None:
    try:
        fd = port.fileno()
    except (AttributeError, NotImplementedError, OSError, ValueError, serial.SerialException):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


def _link_target(url: str) -> str | None:
    if "://" in url:
        return None
    try:
        return os.path.realpath(url) if Path(url).exists() else ""
    except OSError:
        return ""


def _plain(d: dict) -> dict:
    """pymavlink's to_dict with bytes and tuples made msgpack-friendly."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (bytes, bytearray)):
            v = v.decode("latin-1")
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


def main(config: dict) -> int:
    return SensorsNode(config).run()
