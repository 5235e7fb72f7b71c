"""The protective shield (paper: Protective Shield via ToF Sensor; docs/architecture.md §8).

Layer 1 subtracts a fixed offset per side from every ToF reading before any
policy sees it, so a clearance of 0 means "at the edge of the envelope", not
"touching". Layer 2 is the reflex: when any adjusted reading is at or below
``shield.reflex_mm`` the drone moves away from that side. The paper left layer
2 to the LLM's instructions; here it is also deterministic code that runs on
every sensors message and overrides any decision, so it never waits for a model.
Layer 3 is the slow zone: a decision's velocity toward a side whose adjusted
reading is under ``shield.slow_mm`` shrinks to nothing at ``reflex_mm``, so no
policy flies into a wall and leaves it to the reflex (ArduPilot's simple
avoidance does the same inside the flight controller). It is applied when a
decision is sent: between two decisions the drone travels at most
``limits.vxy / decision_hz`` (250 mm by default), less than the zone is deep,
so the ramp stops it short of the reflex distance. The depth map's corridor
ahead (perception/corridor.py) counts as the front when nearer; when it is a
jamb beside the beam (the beam looks through the doorway), a decision flying
forward also slides away from it at ``JAMB_SLIDE_SPEED``, so the frame threads
the doorway instead of meeting its edge. The corridor is re-checked at every
sensors and depth message while a decision flies (the orchestrator's
``_govern``), not only when it is sent: flying at 0.5 m/s at a jamb 0.4 m off,
one check a decision came too late. Last, the points the near memory keeps
beside the frame, out of the camera's view (decide/near_memory.py), slow the
velocity toward each of them and cut a turn that would sweep a corner into
one (``slow_near_points``).

Sides are the ToF names of the sensors message (front, back, right, left, up,
down); the body frame is vx forward, vy right, vz up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..link.codec import TOF_MIN_MM
from ..messages import TOF_SIDES, Tof

# Unit vector (vx, vy, vz) pointing from the drone toward each side.
SIDE_DIRECTION: dict[str, tuple[float, float, float]] = {
    "front": (1.0, 0.0, 0.0),
    "back": (-1.0, 0.0, 0.0),
    "right": (0.0, 1.0, 0.0),
    "left": (0.0, -1.0, 0.0),
    "up": (0.0, 0.0, 1.0),
    "down": (0.0, 0.0, -1.0),
}
OPPOSITE = {"front": "back", "back": "front", "right": "left", "left": "right", "up": "down", "down": "up"}
HORIZONTAL = ("front", "back", "right", "left")
JAMB_SLIDE_SPEED = 0.15  # m/s across, away from a jamb beside the front beam (75 mm a decision at 2 Hz)


def adjust(tof: Tof, offsets_mm: dict[str, int]) -> dict[str, int | None]:
    """Layer 1: readings minus the side's offset, floored at 0; None stays None
    (no valid reading is not the same as "far away").

    A reading below the sensor's minimum range (``codec.TOF_MIN_MM``; the link
    delivers it as 0) means "too close" and is 0 whatever the side's offset, so
    a drone pressed against a wall triggers the reflex instead of seeing free space.
    """
    out: dict[str, int | None] = {}
    for side in TOF_SIDES:
        raw = getattr(tof, side)
        if raw is None:
            out[side] = None
        elif int(raw) < TOF_MIN_MM:
            out[side] = 0
        else:
            out[side] = max(0, int(raw) - int(offsets_mm.get(side, 0)))
    return out


def centring_vz(adjusted: dict[str, int | None], deadband_mm: float, vz_max: float,
                gain_per_mm: float = 0.001) -> float:
    """Vertical centring (up ≈ bottom): climb when there is more room above than
    below, descend otherwise; nothing inside the deadband or without both readings."""
    up, down = adjusted.get("up"), adjusted.get("down")
    if up is None or down is None:
        return 0.0
    diff = (up - down) / 2.0
    if abs(up - down) <= deadband_mm:
        return 0.0
    return max(-vz_max, min(vz_max, gain_per_mm * diff))


@dataclass
class Reflex:
    vx: float
    vy: float
    vz: float
    sides: list[str]  # the sides at or inside the reflex distance
    reason: str


def reflex(adjusted: dict[str, int | None], reflex_mm: float, speed: float, vz_max: float,
           deadband_mm: float = 300.0) -> Reflex | None:
    """Layer 2. None when no side is at or below ``reflex_mm``.

    Per axis: one side tight -> move away from it; both sides tight -> move
    toward the roomier one (away from the nearer). If the horizontal result
    cancels out (e.g. tight front and back with equal readings), move toward the
    side with the greatest horizontal clearance. Vertically the drone moves away
    from a tight ceiling or floor, and otherwise keeps centring (up ≈ bottom).
    """
    tight = [s for s in TOF_SIDES if adjusted.get(s) is not None and adjusted[s] <= reflex_mm]
    if not tight:
        return None
    v = [0.0, 0.0, 0.0]
    for a, b in (("front", "back"), ("right", "left"), ("up", "down")):
        ta, tb = a in tight, b in tight
        if ta and tb:
            ra, rb = adjusted[a], adjusted[b]
            if ra == rb:
                continue
            away_from = a if ra < rb else b
        elif ta:
            away_from = a
        elif tb:
            away_from = b
        else:
            continue
        d = SIDE_DIRECTION[OPPOSITE[away_from]]
        for i in range(3):
            v[i] += d[i]
    if v[0] == 0.0 and v[1] == 0.0 and any(s in HORIZONTAL for s in tight):
        candidates = [(adjusted[s], s) for s in HORIZONTAL if adjusted.get(s) is not None and s not in tight]
        if candidates:
            best = max(candidates)[1]
            d = SIDE_DIRECTION[best]
            v[0], v[1] = d[0], d[1]
    norm = (v[0] ** 2 + v[1] ** 2) ** 0.5
    vx = speed * v[0] / norm if norm else 0.0
    vy = speed * v[1] / norm if norm else 0.0
    if v[2]:
        vz = min(speed, vz_max) * (1.0 if v[2] > 0 else -1.0)
    else:
        vz = centring_vz(adjusted, deadband_mm, vz_max)
    reason = "reflex: " + ", ".join(f"{s} {adjusted[s]} mm" for s in tight) + f" <= {reflex_mm:g} mm"
    return Reflex(vx=vx, vy=vy, vz=vz, sides=tight, reason=reason)


def slow_near(vx: float, vy: float, vz: float, adjusted: dict[str, int | None], reflex_mm: float,
              slow_mm: float) -> tuple[float, float, float, list[str]]:
    """Layer 3. Scale the velocity component toward each side whose adjusted
    reading ``c`` is under ``slow_mm`` by ``(c - reflex_mm) / (slow_mm - reflex_mm)``
    (0 at or inside the reflex distance); the component away from a side, and
    every component when ``slow_mm <= reflex_mm``, is left alone. Returns the
    velocity and the sides that slowed it."""
    v = [vx, vy, vz]
    slowed: list[str] = []
    if slow_mm <= reflex_mm:
        return vx, vy, vz, slowed
    for side in TOF_SIDES:
        c = adjusted.get(side)
        if c is None or c >= slow_mm:
            continue
        d = SIDE_DIRECTION[side]
        axis = next(i for i in range(3) if d[i])
        if v[axis] * d[axis] <= 0:
            continue  # moving away from it, or not at all
        v[axis] *= max(0.0, (c - reflex_mm) / (slow_mm - reflex_mm))
        slowed.append(side)
    return v[0], v[1], v[2], slowed


def slide_from_jamb(vy: float, ahead: tuple[int, int], adjusted: dict[str, int | None],
                    slow_mm: float) -> tuple[float, str] | None:
    """A jamb ``ahead`` (adjusted mm, right mm: the side of the frame that would meet
    it): the sideways speed away from it, and its side's name, or None when that
    side has no room (under ``slow_mm``) or the decision already moves away faster."""
    away = "left" if ahead[1] >= 0 else "right"
    room = adjusted.get(away)
    if room is not None and room < slow_mm:
        return None
    want = -JAMB_SLIDE_SPEED if away == "left" else JAMB_SLIDE_SPEED
    if vy * want > 0 and abs(vy) >= abs(want):
        return None
    return want, away


def box_gap(forward_m: float, right_m: float, half_m: float) -> tuple[float, float, float]:
    """The distance (m) from a square frame of half side ``half_m`` to a point in the
    body frame, and the unit direction (forward, right) from the frame's nearest
    point toward it (from the centre for a point inside: gap 0)."""
    df = max(abs(forward_m) - half_m, 0.0) * math.copysign(1.0, forward_m)
    dr = max(abs(right_m) - half_m, 0.0) * math.copysign(1.0, right_m)
    gap = math.hypot(df, dr)
    if gap > 0:
        return gap, df / gap, dr / gap
    norm = math.hypot(forward_m, right_m) or 1.0
    return 0.0, forward_m / norm, right_m / norm


def turned(forward_m: float, right_m: float, yaw: float) -> tuple[float, float]:
    """A ground point's body coordinates after the drone turns by ``yaw`` (rad, + right)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return forward_m * c + right_m * s, right_m * c - forward_m * s


@dataclass
class NearSlowing:
    vx: float
    vy: float
    yaw: float
    nearest_mm: int | None  # the nearest point's adjusted gap that slowed the velocity, or None
    turn_cut: bool  # the turn was shortened, so that no corner sweeps into a point
    nearest_right_m: float = 0.0  # ... and how far right of the axis it lies (the side to slide from)
    # The turn refused whole: the unit direction (forward, right) away from the point
    # its corner would sweep into, the way to make room for it. None otherwise.
    away: tuple[float, float] | None = None


SWEEP_RAD = 0.5  # the part of a turn checked: the next decision comes before more is flown
SWEEP_STEPS = 5


def slow_near_points(vx: float, vy: float, yaw: float, points: list[tuple[float, float]], half_m: float,
                     margin_mm: float, reflex_mm: float, slow_mm: float) -> NearSlowing:
    """Layer 3 against points kept near the frame (decide/near_memory.py): the
    slow zone of the ToF sides, measured from the frame's edge to each point
    (``margin_mm`` less, so it reads as an adjusted ToF reading: the sides'
    offset less half the frame) in the direction of that point, so a jamb at
    the front corner slows the velocity toward the corner and leaves the rest:
    the frame slides past it; points behind the centre count too, for a
    sideways or backward velocity. A turn that would sweep a corner of the frame
    within ``reflex_mm`` of a point ahead of the centre, nearer than it is, is
    shortened to what keeps it out (halving, down to none)."""
    if slow_mm <= reflex_mm or not points:
        return NearSlowing(vx, vy, yaw, None, False)
    reach = half_m * math.sqrt(2.0) + (slow_mm + margin_mm) / 1000.0
    near = []
    for f, r in points:
        if abs(f) > reach or abs(r) > reach:
            continue
        gap, nf, nr = box_gap(f, r, half_m)
        d = gap * 1000.0 - margin_mm
        if d < slow_mm:
            near.append((d, nf, nr, f, r))
    near.sort()
    # Behind the centre a point still slows the velocity toward it: a sideways answer
    # carried the frame into a jamb just behind the side beam's narrow cone (seed 8, the
    # living room's door). Only the points ahead cut a turn: those behind are the oldest,
    # placed by dead reckoning the longest, and a stale one would pin the drone in a doorway.
    ahead = [p for p in near if p[3] >= 0]
    slowed_by, slowed_right = None, 0.0
    vx0, vy0 = vx, vy
    for d, nf, nr, _, r in near:
        # Each point caps the speed toward it at its share of the decision's own: a wall
        # seen as fifty points slows the drone as one point does, not fifty times over.
        allowed = max(0.0, (d - reflex_mm) / (slow_mm - reflex_mm)) * max(0.0, vx0 * nf + vy0 * nr)
        toward = vx * nf + vy * nr
        if toward <= allowed:
            continue
        vx -= (toward - allowed) * nf
        vy -= (toward - allowed) * nr
        if slowed_by is None:
            slowed_by, slowed_right = int(round(d)), r
    cut, away = False, None
    if yaw and ahead:
        sweep = max(-SWEEP_RAD, min(SWEEP_RAD, yaw))
        for share in (1.0, 0.5, 0.25):
            blocker = _turn_blocker(sweep * share, ahead, half_m, margin_mm, reflex_mm)
            if blocker is None:
                break
        else:  # not even a quarter of it: none, and the way from what blocks it
            share, away = 0.0, (-blocker[1], -blocker[2])
        if share < 1.0:
            yaw, cut = sweep * share, True
    return NearSlowing(vx, vy, yaw, slowed_by, cut, slowed_right, away)


def _turn_blocker(yaw: float, near, half_m: float, margin_mm: float, reflex_mm: float):
    """The first of the ``near`` points that turning by ``yaw`` would bring within the
    reflex distance of a corner, and nearer than it is now; None when none would."""
    for point in near:
        d0, _, _, f, r = point
        for i in range(1, SWEEP_STEPS + 1):
            tf, tr = turned(f, r, yaw * i / SWEEP_STEPS)
            d = box_gap(tf, tr, half_m)[0] * 1000.0 - margin_mm
            if d < reflex_mm and d < d0 - 1.0:
                return point
    return None
