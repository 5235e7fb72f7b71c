"""The text-line format of the paper's published firmware (``sensors.format: text``).

One line per sample::

    Left: 1243 mm, Right: 1911 mm, Front: 870 mm, Back: 655 mm, Up: 412 mm, Bottom: 998 mm,
    AccelX: -0.11 m/s^2, AccelY: 0.07 m/s^2, AccelZ: 9.81 m/s^2,
    GyroX: 0.01 rad/s, GyroY: -0.02 rad/s, GyroZ: -0.09 rad/s

(on one line). Fields may come in any order; "Bottom" and "Down" both name the
downward sensor. A ToF value that is not a number (e.g. "Out of range") is "no
reading"; a number below the sensor's 30 mm minimum range, negative ones
included (a sensor with an offset calibration reads slightly negative when
touching), means "too close" (``codec.tof_valid``: 0 mm), never unknown.
Lines carry no sequence number or sender time: ``sender_seq`` counts lines
and ``sender_ms`` is 0. There is no MAVLink on such a link.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from .codec import TOF_NO_READING, TOF_TOO_CLOSE_MM, SensorSample

_KEYS = {
    "front": ("tof", 0), "back": ("tof", 1), "right": ("tof", 2), "left": ("tof", 3),
    "up": ("tof", 4), "top": ("tof", 4), "down": ("tof", 5), "bottom": ("tof", 5),
    "accelx": ("accel", 0), "accely": ("accel", 1), "accelz": ("accel", 2),
    "gyrox": ("gyro", 0), "gyroy": ("gyro", 1), "gyroz": ("gyro", 2),
}
_FIELD = re.compile(r"\s*([A-Za-z]+)\s*:\s*([^,]*)")
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
MAX_LINE = 512  # longer without a newline: not this format; drop it

_TOF_NAMES = ("Front", "Back", "Right", "Left", "Up", "Bottom")


def format_line(sample: SensorSample) -> str:
    """The paper's line for a sample (ToF in its order left, right, front, back, up, bottom)."""
    t = dict(zip(_TOF_NAMES, sample.tof_raw))
    tof = ", ".join(f"{k}: {t[k]} mm" for k in ("Left", "Right", "Front", "Back", "Up", "Bottom"))
    acc = ", ".join(f"Accel{a}: {v:.2f} m/s^2" for a, v in zip("XYZ", sample.accel_mps2))
    gyr = ", ".join(f"Gyro{a}: {v:.2f} rad/s" for a, v in zip("XYZ", sample.gyro_rps))
    return f"{tof}, {acc}, {gyr}"


class TextLineError(ValueError):
    pass


def parse_line(line: str, seq: int = 0) -> SensorSample:
    """One line -> SensorSample; raises TextLineError naming what is missing or wrong."""
    tof = [None] * 6
    accel = [None] * 3
    gyro = [None] * 3
    slots = {"tof": tof, "accel": accel, "gyro": gyro}
    for m in _FIELD.finditer(line):
        key = m.group(1).lower()
        if key not in _KEYS:
            continue
        kind, i = _KEYS[key]
        num = _NUMBER.match(m.group(2).strip())
        if kind == "tof":
            tof[i] = int(float(num.group())) if num else TOF_NO_READING
            if tof[i] < 0:
                tof[i] = TOF_TOO_CLOSE_MM  # below the minimum range: too close, not unknown
            elif tof[i] > 0xFFFF:
                tof[i] = TOF_NO_READING
        else:
            if not num:
                raise TextLineError(f"{m.group(1)} is not a number: {m.group(2).strip()!r}")
            slots[kind][i] = float(num.group())
    missing = [n for n, v in zip(_TOF_NAMES, tof) if v is None]
    missing += [f"Accel{a}" for a, v in zip("XYZ", accel) if v is None]
    missing += [f"Gyro{a}" for a, v in zip("XYZ", gyro) if v is None]
    if missing:
        raise TextLineError(f"line lacks {', '.join(missing)}: {line[:80]!r}")
    return SensorSample(seq, 0, tuple(tof), tuple(accel), tuple(gyro))


@dataclass
class TextLineParser:
    """Streaming: ``feed`` chunks, get the samples of the lines they complete."""

    errors: dict[str, int] = field(default_factory=lambda: {"bad_line": 0, "long_line": 0})
    lines: int = 0
    last_error: str = ""
    _buf: bytearray = field(default_factory=bytearray, repr=False)

    def feed(self, chunk: bytes) -> list[SensorSample]:
        self._buf += chunk
        out: list[SensorSample] = []
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > MAX_LINE:
                    self.errors["long_line"] += 1
                    self._buf.clear()
                break
            raw = bytes(self._buf[:nl])
            del self._buf[: nl + 1]
            line = raw.decode("ascii", "replace").strip()
            if not line:
                continue
            try:
                out.append(parse_line(line, self.lines))
                self.lines += 1
            except TextLineError as e:
                self.errors["bad_line"] += 1
                self.last_error = str(e)
        return out

    def flush(self) -> list[SensorSample]:
        """End of stream: an unterminated last line is dropped (it may be cut short)."""
        self._buf.clear()
        return []

    def total_errors(self) -> int:
        return sum(self.errors.values())
