"""The rule policy: the paper's navigation logic as plain code, plus exploration.

Used when the LLM is late or its output invalid (source "fallback"), and on its
own with ``orchestrator.policy: rule``. It follows the instructions the paper
gave its LLM: head for the greatest clearance (yawing toward it so the camera
looks where the drone goes), keep vertical centring (up ≈ bottom), and slow
down near objects. Detections count as obstacles: an object in the corridor
ahead shortens the front clearance to the distance of its near face, so a clear
ToF beam past a table does not mean the way is free.

Greatest clearance alone circles in the first room (the front ToF only sees
ahead, and a doorway shows up as no reading at all: beyond range). To explore a
house of connected rooms the policy also follows walls: it keeps the nearer
wall (the right one on a tie) at ``rule_wall_mm``, turns toward the roomier
side when the way ahead is blocked (and keeps turning that way until it opens),
and when the followed side's clearance jumps (a doorway or the end of the
wall) it flies past the edge, turns into the opening and goes through. When the
front sees far (its cone fits through an opening) it flies straight at it. The
state is a few fields of :class:`RulePolicy`, updated once per decision: no
clock, no randomness, so the same readings give the same decisions.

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

import math
from dataclasses import dataclass, field

from ..link import codec
from ..messages import DetectedObject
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


def front_clearance_with_objects(
    front_mm: int | None, objects: list[DetectedObject], offset_mm: float, corridor_deg: float
) -> tuple[int | None, DetectedObject | None]:
    """Front clearance limited by the nearest object in the corridor ahead."""
    best, blocker = front_mm, None
    for o in objects:
        d = object_distance_m(o)
        b = bearing_deg(o)
        if d is None or b is None or abs(b) > corridor_deg:
            continue
        depth = o.dims_m[2] if len(o.dims_m) == 3 and math.isfinite(o.dims_m[2]) else 0.0
        near_mm = max(0, int((d - depth / 2.0) * 1000 - offset_mm))
        if best is None or near_mm < best:
            best, blocker = near_mm, o
    return best, blocker


@dataclass
class _State:
    mode: str = "seek"  # seek | follow | pass | turn | enter
    turn_sign: float = 0.0  # +1 right, -1 left while turning in place
    steps: int = 0  # decisions spent in the current mode
    travelled_mm: float = 0.0  # forward distance commanded in the current mode
    last_valid: dict[str, int] = field(default_factory=dict)  # newest valid reading per side
    side: str = "right"  # the wall followed: right (right-hand rule) or left
    prev_side: int | None = None  # its clearance at the last decision
    prev_v: tuple[float, float] = (0.0, 0.0)  # the last decision's vx, vy


class RulePolicy:
    """Greatest clearance plus right-hand wall following, with its small state."""

    def __init__(self, config: dict):
        self.config = config
        self.state = _State()

    def reset(self) -> None:
        self.state = _State()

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

    # --- the decision ---------------------------------------------------------------------------
    def decide(self, adjusted: dict[str, int | None], objects: list[DetectedObject],
               config: dict | None = None) -> RuleDecision:
        cfg = config or self.config
        self.config = cfg
        oc, lim = cfg["orchestrator"], cfg["limits"]
        st = self.state
        vmax, vz_max, yaw_max = float(lim["vxy"]), float(lim["vz"]), float(lim["yaw"])
        stop, slow = float(oc["rule_stop_mm"]), float(oc["rule_slow_mm"])
        turn = min(float(oc["rule_turn_rad"]), yaw_max)
        wall, block = float(oc["rule_wall_mm"]), float(oc["rule_block_mm"])
        period = 1.0 / float(oc["decision_hz"])
        vz = shield.centring_vz(adjusted, float(oc["centre_deadband_mm"]), vz_max)
        offsets = cfg["shield"]["offsets_mm"]

        clear = self._clearances(adjusted, offsets)
        front_eff, blocker = front_clearance_with_objects(
            clear["front"], objects, float(offsets["front"]), float(oc["rule_corridor_deg"]))
        clear["front"] = front_eff
        known = {s: c for s, c in clear.items() if c is not None}
        note = f"; front limited to {front_eff} mm by {blocker.class_name}" if blocker is not None else ""
        if not known:
            self.reset()
            return RuleDecision(0.0, 0.0, vz, 0.0, "rule: no valid horizontal clearance, hold position")

        def speed_for(c: float) -> float:
            f = max(0.0, min(1.0, (c - stop) / max(slow - stop, 1.0)))
            # Slow down near objects: the nearest horizontal clearance caps the speed too
            # (a wall at the following distance does not).
            nearest = min(v for s, v in known.items() if s != "back")
            if nearest < stop / 2:
                return 0.0  # a corner of the frame could touch: only slide away
            return vmax * f * max(0.3, min(1.0, (nearest - stop) / max(wall - stop, 1.0)))

        front = known.get("front")
        left, right = known.get("left"), known.get("right")
        # An object ahead blocks from farther away than a wall: it may be wider than the beam.
        blocked = front is None or front < block or (blocker is not None and front < slow * 2 / 3)
        sign_of = {"right": 1.0, "left": -1.0}
        wall_c = known.get(st.side)
        prev_c, st.prev_side = st.prev_side, wall_c

        vx = vy = yaw = 0.0
        target: str | None = None
        reason = ""
        if blocked and st.mode != "turn":
            self._enter("turn")
            best = max(known, key=lambda s: known[s])
            st.turn_sign = 1.0 if (right or 0) >= (left or 0) else -1.0
            if best in ("left", "right"):
                st.turn_sign = 1.0 if best == "right" else -1.0
        if st.mode == "turn":
            opened = front is not None and front >= block + 300 and (blocker is None or front >= slow)
            if opened and st.steps > 0:
                self._follow_or_seek(left, right, wall)
            else:
                st.steps += 1
                side = "right" if st.turn_sign > 0 else "left"
                c = known.get(side, 0)
                back = known.get("back", 0)
                if back > max(c, 0) and back == max(known.values()) and c < slow:
                    # the way out is behind: turn round faster
                    yaw = st.turn_sign * min(math.pi / 2, yaw_max)
                    reason = f"rule: back has the greatest clearance ({back} mm), turning {side}"
                    target = "back"
                else:
                    yaw = st.turn_sign * turn
                    sp = speed_for(c) if c > stop else 0.0
                    if sp == 0.0 and c >= slow:
                        sp = 0.2  # pressed against something: slide toward the open side
                    vy = st.turn_sign * sp / 2
                    target = side
                    if sp > 0:
                        reason = (f"rule: way ahead blocked ({front} mm); {side} has room ({c} mm), "
                                  f"moving and yawing {side}")
                    else:
                        reason = f"rule: way ahead blocked ({front} mm), turning {side} in place"
                return self._out(vx, vy, vz, yaw, reason + note, target, yaw_max)

        if st.mode == "pass":
            # flying past the edge of an opening on the right before turning into it
            st.steps += 1
            vx = min(speed_for(front), float(oc["rule_door_speed"]))
            st.travelled_mm += vx * period * 1000
            if vx == 0.0 or st.steps > 4 * int(oc["rule_turn_in_steps"]):
                self._enter("seek")  # cannot fly on past it: give it up
                return self.decide(adjusted, objects, cfg)
            if st.travelled_mm >= float(oc["rule_pass_mm"]):
                self._enter("turn_in")
            return self._out(vx, 0.0, vz, 0.0, f"rule: opening on the {st.side} ({wall_c} mm), flying past its edge"
                             + note, "front", yaw_max)
        if st.mode == "turn_in":
            st.steps += 1
            looks_through = front is not None and front >= slow
            if (looks_through and st.steps > 2) or st.steps > int(oc["rule_turn_in_steps"]):
                self._enter("enter")
            else:
                return self._out(0.0, 0.0, vz, sign_of[st.side] * turn,
                                 f"rule: turning {st.side} into the opening (front {front} mm)" + note, st.side, yaw_max)
        if st.mode == "enter":
            st.steps += 1
            vx = min(speed_for(front), float(oc["rule_door_speed"]))
            st.travelled_mm += vx * period * 1000
            if left is not None and right is not None and left < slow and right < slow:
                vy = max(-vmax, min(vmax, 0.001 * (right - left) / 2))  # centre in the doorway
            if st.travelled_mm >= float(oc["rule_enter_mm"]) or st.steps > 4 * int(oc["rule_turn_in_steps"]):
                self._follow_or_seek(left, right, wall)
            return self._out(vx, vy, vz, 0.0, "rule: going through the opening" + note, "front", yaw_max)

        # seek / follow
        if st.mode != "follow":
            self._follow_or_seek(left, right, wall)
            wall_c = known.get(st.side)
        elif wall_c is not None and wall_c > wall * 2:
            if wall_c >= slow:  # the wall ends: a doorway or a corner to go round
                self._enter("pass")
                return self.decide(adjusted, objects, cfg)
        st.steps += 1
        vx = speed_for(front)
        # In a doorway both jambs are close; farther off, a slanted side cone
        # sees the wall around the door and would pull the drone off centre.
        narrow = left is not None and right is not None and left + right < wall
        if narrow:
            # a doorway or a gap: centre in it, straight on
            vy = max(-vmax / 2, min(vmax / 2, 0.001 * (right - left) / 2))
            vx = min(vx, float(oc["rule_door_speed"]))
            reason = f"rule: through a narrow passage (left {left}, right {right} mm), centring"
        elif st.mode == "follow" and wall_c is not None:
            k = sign_of[st.side]
            err = wall_c - wall
            # gently toward the wall (what lies ahead on that side is unseen), firmly away
            vy = k * max(-vmax / 2, min(0.3 * vmax, 0.0007 * err))
            pvx, pvy = st.prev_v
            if prev_c is not None and pvx > 0.05:
                # The wall coming closer as it flies (beyond the last sideways step):
                # it is turned toward the wall; yaw back parallel.
                drift = (wall_c - prev_c + k * pvy * period * 1000) / (pvx * period * 1000)
                yaw = k * max(-turn, min(turn, float(oc["rule_align_gain"]) * math.atan(drift)))
            reason = f"rule: following the wall on the {st.side} ({wall_c} mm), front {front} mm"
        else:
            reason = f"rule: front has the greatest clearance ({front} mm)"
        see_through = front is not None and front >= float(oc["rule_see_through_mm"])
        if see_through and not narrow and min(left or 0, right or 0) > stop / 2:
            # The front ToF sees far only when its cone fits through the opening ahead:
            # fly straight at it; a sideways step or a yaw now would bring a door
            # jamb into the corner of the frame, which no ToF sees.
            vy = yaw = 0.0
            reason += "; seeing through ahead, straight on"
        for side, sign in (("right", -1.0), ("left", 1.0)):
            c = known.get(side)
            if vx == 0.0 and c is not None and c < stop / 2:
                vy = sign * 0.1  # too close to reach forward: edge away first
                reason += f"; edging away from the {side} ({c} mm)"
        return self._out(vx, vy, vz, yaw, reason + note, "front", yaw_max)

    def _follow_or_seek(self, left: int | None, right: int | None, wall: float) -> None:
        """Follow the nearer wall within reach (the right one on a tie), else seek one."""
        near = {s: c for s, c in (("right", right), ("left", left)) if c is not None and c <= wall * 2}
        if not near:
            self._enter("seek")
            return
        self.state.side = min(near, key=lambda s: (near[s], s != "right"))
        self.state.prev_side = near[self.state.side]
        self._enter("follow")

    def _enter(self, mode: str) -> None:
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
