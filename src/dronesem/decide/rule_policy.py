"""The rule policy: the paper's navigation logic as plain code.

Used when the LLM is late or its output invalid (source "fallback"), and on its
own with ``orchestrator.policy: rule``. It follows the instructions the paper
gave its LLM: head for the greatest clearance (yawing toward it so the camera
looks where the drone goes), keep vertical centring (up ≈ bottom), and slow
down near objects. Detections count as obstacles: an object in the corridor
ahead shortens the front clearance to the distance of its near face, so a clear
ToF beam past a table does not mean the way is free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def decide(adjusted: dict[str, int | None], objects: list[DetectedObject], config: dict) -> RuleDecision:
    oc, lim = config["orchestrator"], config["limits"]
    vmax, vz_max, yaw_max = float(lim["vxy"]), float(lim["vz"]), float(lim["yaw"])
    stop, slow = float(oc["rule_stop_mm"]), float(oc["rule_slow_mm"])
    turn = min(float(oc["rule_turn_rad"]), yaw_max)
    vz = shield.centring_vz(adjusted, float(oc["centre_deadband_mm"]), vz_max)

    clear = {s: adjusted.get(s) for s in shield.HORIZONTAL}
    front_eff, blocker = front_clearance_with_objects(
        clear["front"], objects, float(config["shield"]["offsets_mm"]["front"]),
        float(oc["rule_corridor_deg"]),
    )
    clear["front"] = front_eff
    known = {s: c for s, c in clear.items() if c is not None}
    note = f"; front limited to {front_eff} mm by {blocker.class_name}" if blocker is not None else ""
    if not known:
        return RuleDecision(0.0, 0.0, vz, 0.0, "rule: no valid horizontal clearance, hold position")

    best = max(known, key=lambda s: known[s])
    # Prefer flying forward (the camera looks there) unless another side is clearly roomier.
    if "front" in known and known["front"] >= float(oc["rule_prefer_front"]) * known[best]:
        best = "front"
    c = known[best]
    factor = max(0.0, min(1.0, (c - stop) / max(slow - stop, 1.0)))
    # Slow down near objects: the nearest horizontal clearance caps the speed too.
    nearest = min(known.values())
    factor *= max(0.3, min(1.0, (nearest - stop) / max(slow - stop, 1.0) + 0.3))
    speed = vmax * factor
    left, right = known.get("left"), known.get("right")

    vx = vy = yaw = 0.0
    if factor <= 0.0:
        # Nowhere to go: turn toward the roomiest side and wait for room.
        yaw = turn if (right or 0) >= (left or 0) else -turn
        reason = f"rule: every side within {stop:g} mm, turning in place"
    elif best == "front":
        vx = speed
        if left is not None and right is not None and left + right > 0:
            yaw = turn * (right - left) / (right + left)  # steer toward the roomier side
        reason = f"rule: front has the greatest clearance ({c} mm)"
    elif best in ("left", "right"):
        sign = 1.0 if best == "right" else -1.0
        vy = sign * speed
        yaw = sign * turn
        reason = f"rule: {best} has the greatest clearance ({c} mm), moving and yawing {best}"
    else:  # back: do not fly backwards blind; turn toward the roomier side
        sign = 1.0 if (right or 0) >= (left or 0) else -1.0
        yaw = sign * min(math.pi / 2, yaw_max)
        reason = f"rule: back has the greatest clearance ({c} mm), turning {'right' if sign > 0 else 'left'}"
    if vz:
        reason += f"; centring vertically ({'up' if vz > 0 else 'down'})"
    return RuleDecision(vx, vy, vz, max(-yaw_max, min(yaw_max, yaw)), reason + note, target=best)
