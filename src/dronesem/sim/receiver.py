"""The simulated ESP32 receiver: the far end of a pseudo-terminal.

The real ``sensors`` process opens the pty's slave end (through the symlink
``sim.serial_link``) exactly as it opens the USB serial port of a real
receiver. On the master end this writes docs/architecture.md §7 frames: a sensor sample
(six ToF rays and the IMU) at ``sim.sensor_hz``, link status at 1 Hz, and the
flight controller's MAVLink as type 0x02 frames; type 0x02 frames coming back
are handed to the simulated flight controller, as the ESP-NOW hop and the
sender's UART would.

The ToF model: pybullet rays along and around each body axis from the centre
of the drone (the PCB sits there), the nearest hit in the sensor's cone, up
to 4000 mm, Gaussian noise whose sigma grows with
distance (``tof_noise_mm`` + ``tof_noise_per_m`` x metres: MAE about 1.4 cm
over 0.1..3 m, as the paper measured), 8190 when nothing is within range. A
surface closer than the sensor's 30 mm minimum range reads as measured (0 at
least), below 30, as a real sensor's does: the host reads it as "too close"
(``codec.tof_valid``), never as unknown.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import termios
import tty
from pathlib import Path

import numpy as np

from .. import endpoints
from ..link import codec
from .flight_controller import FlightController, Link

log = logging.getLogger("dronesem.sim.receiver")

TOF_RANGE_M = 4.0
SIDES = codec.TOF_ORDER  # front, back, right, left, up, down


def serial_link_path(config: dict) -> Path:
    """Where the symlink to the simulated receiver's pty lives (``sensors.port: sim``):
    sim.serial_link, with ``{port_offset}`` replaced by bus.port_offset."""
    return endpoints.serial_link(config)


class TofModel:
    """Each sensor sees a cone (``fov_deg``, 25 degrees for a VL53L0X/L1X) and
    reports the nearest surface in it, as a time-of-flight sensor does; the
    cone is sampled by the axis and four rays: across it in the horizontal
    plane for the side sensors (so they do not see the floor), tilted toward
    forward/back and left/right for up and down."""

    def __init__(self, client: int, rng: np.random.Generator, noise_mm: float = 10.0, noise_per_m: float = 5.0,
                 fov_deg: float = 25.0):
        import pybullet as p

        self.p = p
        self.client = client
        self.rng = rng
        self.noise_mm = noise_mm
        self.noise_per_m = noise_per_m
        half = math.radians(fov_deg) / 2
        self.angles = [0.0] if fov_deg <= 0 else [0.0, -half, -half / 2, half / 2, half]

    @staticmethod
    def directions(yaw: float) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([
            [c, s, 0.0], [-c, -s, 0.0],  # front, back
            [s, -c, 0.0], [-s, c, 0.0],  # right, left
            [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],  # up, down
        ])

    def rays(self, yaw: float) -> np.ndarray:
        """(6, k, 3) unit directions: k rays per sensor."""
        out = []
        for yaw_side in (yaw, yaw + math.pi, yaw - math.pi / 2, yaw + math.pi / 2):  # front back right left
            out.append([[math.cos(yaw_side + a), math.sin(yaw_side + a), 0.0] for a in self.angles])
        f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        r = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        tilts = [(f, 0.0)] + [(axis, a) for axis in (f, r) for a in (self.angles[1], self.angles[-1])] \
            if len(self.angles) > 1 else [(f, 0.0)]
        for z in (1.0, -1.0):  # up, down
            out.append([(np.array([0.0, 0.0, z]) * math.cos(a) + axis * math.sin(a)).tolist() for axis, a in tilts])
        return np.array(out)

    def true_ranges(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        """Metres to the nearest hit in each sensor's cone (inf when none within range)."""
        d = self.rays(yaw)
        k = d.shape[1]
        flat = d.reshape(-1, 3)
        start = np.repeat(np.asarray(pos, float)[None, :], len(flat), axis=0)
        end = start + flat * TOF_RANGE_M
        hits = self.p.rayTestBatch(start.tolist(), end.tolist(), physicsClientId=self.client)
        dist = np.array([h[2] * TOF_RANGE_M if h[0] >= 0 else np.inf for h in hits]).reshape(6, k)
        return dist.min(axis=1)

    def read(self, pos: np.ndarray, yaw: float) -> tuple[list[int], np.ndarray]:
        """Raw u16 readings in the order front, back, right, left, up, down, and the truth (m)."""
        truth = self.true_ranges(pos, yaw)
        raw = []
        for r in truth:
            if not math.isfinite(r):
                raw.append(codec.TOF_OUT_OF_RANGE)
                continue
            sigma = (self.noise_mm + self.noise_per_m * r) / 1000.0
            mm = int(round((r + self.rng.normal(0.0, sigma)) * 1000))
            raw.append(codec.TOF_OUT_OF_RANGE if mm > codec.TOF_MAX_MM else max(0, mm))
        return raw, truth


class Receiver:
    """The pty, the sensor sampling and the MAVLink relay."""

    def __init__(self, fc: FlightController, link_path: Path | None, rng: np.random.Generator):
        self.fc = fc
        self.rng = rng
        self.link_path = None
        self._open_port(link_path)
        self.parser = codec.FrameParser()
        self.link = fc.add_link(Link("serial", self._send_mavlink))
        self.link.active = True  # a UART carries the FC's streams whether or not anyone listens
        self.seq = 0
        self.espnow_ok = 0
        self.espnow_fail = 0
        self.written = 0
        self.dropped = 0
        self.flushes = 0

    def _open_port(self, link_path: Path | None) -> None:
        """The pty the host's sensors process opens, and its symlink at ``link_path``."""
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no newline translation: it is a binary link
        os.set_blocking(self.master, False)
        self.slave_name = os.ttyname(self.slave)
        if link_path is not None:
            if link_path.exists() and not link_path.is_symlink():
                # Never delete a real file or device someone named by mistake.
                self.close()
                raise OSError(f"sim.serial_link {str(link_path)!r} exists and is not a symlink; "
                              "point sim.serial_link at a free path such as runs/sim-serial")
            link_path.parent.mkdir(parents=True, exist_ok=True)
            if link_path.is_symlink():
                link_path.unlink()  # left by a simulator that was killed
            link_path.symlink_to(self.slave_name)
            self.link_path = link_path

    def _write(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
            self.written += n
            if n < len(data):
                self.dropped += 1
        except BlockingIOError:
            # Nobody reads the port: throw the stale bytes away so that a reader
            # who opens it later starts with fresh samples, as a USB CDC port would.
            self.dropped += 1
            self.flushes += 1
            try:
                termios.tcflush(self.slave, termios.TCIFLUSH)
            except termios.error:
                pass
        except OSError as e:
            if e.errno not in (errno.EIO, errno.EAGAIN):
                raise
            self.dropped += 1

    def _send_mavlink(self, data: bytes) -> None:
        for frame in codec.encode_mavlink(data):
            self._write(frame)

    def send_sample(self, seq: int, t: float, tof_raw: list[int], accel: list[float], gyro: list[float]) -> None:
        """One type 0x01 frame, as the sender stamps it (its sample counter and millis())."""
        self.seq = seq
        self.espnow_ok += 1
        self._write(codec.encode_sensor(self.seq, int(t * 1000), tof_raw, accel, gyro))

    def link_status(self) -> None:
        rssi = int(-42 + self.rng.normal(0.0, 2.0))
        self._write(codec.encode_link_status(self.espnow_ok, self.espnow_fail, rssi))

    def poll(self) -> int:
        """Read what the host sent; MAVLink goes to the flight controller."""
        n = 0
        for _ in range(16):
            try:
                chunk = os.read(self.master, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not chunk:
                break
            n += self.to_fc(chunk)
        return n

    def to_fc(self, chunk: bytes) -> int:
        """Bytes from the host: MAVLink frames go to the flight controller."""
        n = 0
        for d in self.parser.feed(chunk):
            if d.ftype == codec.TYPE_MAVLINK:
                self.fc.feed(self.link, d.value)
                n += 1
        return n

    def close(self) -> None:
        if getattr(self, "link_path", None) is not None and hasattr(self, "slave_name"):
            try:
                if self.link_path.is_symlink() and os.readlink(self.link_path) == self.slave_name:
                    self.link_path.unlink()
            except OSError:
                pass
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
