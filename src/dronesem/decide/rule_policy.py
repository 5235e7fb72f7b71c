"""The rule policy: the paper's navigation logic as plain code, plus exploration.

Used when the LLM is late or its output invalid (source "fallback"), and on its
own with ``orchestrator.policy: rule``. It follows the instructions the paper
gave its LLM: head for the greatest clearance (yawing toward it so the camera
looks where the drone goes), keep vertical centring (up ≈ bottom), and slow
down near objects. Detections count as obstacles: an object in the corridor
ahead shortens the front clearance to the distance of its near face, so a clear
ToF beam past a table does not mean the way is free; but not one whose top lies
``rule_fly_over_mm`` below the camera's level, which the drone flies over (a bed
seen through a doorway had blocked the door, and the drone circled the room).

Greatest clearance alone circles in the first room (the front ToF only sees
ahead, and a doorway shows up as no reading at all: beyond range). To explore a
house of connected rooms the policy also follows walls: it keeps the nearer
wall (the right one on a tie) at ``rule_wall_mm``, turns toward the roomier
side when the way ahead is blocked (and keeps turning that way until it opens),
and when the followed side's clearance jumps (a doorway or the end of the
wall) it flies past the edge, turns into the opening and goes through. When the
front sees far (its cone fits through an opening) it flies straight at it.

It is a state machine over :class:`Mode` (seek, follow, pass, turn_in, enter,
turn): each state is a method of :class:`RulePolicy` that returns the decision
and the next state. The state is a few fields of the policy, updated once per
decision: no clock, no randomness, so the same readings give the same decisions.

On the paper's worked example (left 1243, right 1911, front 3592 mm, a table
2 m and a sofa 3.6 m ahead) the policy agrees with the paper's label on the
translation (no forward motion, sideways to the right, no climb) but not on the
yaw, on purpose: the paper labels a slight counter-clockwise turn (-8.02 deg,
-0.14 rad), which it explains by the room's layout, something the clearances do
not show. The policy yaws toward the side it moves to (+``rule_turn_rad``): the
paper's own instruction ("yaw toward the free side before advancing"), and what
its turn state needs, since only a rotation brings the front ToF to bear on the
roomier side and tells when the way ahead is open. The LLM's prompt example
keeps the paper's label (decide/llm/prompt.py).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from ..link import codec
from ..messages import DetectedObject
from ..perception import corridor
from ..perception.calibration import camera_pitch_deg
from . import shield
from .structured_input import bearing_deg, object_distance_m


@dataclass
class RuleDecision:
    vx: float
    vy: float
    vz: float
    yaw: float
    reason: str
    target: str | None = None


def below_flight_level(obj: DetectedObject, pitch_rad: float, margin_m: float) -> bool:
    """Whether the object's top lies more than ``margin_m`` below the camera's level: the
    drone flies over it (a bed or a table beyond a doorway, at the drone's 1-1.3 m). Its
    3D box is in the camera's frame (y down), tilted down by ``pitch_rad``; the height
    below the camera of the box's centre (``corridor.level_point``), less half the
    box's height. An object without a box is not below."""
    if margin_m <= 0 or len(obj.center_m) != 3 or len(obj.dims_m) != 3:
        return False
    x, y, z = obj.center_m
    h = obj.dims_m[0]
    if not all(math.isfinite(v) for v in (x, y, z, h)) or z <= 0 or h <= 0:
        return False
    _, _, down = corridor.level_point(x, y, z, pitch_rad)
    return down - h / 2.0 > margin_m


def front_clearance_with_objects(
    front_mm: int | None, objects: list[DetectedObject], offset_mm: float, corridor_deg: float,
    pitch_rad: float = 0.0, fly_over_m: float = 0.0,
) -> tuple[int | None, DetectedObject | None]:
    """Front clearance limited by the nearest object in the corridor ahead, objects the
    drone flies over (``below_flight_level`` with ``fly_over_m``; 0: none) left out."""
    best, blocker = front_mm, None
    for o in objects:
        d = object_distance_m(o)
        b = bearing_deg(o)
        if d is None or b is None or abs(b) > corridor_deg or below_flight_level(o, pitch_rad, fly_over_m):
            continue
        # A box placed by its floor contact is at its near face already; one placed at the
        # region depth has its centre there, so half its length comes off.
        depth = o.dims_m[2] if len(o.dims_m) == 3 and math.isfinite(o.dims_m[2]) else 0.0
        if o.placed_by == "floor":
            depth = 0.0
        near_mm = max(0, int((d - depth / 2.0) * 1000 - offset_mm))
        if best is None or near_mm < best:
            best, blocker = near_mm, o
    return best, blocker


class Mode(enum.StrEnum):
    """The policy's states. Each is a method of RulePolicy that returns this
    decision and the next state; a state may also hand over to the next one
    within the same decision (it returns no decision then)."""

    SEEK = "seek"  # no wall within reach: fly where the front is clear
    FOLLOW = "follow"  # keep the followed wall at rule_wall_mm
    PASS = "pass"  # the followed wall ended: fly past the edge of the opening
    TURN_IN = "turn_in"  # turn in place into the opening
    ENTER = "enter"  # go through the opening, centring between its jambs
    TURN = "turn"  # the way ahead is blocked: turn toward the roomier side until it opens


@dataclass
class _State:
    mode: Mode = Mode.SEEK
    turn_sign: float = 0.0  # +1 right, -1 left while turning in place
    steps: int = 0  # decisions spent in the current mode
    travelled_mm: float = 0.0  # forward distance commanded in the current mode
    last_valid: dict[str, int] = field(default_factory=dict)  # newest valid reading per side
    side: str = "right"  # the wall followed: right (right-hand rule) or left
    prev_side: int | None = None  # its clearance at the last decision
    prev_v: tuple[float, float] = (0.0, 0.0)  # the last decision's vx, vy
    slides: int = 0  # decisions spent sliding away from a jamb beside the beam


@dataclass
class _Inputs:
    """One decision's view of the readings, shared by the states it visits."""

    known: dict[str, int]  # horizontal clearances (mm) with a value; front shortened by objects ahead
    front: int | None
    left: int | None
    right: int | None
    blocked: bool  # the way ahead is blocked (by a wall, or an object)
    blocker: DetectedObject | None  # the object that shortened the front, if one did
    # (adjusted forward, right) mm of the depth map's corridor when it is nearer than
    # rule_stop_mm and the front: a surface beside the beam that the frame would meet
    jamb: tuple[int, int] | None
    note: str  # what shortened the front, for the reason
    vz: float  # vertical centring
    wall_c: int | None  # the followed side's clearance when the decision began
    prev_c: int | None  # ... at the last decision
    # limits and settings
    vmax: float
    yaw_max: float
    stop: float
    slow: float
    turn: float
    wall: float
    block: float
    period: float

    def speed_for(self, c: float) -> float:
        f = max(0.0, min(1.0, (c - self.stop) / max(self.slow - self.stop, 1.0)))
        # Slow down near objects: the nearest horizontal clearance caps the speed too
        # (a wall at the following distance does not).
        nearest = min(v for s, v in self.known.items() if s != "back")
        if nearest < self.stop / 2:
            return 0.0  # a corner of the frame could touch: only slide away
        return self.vmax * f * max(0.3, min(1.0, (nearest - self.stop) / max(self.wall - self.stop, 1.0)))


_SIGN_OF = {"right": 1.0, "left": -1.0}
OPPOSITE_SIDE = {"right": "left", "left": "right"}
SLIDE_SPEED = shield.JAMB_SLIDE_SPEED  # m/s across, away from a jamb beside the beam
SLIDE_STEPS = 6  # decisions of sliding before it turns instead (the corridor is 400 mm wide)
NARROW_CREEP_SPEED = 0.1  # m/s on through a narrow passage whose jambs are both within rule_stop_mm / 2


class RulePolicy:
    """Greatest clearance plus wall following: a state machine over :class:`Mode`.

    ``decide`` reads the clearances once (``_inputs``), switches to ``TURN``
    from any other state when the way ahead is blocked, then runs the current
    state's method. A method returns ``(decision, next_mode)``; with no decision
    it hands over to ``next_mode`` within the same decision (TURN to FOLLOW or
    SEEK once the front opens, FOLLOW to PASS at the end of the wall, PASS to
    SEEK when it cannot fly on, TURN_IN to ENTER). Entering a new state resets
    its step and distance counters."""

    def __init__(self, config: dict):
        self.config = config
        self.state = _State()
        self._states = {
            Mode.SEEK: self._seek,
            Mode.FOLLOW: self._follow,
            Mode.PASS: self._pass,
            Mode.TURN_IN: self._turn_in,
            Mode.ENTER: self._enter_opening,
            Mode.TURN: self._turn,
        }

    def reset(self) -> None:
        self.state = _State()

    def memory(self) -> str:
        """The exploration state in a few words, for J_k's ``mode`` line (``llm.memory: rule``):
        the state the next decision starts from, with the side it concerns."""
        st = self.state
        if st.mode is Mode.TURN:
            return f"turn {'right' if st.turn_sign > 0 else 'left'}"
        if st.mode in (Mode.FOLLOW, Mode.PASS):
            return f"{st.mode.value} {st.side}"
        if st.mode is Mode.TURN_IN:
            return f"turn in {st.side}"
        return st.mode.value

    # --- inputs ---------------------------------------------------------------------------------
    def _clearances(self, adjusted: dict[str, int | None], offsets: dict) -> dict[str, int | None]:
        """Horizontal clearances; a missing reading counts as far when the side's
        last valid reading was not close (a ToF returns nothing beyond its range,
        e.g. through a doorway) and as blocked when it was (nothing inside its
        minimum range either, and the reflex keeps it well outside that). Without
        any valid horizontal reading all stay None."""
        st, oc = self.state, self.config["orchestrator"]
        out = {s: adjusted.get(s) for s in shield.HORIZONTAL}
        if all(v is None for v in out.values()):
            return out
        for s, v in out.items():
            if v is not None:
                st.last_valid[s] = v
                continue
            last = st.last_valid.get(s)
            far = codec.TOF_MAX_MM - int(offsets.get(s, 0))
            out[s] = far if last is None or last >= float(oc["rule_stop_mm"]) / 2 else 0
        return out

    def _inputs(self, adjusted: dict[str, int | None], objects: list[DetectedObject], cfg: dict,
                vz: float, ahead: tuple[int, int] | None = None) -> _Inputs | None:
        oc, lim = cfg["orchestrator"], cfg["limits"]
        st = self.state
        offsets = cfg["shield"]["offsets_mm"]
        clear = self._clearances(adjusted, offsets)
        front_eff, blocker = front_clearance_with_objects(
            clear["front"], objects, float(offsets["front"]), float(oc["rule_corridor_deg"]),
            math.radians(camera_pitch_deg(cfg)), float(oc["rule_fly_over_mm"]) / 1000.0)
        stop = float(oc["rule_stop_mm"])
        # The depth map's corridor sees what the front beam misses: a jamb beside the
        # heading, when the frame is about to meet it (rule_stop_mm) while the beam sees
        # well past it. A wall ahead, square or at a slant, is about as near in both:
        # that is a turn, not a slide (turning from every near corridor reading, at
        # rule_block_mm, turned the drone away from doorways not met square on).
        jamb = corridor.jamb_beside(ahead, front_eff, stop)
        clear["front"] = front_eff
        known = {s: c for s, c in clear.items() if c is not None}
        if not known:
            return None
        front, slow, block = known.get("front"), float(oc["rule_slow_mm"]), float(oc["rule_block_mm"])
        wall_c = known.get(st.side)
        prev_c, st.prev_side = st.prev_side, wall_c
        yaw_max = float(lim["yaw"])
        return _Inputs(
            known=known, front=front, left=known.get("left"), right=known.get("right"),
            # An object ahead blocks from farther away than a wall: it may be wider than the beam.
            blocked=front is None or front < block or (blocker is not None and front < slow * 2 / 3),
            jamb=ahead if jamb else None,
            blocker=blocker,
            note=f"; front limited to {front_eff} mm by {blocker.class_name}" if blocker is not None else "",
            vz=vz, wall_c=wall_c, prev_c=prev_c,
            vmax=float(lim["vxy"]), yaw_max=yaw_max, stop=stop, slow=slow,
            turn=min(float(oc["rule_turn_rad"]), yaw_max), wall=float(oc["rule_wall_mm"]), block=block,
            period=1.0 / float(oc["decision_hz"]),
        )

    # --- the decision ---------------------------------------------------------------------------
    def decide(self, adjusted: dict[str, int | None], objects: list[DetectedObject],
               config: dict | None = None, ahead: tuple[int, int] | None = None) -> RuleDecision:
        """One decision from the adjusted ToF readings and the detections. ``ahead``
        (the depth map's corridor, ``StructuredInput.ahead``) nearer than ``rule_stop_mm``
        is a jamb beside the beam: the drone slides away from it (``_slide``), or, with
        no room to or after ``SLIDE_STEPS``, turns as for a wall ahead."""
        cfg = config or self.config
        self.config = cfg
        oc, lim = cfg["orchestrator"], cfg["limits"]
        vz = shield.centring_vz(adjusted, float(oc["centre_deadband_mm"]), float(lim["vz"]))
        x = self._inputs(adjusted, objects, cfg, vz, ahead)
        if x is None:
            self.reset()
            return RuleDecision(0.0, 0.0, vz, 0.0, "rule: no valid horizontal clearance, hold position")
        st = self.state
        if x.jamb is None:
            st.slides = 0
        else:
            slide = self._slide(x)
            if slide is not None:
                return slide
            x.blocked = True
        if x.blocked and st.mode is not Mode.TURN:
            self._begin_turn(x)
        for _ in range(len(Mode)):
            decision, nxt = self._states[st.mode](x)
            if nxt is not st.mode:
                self._enter(nxt)
            if decision is not None:
                return decision
        raise RuntimeError(f"rule policy: no state decided (ended in {st.mode})")  # a loop of hand-overs

    def _begin_turn(self, x: _Inputs) -> None:
        """Blocked ahead: turn toward the roomier side, the side with the most room
        when that is left or right, and keep that direction until the way opens."""
        st, known = self.state, x.known
        self._enter(Mode.TURN)
        best = max(known, key=lambda s: known[s])
        st.turn_sign = 1.0 if (x.right or 0) >= (x.left or 0) else -1.0
        if best in ("left", "right"):
            st.turn_sign = 1.0 if best == "right" else -1.0

    def _slide(self, x: _Inputs) -> RuleDecision | None:
        """A jamb beside the beam (the depth map's corridor): slide away from it, straight
        across and without turning, so the doorway it belongs to stays ahead; the state
        is kept. None when the side away from it has no room, or after SLIDE_STEPS."""
        st = self.state
        forward, right = x.jamb
        away = "left" if right > 0 else "right"
        room = x.known.get(away)
        if room is None or room < x.stop or st.slides >= SLIDE_STEPS:
            return None
        st.slides += 1
        reason = (f"rule: a surface {forward} mm ahead on the {OPPOSITE_SIDE[away]} beside the front beam "
                  f"(the depth map's corridor), sliding {away}")
        return self._out(0.0, _SIGN_OF[away] * SLIDE_SPEED, x.vz, 0.0, reason + x.note, away, x.yaw_max)

    # --- the states: each returns (decision or None, next mode) ---------------------------------
    def _turn(self, x: _Inputs) -> tuple[RuleDecision | None, Mode]:
        st, known, front = self.state, x.known, x.front
        opened = (front is not None and front >= x.block + 300 and (x.blocker is None or front >= x.slow)
                  and x.jamb is None)
        if opened and st.steps > 0:
            return None, self._wall_to_follow(x)
        st.steps += 1
        side = "right" if st.turn_sign > 0 else "left"
        c = known.get(side, 0)
        back = known.get("back", 0)
        vy = yaw = 0.0
        if back > max(c, 0) and back == max(known.values()) and c < x.slow:
            # the way out is behind: turn round faster
            yaw = st.turn_sign * min(math.pi / 2, x.yaw_max)
            reason = f"rule: back has the greatest clearance ({back} mm), turning {side}"
            target = "back"
        else:
            yaw = st.turn_sign * x.turn
            sp = x.speed_for(c) if c > x.stop else 0.0
            if sp == 0.0 and c >= x.slow:
                sp = 0.2  # pressed against something: slide toward the open side
            vy = st.turn_sign * sp / 2
            target = side
            if sp > 0:
                reason = (f"rule: way ahead blocked ({front} mm); {side} has room ({c} mm), "
                          f"moving and yawing {side}")
            else:
                reason = f"rule: way ahead blocked ({front} mm), turning {side} in place"
        return self._out(0.0, vy, x.vz, yaw, reason + x.note, target, x.yaw_max), Mode.TURN

    def _pass(self, x: _Inputs) -> tuple[RuleDecision | None, Mode]:
        """Flying past the edge of an opening on the followed side before turning into it."""
        st, oc = self.state, self.config["orchestrator"]
        st.steps += 1
        vx = min(x.speed_for(x.front), float(oc["rule_door_speed"]))
        st.travelled_mm += vx * x.period * 1000
        if vx == 0.0 or st.steps > 4 * int(oc["rule_turn_in_steps"]):
            self._afresh(x)
            return None, Mode.SEEK  # cannot fly on past it: give it up
        nxt = Mode.TURN_IN if st.travelled_mm >= float(oc["rule_pass_mm"]) else Mode.PASS
        return self._out(vx, 0.0, x.vz, 0.0, f"rule: opening on the {st.side} ({x.wall_c} mm), flying past "
                         f"its edge" + x.note, "front", x.yaw_max), nxt

    def _turn_in(self, x: _Inputs) -> tuple[RuleDecision | None, Mode]:
        st, oc = self.state, self.config["orchestrator"]
        st.steps += 1
        looks_through = x.front is not None and x.front >= x.slow
        if (looks_through and st.steps > 2) or st.steps > int(oc["rule_turn_in_steps"]):
            return None, Mode.ENTER
        return self._out(0.0, 0.0, x.vz, _SIGN_OF[st.side] * x.turn,
                         f"rule: turning {st.side} into the opening (front {x.front} mm)" + x.note, st.side,
                         x.yaw_max), Mode.TURN_IN

    def _enter_opening(self, x: _Inputs) -> tuple[RuleDecision | None, Mode]:
        st, oc = self.state, self.config["orchestrator"]
        left, right = x.left, x.right
        st.steps += 1
        vx = min(x.speed_for(x.front), float(oc["rule_door_speed"]))
        st.travelled_mm += vx * x.period * 1000
        vy = 0.0
        if left is not None and right is not None and left < x.slow and right < x.slow:
            # Centre in the doorway, no faster across than along it: the side beams see past
            # the jambs into the rooms (left 1.2 m, right 0.24 m gave 0.48 m/s, and the
            # front-left corner met the jamb no sensor covered: rule seed 2, ground truth).
            door = float(oc["rule_door_speed"])
            vy = max(-door, min(door, 0.001 * (right - left) / 2))
        nxt = Mode.ENTER
        if st.travelled_mm >= float(oc["rule_enter_mm"]) or st.steps > 4 * int(oc["rule_turn_in_steps"]):
            nxt = self._wall_to_follow(x)
        return self._out(vx, vy, x.vz, 0.0, "rule: going through the opening" + x.note, "front", x.yaw_max), nxt

    def _seek(self, x: _Inputs) -> tuple[RuleDecision | None, Mode]:
        """No wall followed: follow one within reach from this decision on, else fly
        where the front is clear."""
        nxt = self._wall_to_follow(x)
        x.wall_c = x.known.get(self.state.side)
        return self._cruise(x, nxt), nxt

    def _follow(self, x: _Inputs) -> tuple[RuleDecision | None, Mode]:
        if x.wall_c is not None and x.wall_c > x.wall * 2 and x.wall_c >= x.slow:
            # the wall ends: a doorway or a corner to go round
            self._afresh(x)
            return None, Mode.PASS
        return self._cruise(x, Mode.FOLLOW), Mode.FOLLOW

    # --- shared by SEEK and FOLLOW --------------------------------------------------------------
    def _cruise(self, x: _Inputs, mode: Mode) -> RuleDecision:
        st, oc = self.state, self.config["orchestrator"]
        left, right, front, wall_c, vmax = x.left, x.right, x.front, x.wall_c, x.vmax
        st.steps += 1
        vx = x.speed_for(front)
        vy = yaw = 0.0
        # In a doorway both jambs are close; farther off, a slanted side cone
        # sees the wall around the door and would pull the drone off centre.
        narrow = left is not None and right is not None and left + right < x.wall
        if narrow:
            # a doorway or a gap: centre in it, straight on
            vy = max(-vmax / 2, min(vmax / 2, 0.001 * (right - left) / 2))
            vx = min(vx, float(oc["rule_door_speed"]))
            reason = f"rule: through a narrow passage (left {left}, right {right} mm), centring"
            if (vx == 0.0 and front is not None and front >= x.slow and min(left, right) > 0
                    and max(left, right) < x.stop / 2):
                # Both jambs within stop/2 stop speed_for, and edging away from each in turn
                # held the drone in a 0.9 m door for 150 s (rule seed 1). Neither side is
                # inside its offset and the way on is open: creep through, centring.
                vx = NARROW_CREEP_SPEED
                reason += f", creeping on (front {front} mm)"
        elif mode is Mode.FOLLOW and wall_c is not None:
            k = _SIGN_OF[st.side]
            err = wall_c - x.wall
            # gently toward the wall (what lies ahead on that side is unseen), firmly away
            vy = k * max(-vmax / 2, min(0.3 * vmax, 0.0007 * err))
            pvx, pvy = st.prev_v
            if x.prev_c is not None and pvx > 0.05:
                # The wall coming closer as it flies (beyond the last sideways step):
                # it is turned toward the wall; yaw back parallel.
                drift = (wall_c - x.prev_c + k * pvy * x.period * 1000) / (pvx * x.period * 1000)
                yaw = k * max(-x.turn, min(x.turn, float(oc["rule_align_gain"]) * math.atan(drift)))
            reason = f"rule: following the wall on the {st.side} ({wall_c} mm), front {front} mm"
        else:
            reason = f"rule: front has the greatest clearance ({front} mm)"
        see_through = front is not None and front >= float(oc["rule_see_through_mm"])
        if see_through and not narrow and min(left or 0, right or 0) > x.stop / 2:
            # The front ToF sees far only when its cone fits through the opening ahead:
            # fly straight at it; a sideways step or a yaw now would bring a door
            # jamb into the corner of the frame, which no ToF sees.
            vy = yaw = 0.0
            reason += "; seeing through ahead, straight on"
        for side, sign in (("right", -1.0), ("left", 1.0)):
            c = x.known.get(side)
            if vx == 0.0 and c is not None and c < x.stop / 2:
                vy = sign * 0.1  # too close to reach forward: edge away first
                reason += f"; edging away from the {side} ({c} mm)"
        return self._out(vx, vy, x.vz, yaw, reason + x.note, "front", x.yaw_max)

    # --- transitions ----------------------------------------------------------------------------
    def _afresh(self, x: _Inputs) -> None:
        """A hand-over that starts the decision again in the next state: the followed
        side's clearance is read again, and the one the last decision saw is this
        decision's (so no drift is seen along the wall)."""
        st = self.state
        x.wall_c = x.known.get(st.side)
        x.prev_c, st.prev_side = st.prev_side, x.wall_c

    def _wall_to_follow(self, x: _Inputs) -> Mode:
        """FOLLOW the nearer wall within reach (the right one on a tie), else SEEK."""
        near = {s: c for s, c in (("right", x.right), ("left", x.left)) if c is not None and c <= x.wall * 2}
        if not near:
            return Mode.SEEK
        self.state.side = min(near, key=lambda s: (near[s], s != "right"))
        self.state.prev_side = near[self.state.side]
        return Mode.FOLLOW

    def _enter(self, mode: Mode) -> None:
        st = self.state
        st.mode, st.steps, st.travelled_mm = mode, 0, 0.0

    def _out(self, vx, vy, vz, yaw, reason, target, yaw_max) -> RuleDecision:
        self.state.prev_v = (vx, vy)
        if vz:
            reason += f"; centring vertically ({'up' if vz > 0 else 'down'})"
        return RuleDecision(vx, vy, vz, max(-yaw_max, min(yaw_max, yaw)), reason, target=target)


def decide(adjusted: dict[str, int | None], objects: list[DetectedObject], config: dict,
           policy: RulePolicy | None = None) -> RuleDecision:
    """One decision; pass the orchestrator's ``policy`` to keep its state
    (turn direction, doorway steps) from one decision to the next."""
    return (policy or RulePolicy(config)).decide(adjusted, objects, config)
