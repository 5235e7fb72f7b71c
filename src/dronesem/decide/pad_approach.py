"""Flying onto the "H" pad once the mission has confirmed it (docs/architecture.md §8).

The pad is seen from metres away, often through a doorway; landing right there
would put the drone down in the wrong room. So the orchestrator flies to it
first: the pad's 3D position from the detector (camera frame: x right, y down,
z forward) is turned into the body frame with the camera's downward pitch.

- **The line first.** Seen through a doorway at a slant, the straight line to
  the pad passes the door frame, which no ToF beam sees: flown straight, the
  frame's corner met the jamb (a third of the rule policy's collisions). So an
  approach starts, and goes on at each sighting, only while the depth map's
  free distance toward the pad (``Depth.free_mm``, a corridor as wide as the
  frame and a margin) reaches the pad less ``mission.approach_clear_m``;
  otherwise it flies first to a way point along the bearing nearest the pad's
  (within 35°) that the profile shows free for 1.5 m or to the pad (the
  bearing through the doorway, seen from the hall at a slant), and with no such
  bearing the exploring policy flies on and a later sighting tries again.
- **Room to turn.** An approach starts only with every adjusted horizontal
  clearance (and the depth corridor's) at least ``mission.approach_room_mm``,
  and its first set-point stops the drone: turning at speed beside a door jamb
  swung a corner of the frame into it.
- **Facing it.** While the pad lies more than ``mission.approach_face_deg`` off
  the heading the drone turns in place toward it (at most
  ``approach_turn_rad`` a set-point); then it flies at it at
  ``mission.approach_speed``, yawing to keep it ahead. The camera keeps the pad
  in view, every sighting re-aims, and the front beam and the shield's slow zone
  look where it flies.
- **Dead reckoning.** Close in, the pad drops out of the camera's view. The
  target is kept in a level frame fixed to the ground (north, east from the
  drone) and carried by every set-point sent since the last sighting
  (:meth:`PadApproach.sent`: the velocity turned by the heading at its receipt,
  as ArduCopter does, × time), so a set-point the slow zone shortened counts as
  what it is. The heading is the flight controller's (ATTITUDE, through
  :meth:`PadApproach.observe_heading`), not the sum of the yaws sent: a new
  set-point's relative yaw counts from where the drone points *then*, so a turn
  the next set-point cut short was taken for whole, and the approach landed 0.7
  to 1 m beside the pad. With no heading from the vehicle the sent yaws are
  summed. The velocity follows each set-point with the vehicle's first-order
  lag (``mission.approach_lag_s``), and the drone lands once the point where it
  will stop (the target less the drift of that lag) is within
  ``mission.land_within_m``: counted as instant, the set-points put the target
  0.1 m nearer than it was, and the stop drifted 0.1 m on: 0.2 m short in all.
- **The centre lands.** The camera sits ``camera.offset_fwd_m`` ahead of the
  drone's centre (the simulator's: ``sim.camera_offset_fwd_m``); the target is
  the pad from the centre, so the centre comes down over it, not the camera
  (every landing was 0.12 m short of the pad's centre by it).
- **Cut boxes.** A pad box cut by the image border is not the pad: its centre
  lies inward of the pad's, and close in (the near edge below the view) its
  centre's ray meets the floor beyond the pad. Flown on, such a sighting put the
  drone down 0.5 m past the pad's centre, against the bed beside it. So while
  an approach flies, a cut sighting does not re-aim it; only a whole box does.
  An approach that starts from a cut box (the pad at the side of the view) only
  turns to face it, and waits up to ``CONFIRM_WAIT_S`` faced, until a whole box
  places it: flown on from the cut box, the target lay 0.4 m short of the pad's
  side and the drone landed beside it.
- **Stalls.** No 0.2 m of progress for ``mission.approach_stall_s`` (pressed
  against something the line check did not see): the approach is given up, and
  for as long again the policy explores before a sighting may start another.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ..conventions import wrap_pi
from ..perception.calibration import camera_offset_fwd_m, camera_pitch_deg
from ..perception.corridor import free_along_mm, level_point, profile_bearings_deg

BORDER_PX = 2.0  # a box edge this near the image border is cut by it
PROGRESS_M = 0.2  # the progress a stall check asks for within approach_stall_s
CONFIRM_WAIT_S = 2.0  # faced, an approach placed from a cut box waits this long for a whole one


class Sighting(enum.StrEnum):
    """What one detections message meant for the approach."""

    PLACED = "placed"  # a pad placed: the target is (re)set from it
    KEPT = "kept"  # a pad seen, but only cut by the border: the approach flies on as it was
    BLOCKED = "blocked"  # a pad placed, but the depth map's line to it is not free: no approach
    RESTING = "resting"  # a pad placed within the pause after a stall: no approach yet
    NONE = "none"  # no pad with a 3D position in these detections


@dataclass
class Target:
    """A point in the body frame (forward, right), as the approach sees it now."""

    forward_m: float
    right_m: float
    seen_at: float  # clock.monotonic()

    @property
    def distance_m(self) -> float:
        return math.hypot(self.forward_m, self.right_m)

    @property
    def bearing_rad(self) -> float:
        return math.atan2(self.right_m, self.forward_m)


@dataclass
class GroundPoint:
    """A point kept level and fixed to the ground: metres north and east of the drone."""

    north_m: float
    east_m: float
    seen_at: float


def to_ground(forward_m: float, right_m: float, heading: float) -> tuple[float, float]:
    """Body (forward, right) to (north, east) at ``heading`` (rad, clockwise from north)."""
    c, s = math.cos(heading), math.sin(heading)
    return forward_m * c - right_m * s, forward_m * s + right_m * c


def to_body(north_m: float, east_m: float, heading: float) -> tuple[float, float]:
    c, s = math.cos(heading), math.sin(heading)
    return north_m * c + east_m * s, east_m * c - north_m * s


def body_position(center_m: list[float], pitch_rad: float) -> tuple[float, float]:
    """(forward, right) in metres, from the camera and level, of a point given in
    the camera frame of a camera pitched down by ``pitch_rad``."""
    forward, right, _ = level_point(*(float(v) for v in center_m[:3]), pitch_rad)
    return forward, right


def cut_by_border(bbox: list[float], detections) -> bool:
    """True when the box touches the border of its image (size unknown: never)."""
    w, h = float(getattr(detections, "width", 0) or 0), float(getattr(detections, "height", 0) or 0)
    if w <= 0 or h <= 0 or len(bbox) < 4:
        return False
    x1, y1, x2, y2 = (float(v) for v in bbox[:4])
    return x1 <= BORDER_PX or y1 <= BORDER_PX or x2 >= w - BORDER_PX or y2 >= h - BORDER_PX


def line_free(depth, forward_m: float, right_m: float, clear_m: float) -> bool | None:
    """Whether the depth map's free distance toward a body-frame point reaches it
    (less ``clear_m``); None when the map has no profile or none toward it."""
    if depth is None or not getattr(depth, "free_mm", None):
        return None
    bearing = math.degrees(math.atan2(right_m, forward_m))
    free = free_along_mm(list(depth.free_mm), float(depth.free_step_deg), bearing)
    if free is None:
        return None
    return free >= (math.hypot(forward_m, right_m) - clear_m) * 1000.0


VIA_REACH_M = 1.5  # a way round: a bearing free this far (or to the pad) ...
VIA_WITHIN_DEG = 35.0  # ... within this of the pad's bearing (the pad stays in view)
VIA_MARGIN_M = 0.5  # the way point stops this short of what that bearing meets
VIA_REACHED_M = 0.15  # a way point this near (or land_within_m, if more) is reached


def way_round(depth, forward_m: float, right_m: float) -> tuple[float, float] | None:
    """A body-frame way point toward the pad when its straight line is blocked: along
    the profile's bearing nearest the pad's (within VIA_WITHIN_DEG) that is free for
    VIA_REACH_M or to the pad, at most VIA_REACH_M out and VIA_MARGIN_M short of what
    it meets (the bearing through the doorway, seen from the hall at a slant). None
    when no bearing is."""
    free_mm = list(getattr(depth, "free_mm", None) or [])
    step = float(getattr(depth, "free_step_deg", 0.0) or 0.0)
    if not free_mm or step <= 0:
        return None
    d = math.hypot(forward_m, right_m)
    pad_deg = math.degrees(math.atan2(right_m, forward_m))
    best = None
    for b, f in zip(profile_bearings_deg(len(free_mm), step), free_mm):
        if abs(b - pad_deg) > VIA_WITHIN_DEG:
            continue
        free_m = math.inf if f is None else f / 1000.0
        if free_m < min(d, VIA_REACH_M):
            continue
        if best is None or abs(b - pad_deg) < abs(best[0] - pad_deg):
            best = (b, free_m)
    if best is None:
        return None
    reach = min(VIA_REACH_M, best[1] - VIA_MARGIN_M, d)
    if reach < 0.3:
        return None
    b = math.radians(best[0])
    return reach * math.cos(b), reach * math.sin(b)


def lagged_travel(command: tuple[float, float], velocity: tuple[float, float], dt: float,
                  lag_s: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(distance travelled, velocity after) over ``dt`` of a velocity following
    ``command`` with a first-order lag ``lag_s`` (0: at once), per axis."""
    if lag_s <= 0:
        return (command[0] * dt, command[1] * dt), command
    k = math.exp(-dt / lag_s)
    travel = tuple(c * dt + (v - c) * lag_s * (1.0 - k) for c, v in zip(command, velocity))
    after = tuple(c + (v - c) * k for c, v in zip(command, velocity))
    return travel, after


class PadApproach:
    def __init__(self, config: dict):
        m = config["mission"]
        self.speed = float(m["approach_speed"])
        self.land_within_m = float(m["land_within_m"])
        self.face_rad = math.radians(float(m["approach_face_deg"]))
        self.turn_rad = float(m["approach_turn_rad"])
        self.clear_m = float(m["approach_clear_m"])
        self.stall_s = float(m["approach_stall_s"])
        self.lag_s = float(m["approach_lag_s"])
        self._velocity = (0.0, 0.0)  # the vehicle's (north, east m/s), by the lag model
        self.room_mm = float(m["approach_room_mm"])
        self._settle = False  # the first set-point of an approach stops the drone before it turns
        self.pitch = math.radians(camera_pitch_deg(config))
        self.camera_fwd = camera_offset_fwd_m(config)  # the camera ahead of the centre the approach lands
        self.pad_class = str(m["pad_class"])
        self._target: GroundPoint | None = None
        self._via: GroundPoint | None = None  # a way point round what blocks the line to the pad
        self.heading = 0.0  # rad, clockwise from north: the vehicle's, or the sum of the yaws sent
        self.heading_measured = False
        self.provisional = False  # placed from a cut box: turn to face it, fly once a whole box places it
        self._faced_at: float | None = None  # when a provisional target was first faced
        self._flying: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the last set-point: (north, east m/s, t)
        self._best: tuple[float, float] = (math.inf, 0.0)  # (nearest distance so far, when)
        self.resting_until = -math.inf
        self.last_blocked: str = ""

    @property
    def active(self) -> bool:
        return self._target is not None

    def _body(self, p: GroundPoint | None) -> Target | None:
        if p is None:
            return None
        f, r = to_body(p.north_m, p.east_m, self.heading)
        return Target(f, r, p.seen_at)

    @property
    def target(self) -> Target | None:
        """The pad, body frame, by the latest heading."""
        return self._body(self._target)

    @property
    def via(self) -> Target | None:
        """The way point round what blocks the line to the pad, body frame (None: straight on)."""
        return self._body(self._via)

    def observe_heading(self, heading: float | None) -> None:
        """The vehicle's heading (rad, clockwise from north; ATTITUDE's yaw), or None
        when it has none fresh: the yaws sent are summed instead."""
        self.heading_measured = heading is not None
        if heading is not None:
            self.heading = float(heading)

    def pad_position(self, detections, whole_only: bool = False) -> tuple[float, float] | None:
        """The nearest pad in these detections with a 3D position, body frame;
        with ``whole_only``, of the boxes clear of the image border only."""
        best = self._nearest_pad(detections, whole_only)
        return None if best is None else best[:2]

    def _nearest_pad(self, detections, whole_only: bool) -> tuple[float, float, bool] | None:
        """(forward, right, cut by the border) of the nearest pad, or None."""
        best = None
        for obj in getattr(detections, "objects", None) or []:
            if obj.class_name != self.pad_class or not obj.center_m or float(obj.center_m[2]) <= 0:
                continue
            cut = cut_by_border(obj.bbox, detections)
            if whole_only and cut:
                continue
            f, r = body_position(obj.center_m, self.pitch)
            if best is None or math.hypot(f, r) < math.hypot(best[0], best[1]):
                best = (f, r, cut)
        return best

    def sighting(self, detections, now: float, depth=None, nearest_mm: float | None = None) -> Sighting:
        """Take a new sighting. The first may be a cut box (better than none);
        later ones re-aim the approach only when whole. With ``depth`` (a metric
        ``Depth`` with a profile) the line to the pad must be free: a blocked
        sighting ends an approach and starts none. ``nearest_mm``, the nearest
        adjusted horizontal clearance (the depth corridor's included): under
        ``mission.approach_room_mm`` no approach starts (turning there would
        swing a corner of the frame into what is that near)."""
        nearest = self._nearest_pad(detections, whole_only=self.active)
        pos = None if nearest is None else nearest[:2]
        if pos is None:
            return Sighting.KEPT if self.active and self.pad_position(detections) is not None else Sighting.NONE
        if not self.active and now < self.resting_until:
            return Sighting.RESTING
        if not self.active and nearest_mm is not None and nearest_mm < self.room_mm:
            self.last_blocked = f"a surface {nearest_mm:.0f} mm off, too near to turn"
            return Sighting.BLOCKED
        free = line_free(depth, pos[0], pos[1], self.clear_m)
        via = None
        if free is False:
            via = way_round(depth, pos[0], pos[1])
            if via is None:
                self.last_blocked = (f"the way to the pad ({math.hypot(*pos):.1f} m) is not free in the "
                                     f"depth map, nor a way round")
                self._target = self._via = None
                return Sighting.BLOCKED
        if not self.active:
            self._faced_at = None
        self.provisional = nearest[2]  # re-aiming a flying approach, only a whole box comes here
        self._advance(now)  # the set-point flying now carries the new sighting on from here
        # The camera sees (and the depth map checks the line) from where it sits; the
        # drone's centre, which lands, is camera_fwd behind it.
        c = self.camera_fwd
        self._via = None if via is None else GroundPoint(*to_ground(via[0] + c, via[1], self.heading), now)
        if self._target is None:
            self._best = (math.inf, now)
            self._settle = True
        self._target = GroundPoint(*to_ground(pos[0] + c, pos[1], self.heading), now)
        return Sighting.PLACED

    def _advance(self, now: float) -> None:
        """Carry the target by the last set-point's velocity since it was sent (or
        since the last sighting)."""
        vn, ve, since = self._flying
        dt = max(0.0, min(now - since, 3.0))  # ArduCopter stops 3 s after the last set-point
        (dn, de), self._velocity = lagged_travel((vn, ve), self._velocity, dt, self.lag_s)
        for p in (self._target, self._via):
            if p is not None:
                p.north_m -= dn
                p.east_m -= de
        self._flying = (vn, ve, now)

    def stop_point(self) -> Target | None:
        """The target as it will be once the drone has stopped from its speed now
        (it drifts ``approach_lag_s`` × its velocity on)."""
        t = self._target
        if t is None:
            return None
        vn, ve = self._velocity
        return self._body(GroundPoint(t.north_m - vn * self.lag_s, t.east_m - ve * self.lag_s, t.seen_at))

    def sent(self, vx: float, vy: float, yaw: float, now: float) -> None:
        """A set-point went to the vehicle (any source): carry the target by the one
        before it; this one flies along the heading at its receipt. Without a
        measured heading, its yaw (+ right) is taken as turned."""
        self._advance(now)
        vn, ve = to_ground(vx, vy, self.heading)
        self._flying = (vn, ve, now)
        if not self.heading_measured:
            self.heading = wrap_pi(self.heading + yaw)

    def give_up(self, now: float) -> None:
        self._target = self._via = None
        self.resting_until = now + self.stall_s

    def stalled(self, now: float) -> bool:
        """No PROGRESS_M nearer within ``approach_stall_s`` (0: never)."""
        if self._target is None or self.stall_s <= 0:
            return False
        d = self.target.distance_m
        best, since = self._best
        if d <= best - PROGRESS_M or best == math.inf:
            self._best = (d, now)
            return False
        return now - since > self.stall_s

    def command(self, now: float) -> tuple[float, float, float] | None:
        """(vx, vy, yaw) toward the pad, or None when it is time to land."""
        self._advance(now)
        t = self.target
        if t is None:
            return None
        if self.stop_point().distance_m <= self.land_within_m:
            return None
        if self._settle:
            self._settle = False
            return 0.0, 0.0, 0.0
        if self.provisional:
            turn = self._turn_toward(t)
            if turn is not None:
                return turn
            if self._faced_at is None:
                self._faced_at = now
            if now - self._faced_at < CONFIRM_WAIT_S:
                return 0.0, 0.0, 0.0  # faced: the next frames see it whole, or it is too near to
            self.provisional = False
        via = self.via
        if via is not None and via.distance_m <= max(self.land_within_m, VIA_REACHED_M):
            self._via = via = None  # reached: on to the pad (the next sighting checks its line again)
        if via is not None:
            t = via
        turn = self._turn_toward(t)
        if turn is not None:
            return turn
        d = t.distance_m
        return self.speed * t.forward_m / d, self.speed * t.right_m / d, t.bearing_rad

    def _turn_toward(self, t: Target) -> tuple[float, float, float] | None:
        """A turn in place toward ``t`` (at most ``approach_turn_rad``) while it lies
        beyond ``approach_face_deg`` off the heading; None once it is faced."""
        b = t.bearing_rad
        if abs(b) <= self.face_rad:
            return None
        return 0.0, 0.0, max(-self.turn_rad, min(self.turn_rad, b))
