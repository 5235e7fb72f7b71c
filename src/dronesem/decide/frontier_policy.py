"""The frontier policy: fly to the nearest place not yet seen (``orchestrator.policy: frontier``).

Frontier exploration (Yamauchi 1997) on the map of decide/frontier_map.py: each
decision plans the cheapest path to the nearest frontier and flies toward a
point on it, turning first when that point is off to the side, so the camera
(and the map's main source, the depth scan) looks where the drone goes. The
shield, the reflex and the near memory act on its commands as on the rule
policy's; the pad approach takes over when the pad is seen, as with any policy.

- **The aim point** is the farthest point of the path within ``LOOKAHEAD_M``
  that a straight line reaches keeping ``AIM_CLEAR_M`` from every surface, so
  the drone cuts across a room instead of stepping cell by cell, but not
  past a doorway's jamb.
- **Speed** falls with the front clearance as the rule policy's does
  (``rule_stop_mm`` to ``rule_slow_mm``) down to ``CREEP`` of the limit, and is
  ``rule_door_speed`` at most when a side is nearer than ``rule_stop_mm`` (a
  doorway: its frame is unseen); the shield's slow zone does the rest.
- **Giving up.** When the path to the frontier has not shortened by
  ``PROGRESS_M`` in ``frontier_give_up_s`` of flight, or the frontier is still
  unseen once the drone is there and faces it, it is masked and the next one
  chosen; it is masked for ``GIVE_UP_FOR_S``. With none reachable at
  ``frontier_clearance_mm``, the plan is made again at ``TIGHT_M``.
- **No position, or nothing left to explore:** ``decide`` returns None and the
  orchestrator asks the rule policy (its reason says why).
- **The way, for the LLM** (``llm.memory: frontier``): after each decision
  ``way`` says in a few words where it leads, J_k's ``way`` line: whether it
  turns in place first or flies on, the side, the degrees off the heading (to
  5°) and the decimetres to the aim point (``turn right 40 12``, ``fly left 10
  9``), ``look right 30`` while it faces a frontier it has reached, ``none``
  without a plan. The verb is the 35° rule's outcome, which a small model
  would otherwise have to learn from the rounded degrees.
"""

from __future__ import annotations

import math

from . import shield
from .frontier_map import FrontierMap, Plan
from .near_memory import BEAM_BEARING_RAD
from .pad_approach import to_body
from .rule_policy import RuleDecision

LOOKAHEAD_M = 1.2  # the aim point is at most this far along the path ...
AIM_CLEAR_M = 0.4  # ... on a straight line this far from every surface: a shortcut past a jamb at the
# path's 250 mm had the side beam inside its offset (seed 17); a 0.9 m door's middle is 0.45 m from each jamb
FACE_RAD = math.radians(35.0)  # an aim point farther off the heading than this: turn in place first
TURN_STEP_RAD = 0.6  # at most this much heading change per decision while turning in place
STEER_RAD = 0.3  # ... and while flying on
ARRIVED_M = 0.25  # a path shorter than this: the drone is where it sees the frontier from
LOOKED_RAD = math.radians(20.0)  # ... and has looked at it once it faces it this nearly
MAX_LOOKED = 5  # frontiers given up so within one decision at most
PROGRESS_M = 0.3  # the path must shorten this much ...
GIVE_UP_RADIUS_M = 0.6  # ... or the frontier cells this close to its end are masked
SOFT_M = 0.7  # a path step nearer a surface than this costs more (the middle of a doorway is cheapest)
SIDE_GAIN = 0.4  # m/s of sideways correction per m the aim point is off the heading, ...
SIDE_MAX = 0.15  # ... at most
CREEP = 0.2  # the least share of the speed limit the front leaves
TIGHT_M = 0.2  # the clearance a plan falls back to (the frame's half side and 4 cm)
GIVE_UP_FOR_S = 60.0  # a given-up frontier is masked this long (of deciding): seen from elsewhere, it may open
BEAM_PERIOD_S = 0.1  # the beams go into the map at most this often


def way_text(bearing_rad: float) -> str:
    """A bearing as J_k's way says it: ``ahead 0``, ``right 40``, ``left 15`` (to 5°)."""
    deg = 5 * round(math.degrees(bearing_rad) / 5)
    return "ahead 0" if deg == 0 else f"{'right' if deg > 0 else 'left'} {abs(deg)}"


class FrontierPolicy:
    def __init__(self, config: dict):
        self.config = config
        self.map = FrontierMap()
        self.plan: Plan | None = None
        self._best: float = math.inf  # the shortest path to the current frontier so far
        self._best_at: float = 0.0  # flight time when it was reached
        self._target: tuple[float, float] | None = None
        self._flight_s = 0.0  # time spent deciding (the give-up clock does not run while others fly)
        self._last_now: float | None = None
        self.given_up = 0
        self._beams_at = -math.inf
        self.way = "none"  # where the last decision led, for J_k (llm.memory: frontier)

    def info(self) -> dict:
        """For the status API: how much is mapped, what the plan is, what was given up."""
        plan = self.plan
        # Plain floats: the heartbeat carries it as msgpack, which takes no numpy scalars.
        return {"explored_m2": round(float(self.map.explored_m2()), 1), "given_up": int(self.given_up),
                "plan_m": None if plan is None else round(float(plan.length_m), 2),
                "frontier": None if plan is None else [round(float(v), 2) for v in plan.frontier]}

    # --- what the map is filled with -------------------------------------------------------------
    def observe_scan(self, pose, scan_mm: list, bearings_deg: list[float], camera_fwd_m: float) -> None:
        if pose is not None and scan_mm:
            self.map.observe_scan(pose, scan_mm, bearings_deg, camera_fwd_m)

    def observe_beams(self, now: float, pose, raw_mm: dict, far=()) -> None:
        """The horizontal beams at most every BEAM_PERIOD_S (they come at 100 Hz)."""
        if pose is not None and now - self._beams_at >= BEAM_PERIOD_S:
            self._beams_at = now
            self.map.observe_beams(pose, raw_mm, BEAM_BEARING_RAD, far)
            self.map.mark_body(pose[0], pose[1])

    # --- the decision ----------------------------------------------------------------------------
    def decide(self, now: float, pose, adjusted: dict[str, int | None], config: dict | None = None,
               _looked: int = 0) -> tuple[RuleDecision | None, str]:
        """A decision toward the nearest frontier, or (None, why) when there is none to fly to."""
        cfg = config or self.config
        oc, lim = cfg["orchestrator"], cfg["limits"]
        self.way = "none"
        if pose is None:
            return None, "frontier: no local position from the flight controller"
        if self._last_now is not None:
            self._flight_s += min(max(now - self._last_now, 0.0), 1.0)
        self._last_now = now
        north, east, heading = pose
        self.map.mark_body(north, east)
        vz = shield.centring_vz(adjusted, float(oc["centre_deadband_mm"]), float(lim["vz"]))
        clearance = float(oc["frontier_clearance_mm"]) / 1000.0
        plan = self._plan(north, east, clearance)
        plan = self._check_progress(plan, north, east, clearance, float(oc["frontier_give_up_s"]))
        self.plan = plan
        if plan is None:
            return None, f"frontier: nothing left to explore ({self.map.explored_m2():.0f} m² seen)"
        if plan.length_m < ARRIVED_M:
            # There: look at the frontier. Still unseen once the camera faces it, it cannot
            # be seen from here (beyond the scan's band, round a corner): give it up.
            fwd, right = to_body(plan.frontier[0] - north, plan.frontier[1] - east, heading)
            bearing = math.atan2(right, fwd)
            if abs(bearing) <= LOOKED_RAD and _looked < MAX_LOOKED:
                self._give_up(plan)
                return self.decide(now, pose, adjusted, cfg, _looked + 1)
            yaw = max(-TURN_STEP_RAD, min(TURN_STEP_RAD, bearing))
            self.way = "look " + way_text(bearing)
            return RuleDecision(0.0, 0.0, vz, yaw, f"frontier: looking at the unexplored edge "
                                f"{math.degrees(bearing):+.0f}° ({plan.frontier_cells} cells)", target="front"), ""
        aim = self._aim(plan, (north, east))
        fwd, right = to_body(aim[0] - north, aim[1] - east, heading)
        bearing = math.atan2(right, fwd)
        dist = math.hypot(fwd, right)
        yaw_max = float(lim["yaw"])
        way = f"{way_text(bearing)} {max(0, round(dist * 10))}"
        self.way = "fly " + way
        where = (f"frontier {plan.length_m:.1f} m away ({plan.frontier_cells} cells), aim {dist:.1f} m "
                 f"at {math.degrees(bearing):+.0f}°")
        if abs(bearing) > FACE_RAD or dist < 0.05:
            self.way = "turn " + way
            yaw = max(-TURN_STEP_RAD, min(TURN_STEP_RAD, bearing))
            return RuleDecision(0.0, 0.0, vz, max(-yaw_max, min(yaw_max, yaw)),
                                f"frontier: turning to face the way ({where})", target="front"), ""
        vx = min(self._speed(adjusted, oc, lim), 0.5 * dist + 0.1) * math.cos(bearing)
        vy = max(-SIDE_MAX, min(SIDE_MAX, SIDE_GAIN * right)) if vx > 0 else 0.0
        yaw = max(-STEER_RAD, min(STEER_RAD, bearing))
        return RuleDecision(vx, vy, vz, yaw, f"frontier: flying to the unexplored ({where})", target="front"), ""

    def _plan(self, north: float, east: float, clearance: float) -> Plan | None:
        """The plan keeping the clearance from every cell any range ended in; else from the
        surfaces only (a doorway one wrong range of the depth network narrowed); else at
        TIGHT_M (a doorway the map draws a cell narrower than it is). Wary first: with the
        network, a jamb seen once was only unsure, and a path past it met it (seed 2)."""
        soft = max(SOFT_M, clearance + 0.1)
        for c, wary in ((clearance, True), (clearance, False), (min(clearance, TIGHT_M), False)):
            plan = self.map.plan(north, east, c, soft, self._flight_s, wary=wary)
            if plan is not None:
                return plan
        return None

    def _speed(self, adjusted: dict[str, int | None], oc: dict, lim: dict) -> float:
        stop, slow = float(oc["rule_stop_mm"]), float(oc["rule_slow_mm"])
        vmax = float(lim["vxy"])
        front = adjusted.get("front")
        # Never 0 by the front alone: the path is clear on the map, and the shield's slow
        # zone takes the last shield.slow_mm to 0 (the front beam's cone meets a doorway's
        # jamb while the way through is open: stopping there held the drone 16 s).
        f = 1.0 if front is None else max(CREEP, min(1.0, (front - stop) / max(slow - stop, 1.0)))
        v = vmax * f
        if any(c is not None and c < stop for c in (adjusted.get("left"), adjusted.get("right"))):
            v = min(v, float(oc["rule_door_speed"]))
        return v

    def _aim(self, plan: Plan, here: tuple[float, float]) -> tuple[float, float]:
        """The farthest path point within LOOKAHEAD_M that a straight line reaches keeping
        AIM_CLEAR_M from every surface; else the path's next point."""
        best = plan.path[min(1, len(plan.path) - 1)]
        for p in plan.path[1:]:
            if math.dist(p, here) > LOOKAHEAD_M:
                break
            if self.map.line_passable(here, p, AIM_CLEAR_M):
                best = p
        return best

    def _give_up(self, plan: Plan) -> None:
        """Mask the plan's frontier for GIVE_UP_FOR_S; the next plan picks another."""
        self.map.give_up(plan.frontier[0], plan.frontier[1], GIVE_UP_RADIUS_M, self._flight_s + GIVE_UP_FOR_S)
        self.given_up += 1
        self._target = None

    def _check_progress(self, plan: Plan | None, north: float, east: float, clearance: float,
                        give_up_s: float) -> Plan | None:
        """Give the frontier up after ``give_up_s`` without PROGRESS_M of progress; plan again."""
        for _ in range(5):
            if plan is None:
                self._target = None
                return None
            same = self._target is not None and math.dist(plan.target, self._target) < 2 * GIVE_UP_RADIUS_M
            if not same or plan.length_m < self._best - PROGRESS_M:
                if not same:
                    self._target = plan.target
                self._best, self._best_at = plan.length_m, self._flight_s
                return plan
            if give_up_s <= 0 or self._flight_s - self._best_at < give_up_s:
                return plan
            self._give_up(plan)
            plan = self._plan(north, east, clearance)
        return plan
