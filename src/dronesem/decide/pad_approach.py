"""Flying onto the "H" pad once the mission has confirmed it (docs/architecture.md §8).

The pad is seen from metres away, often through a doorway; landing right there
would put the drone down in the wrong room. So the orchestrator flies to it
first: the pad's 3D position from the detector (camera frame: x right, y down,
z forward) is turned into the body frame with the camera's downward pitch,
and the drone flies straight at it at ``mission.approach_speed``. Close in,
the pad drops out of the camera's view, so the last sighting is flown by dead
reckoning: once the time to cover its distance has passed (or the pad was
seen within ``mission.land_within_m``), the drone lands.

When the vehicle reports its heading, the approach also turns to face the
pad: a pad seen at the edge of the view (the camera sees 37° either side)
stays in it, so every new sighting corrects the aim, and the velocity is
rotated by the heading turned since the sighting, so the path stays the
straight line to where the pad was seen. Without a heading it flies the
sighting's body-frame line and holds its heading (a turn would bend it).

A pad seen through a doorway is not always reachable on the straight line: a
door frame can hold the drone while the pad stays in view. An approach that
sees the pad but gets no nearer (by ``PROGRESS_M``) for
``mission.approach_stall_s`` gives up; the policy flies again, and sightings
are ignored for ``mission.approach_retry_s`` so that it can get somewhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..conventions import wrap_pi


@dataclass
class Target:
    forward_m: float
    right_m: float
    seen_at: float  # clock.monotonic()
    heading: float | None = None  # the vehicle's heading (rad, clockwise) at the sighting

    @property
    def distance_m(self) -> float:
        return math.hypot(self.forward_m, self.right_m)


def body_position(center_m: list[float], pitch_rad: float) -> tuple[float, float]:
    """(forward, right) in metres of a point given in the camera frame of a
    camera pitched down by ``pitch_rad``."""
    x, y, z = (float(v) for v in center_m[:3])
    return z * math.cos(pitch_rad) - y * math.sin(pitch_rad), x


PROGRESS_M = 0.2  # nearer than the best sighting by this much is progress
STILL_SEEN_S = 1.0  # a sighting this recent means the pad is still in view (not the blind last metre)


class PadApproach:
    def __init__(self, config: dict):
        m = config["mission"]
        self.speed = float(m["approach_speed"])
        self.land_within_m = float(m["land_within_m"])
        self.stall_s = float(m["approach_stall_s"])
        self.retry_s = float(m["approach_retry_s"])
        self._best: tuple[float, float] | None = None  # (nearest distance seen, when)
        self.paused_until = -math.inf
        # The simulator knows its camera's tilt; a real drone's is a mission setting.
        pitch = config["sim"]["camera_pitch_deg"] if config["mode"] == "sim" else m["camera_pitch_deg"]
        self.pitch = math.radians(float(pitch))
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

    def sighting(self, detections, now: float, heading: float | None = None) -> bool:
        """Take a new sighting (with the vehicle's heading then, when known);
        False when these detections place no pad."""
        pos = self.pad_position(detections)
        if pos is None:
            return False
        self.target = t = Target(pos[0], pos[1], now, heading)
        if self._best is None or t.distance_m < self._best[0] - PROGRESS_M:
            self._best = (t.distance_m, now)
        return True

    def paused(self, now: float) -> bool:
        """After a stalled approach: sightings neither start one nor land."""
        return now < self.paused_until

    def stalled(self, now: float) -> bool:
        """The pad still in view, and no nearer for ``approach_stall_s``."""
        t, best = self.target, self._best
        return (t is not None and best is not None and now - t.seen_at < STILL_SEEN_S
                and now - best[1] > self.stall_s)

    def give_up(self, now: float) -> None:
        self.target, self._best = None, None
        self.paused_until = now + self.retry_s

    def command(self, now: float, heading: float | None = None) -> tuple[float, float, float] | None:
        """(vx, vy, yaw) toward the pad, or None when it is time to land.
        ``heading``: the vehicle's heading now (rad, clockwise), as at the sighting."""
        t = self.target
        if t is None:
            return None
        d = t.distance_m
        flown = self.speed * max(0.0, now - t.seen_at)
        if d <= self.land_within_m or flown >= d:
            return None
        bearing = math.atan2(t.right_m, t.forward_m)  # from the heading at the sighting, + right
        if heading is None or t.heading is None:
            return self.speed * math.cos(bearing), self.speed * math.sin(bearing), 0.0
        bearing = wrap_pi(bearing - wrap_pi(heading - t.heading))  # from the heading now
        return self.speed * math.cos(bearing), self.speed * math.sin(bearing), bearing
