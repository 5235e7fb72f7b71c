"""Flying onto the "H" pad once the mission has confirmed it (docs/architecture.md §8).

The pad is seen from metres away, often through a doorway; landing right there
would put the drone down in the wrong room. So the orchestrator flies to it
first: the pad's 3D position from the detector (camera frame: x right, y down,
z forward) is turned into the body frame with the camera's downward pitch,
and the drone flies straight at it at ``mission.approach_speed``. Close in,
the pad drops out of the camera's view, so the last sighting is flown by dead
reckoning: once the time to cover its distance has passed (or the pad was
seen within ``mission.land_within_m``), the drone lands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..perception.calibration import camera_pitch_deg


@dataclass
class Target:
    forward_m: float
    right_m: float
    seen_at: float  # clock.monotonic()

    @property
    def distance_m(self) -> float:
        return math.hypot(self.forward_m, self.right_m)


def body_position(center_m: list[float], pitch_rad: float) -> tuple[float, float]:
    """(forward, right) in metres of a point given in the camera frame of a
    camera pitched down by ``pitch_rad``."""
    x, y, z = (float(v) for v in center_m[:3])
    return z * math.cos(pitch_rad) - y * math.sin(pitch_rad), x


class PadApproach:
    def __init__(self, config: dict):
        m = config["mission"]
        self.speed = float(m["approach_speed"])
        self.land_within_m = float(m["land_within_m"])
        self.pitch = math.radians(camera_pitch_deg(config))
        self.pad_class = str(m["pad_class"])
        self.target: Target | None = None

    @property
    def active(self) -> bool:
        return self.target is not None

    def pad_position(self, detections) -> tuple[float, float] | None:
        """The nearest pad in these detections with a 3D position, body frame."""
        best = None
        for obj in getattr(detections, "objects", None) or []:
            if obj.class_name != self.pad_class or not obj.center_m or float(obj.center_m[2]) <= 0:
                continue
            f, r = body_position(obj.center_m, self.pitch)
            if best is None or math.hypot(f, r) < math.hypot(*best):
                best = (f, r)
        return best

    def sighting(self, detections, now: float) -> bool:
        """Take a new sighting; False when these detections place no pad."""
        pos = self.pad_position(detections)
        if pos is None:
            return False
        self.target = Target(pos[0], pos[1], now)
        return True

    def command(self, now: float) -> tuple[float, float, float] | None:
        """(vx, vy, yaw) toward the pad, or None when it is time to land."""
        t = self.target
        if t is None:
            return None
        d = t.distance_m
        flown = self.speed * max(0.0, now - t.seen_at)
        if d <= self.land_within_m or flown >= d:
            return None
        vx, vy = self.speed * t.forward_m / d, self.speed * t.right_m / d
        # Turning while flying at it would bend the path off the last sighting.
        return vx, vy, 0.0
