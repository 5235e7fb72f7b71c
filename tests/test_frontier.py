"""The frontier policy's map and plan (decide/frontier_map.py, decide/frontier_policy.py):
scans of a small floor plan, ray-cast here, go in; the plan must lead to the doorway
through its middle, a closed room must leave nothing to explore, and the policy must
turn before it flies and give up a frontier it cannot reach."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dronesem.config import load_config
from dronesem.decide.frontier_map import FrontierMap
from dronesem.decide.frontier_policy import FrontierPolicy
from dronesem.perception.corridor import profile_bearings_deg

# A 4 x 4 m room (north 0..4, east 0..4) with a 1 m door in its north wall at east 1.5..2.5,
# and a 4 m deep room beyond it; walls as segments ((n0, e0), (n1, e1)).
ROOM = [((0, 0), (0, 4)), ((0, 4), (4, 4)), ((0, 0), (4, 0)),
        ((4, 0), (4, 1.5)), ((4, 2.5), (4, 4))]
BEYOND = [((4, 0), (8, 0)), ((4, 4), (8, 4)), ((8, 0), (8, 4))]
CLOSED = [((0, 0), (0, 4)), ((0, 4), (4, 4)), ((0, 0), (4, 0)), ((4, 0), (4, 4))]
STEP_DEG = 2.5
BEARINGS = profile_bearings_deg(31, STEP_DEG)  # the camera's 75° as the depth process scans it


def cast(walls, n, e, heading, max_m=8.0) -> float | None:
    """Range (m) from (n, e) along ``heading`` (clockwise from north) to the nearest wall."""
    dn, de = math.cos(heading), math.sin(heading)
    best = None
    for (a0, b0), (a1, b1) in walls:
        sn, se = a1 - a0, b1 - b0
        den = dn * se - de * sn
        if abs(den) < 1e-12:
            continue
        t = ((a0 - n) * se - (b0 - e) * sn) / den
        u = ((a0 - n) * de - (b0 - e) * dn) / den
        if t > 1e-9 and -1e-9 <= u <= 1 + 1e-9 and (best is None or t < best):
            best = t
    return best if best is not None and best <= max_m else None


def scan(walls, n, e, heading) -> list[int | None]:
    out = []
    for b in BEARINGS:
        r = cast(walls, n, e, heading + math.radians(b))
        out.append(None if r is None else int(r * 1000))
    return out


def look_around(m: FrontierMap, walls, n, e, turns=12):
    for k in range(turns):
        h = k * math.tau / turns
        m.observe_scan((n, e, h), scan(walls, n, e, h), BEARINGS, 0.0)
        m.mark_body(n, e)


def test_the_plan_leads_to_the_doorway_through_its_middle():
    m = FrontierMap()
    look_around(m, ROOM + BEYOND, 1.5, 2.0)
    # the walls are occupied, the room free
    for n, e in ((0.02, 1.0), (2.0, 3.98), (3.98, 3.2)):
        i, j = m.index(n, e)
        assert m.occupied()[i, j], (n, e)
    i, j = m.index(2.0, 2.0)
    assert m.free()[i, j]
    plan = m.plan(1.5, 2.0, clearance_m=0.3, soft_m=0.7)
    assert plan is not None
    # The nearest unseen space is at the doorway: the edge of the view through it.
    assert plan.frontier[0] > 4.0 and abs(plan.frontier[1] - 2.0) < 1.0
    assert math.dist(plan.target, plan.frontier) <= 0.6 + m.cell
    # Past the doorway's own edges, the way to the end of that view crosses the door in its middle.
    m.observe_scan((3.2, 2.0, 0.0), scan(ROOM + BEYOND, 3.2, 2.0, 0.0), BEARINGS, 0.0)  # nearer the door
    rows = np.arange(m.n)
    m.given_up[m.centre(0, 0)[0] + rows * m.cell < 5.0, :] = np.inf
    plan = m.plan(1.5, 2.0, clearance_m=0.3, soft_m=0.7)
    assert plan is not None and plan.target[0] > 4.2
    crossing = [p for p in plan.path if 3.9 <= p[0] <= 4.1]
    assert crossing and all(abs(e - 2.0) <= 0.2 for _, e in crossing)


def test_a_closed_room_leaves_nothing_to_explore():
    m = FrontierMap()
    look_around(m, CLOSED, 2.0, 2.0, turns=16)
    for n, e in ((1.0, 1.0), (3.0, 3.0), (1.0, 3.0), (3.0, 1.0)):
        look_around(m, CLOSED, n, e, turns=16)
    assert m.plan(2.0, 2.0, clearance_m=0.3, soft_m=0.7) is None


def test_the_path_keeps_the_frame_off_the_walls():
    m = FrontierMap()
    look_around(m, ROOM + BEYOND, 1.0, 1.0)
    plan = m.plan(1.0, 1.0, clearance_m=0.3, soft_m=0.7)
    assert plan is not None
    walls = ROOM + BEYOND
    for n, e in plan.path[5:]:  # past the start's own surroundings
        nearest = min(_to_segment(n, e, a, b) for a, b in walls)
        assert nearest >= 0.3 - m.cell, (n, e, nearest)


def _to_segment(n, e, a, b) -> float:
    p, a, b = np.array([n, e]), np.array(a, float), np.array(b, float)
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_one_wrong_range_is_outvoted_by_the_next_views():
    m = FrontierMap()
    pose = (1.0, 2.0, 0.0)
    wrong = scan(CLOSED, *pose)
    wrong[15] = 1500  # a phantom surface 1.5 m straight ahead
    m.observe_scan(pose, wrong, BEARINGS, 0.0)
    i, j = m.index(2.5, 2.0)
    assert not m.free()[i, j] and not m.occupied()[i, j]  # unsure after one hit: not flown through
    m.observe_scan(pose, wrong, BEARINGS, 0.0)
    assert m.occupied()[i, j]  # a surface after two
    for _ in range(7):  # two seconds at the depth process's 3-4 Hz
        m.observe_scan(pose, scan(CLOSED, *pose), BEARINGS, 0.0)
    assert m.free()[i, j]


def test_a_beam_out_of_range_frees_its_axis_and_a_reading_marks_its_end():
    m = FrontierMap()
    bearings = {"front": 0.0, "right": math.pi / 2}
    m.observe_beams((0.0, 0.0, 0.0), {"front": None, "right": 800}, bearings, far=("front",))
    i, j = m.index(3.0, 0.0)
    assert m.free()[i, j]  # out of range: nothing within 3.5 m ahead
    i, j = m.index(0.0, 0.8)
    assert m.occupied()[i, j]
    i, j = m.index(0.0, 0.4)
    assert m.free()[i, j]


@pytest.fixture()
def config():
    return load_config(None, ["orchestrator.policy=frontier"])


CLEAR = {"front": 2000, "back": 2000, "left": 2000, "right": 2000, "up": 800, "down": 800}


def test_the_policy_turns_to_the_way_before_it_flies(config):
    p = FrontierPolicy(config)
    look_around(p.map, ROOM + BEYOND, 1.5, 2.0)
    # Facing south, the door behind: turn in place.
    d, _ = p.decide(0.0, (1.5, 2.0, math.pi), CLEAR, config)
    assert d is not None and d.vx == 0.0 and abs(d.yaw) > 0.2 and "turning" in d.reason
    # The way for J_k (llm.memory: frontier): the side it turns to, degrees to 5, decimetres.
    verb, side, deg, dm = p.way.split()
    assert verb == "turn" and side == ("right" if d.yaw > 0 else "left") and int(deg) >= 35
    assert int(deg) % 5 == 0 and int(dm) > 0
    # Facing north, the door ahead: fly at it, no faster than the limit.
    d, _ = p.decide(0.5, (1.5, 2.0, 0.0), CLEAR, config)
    assert d is not None and 0.0 < d.vx <= float(config["limits"]["vxy"]) and abs(d.yaw) < 0.3
    assert "frontier" in d.reason
    assert p.way.split()[0] == "fly" and int(p.way.split()[2]) <= 35


def test_the_policy_slows_when_the_front_is_near(config):
    p = FrontierPolicy(config)
    look_around(p.map, ROOM + BEYOND, 1.5, 2.0)
    far, _ = p.decide(0.0, (1.5, 2.0, 0.0), CLEAR, config)
    near, _ = p.decide(0.5, (1.5, 2.0, 0.0), {**CLEAR, "front": 150}, config)
    # Slower, but not stopped by the front alone: the shield's slow zone takes its last
    # 300 mm to 0 (a doorway's jamb in the beam's cone while the way through is open).
    assert far.vx > 0.2 and 0.0 < near.vx <= 0.2 * float(config["limits"]["vxy"]) + 1e-9


def test_a_given_up_frontier_is_tried_again_later(config):
    from dronesem.decide.frontier_policy import GIVE_UP_FOR_S

    p = FrontierPolicy(config)
    look_around(p.map, ROOM + BEYOND, 1.5, 2.0)
    p.map.given_up[:] = GIVE_UP_FOR_S  # every frontier masked for the first GIVE_UP_FOR_S
    d, why = p.decide(0.0, (1.5, 2.0, 0.0), CLEAR, config)
    assert d is None and "nothing left" in why  # the orchestrator asks the rule policy then
    t = 0.0
    while t <= GIVE_UP_FOR_S:
        t += 0.5
        d, _ = p.decide(t, (1.5, 2.0, 0.0), CLEAR, config)
    assert d is not None and "frontier" in d.reason


def test_a_frontier_without_progress_is_given_up(config):
    p = FrontierPolicy(config)
    look_around(p.map, ROOM + BEYOND, 1.5, 2.0)
    give_up_s = float(config["orchestrator"]["frontier_give_up_s"])
    first = p.decide(0.0, (1.5, 2.0, 0.0), CLEAR, config)[0]
    assert first is not None and p.given_up == 0
    t = 0.0
    while t < give_up_s + 1.0:  # held in place (a wind, a blocked doorway): no progress
        t += 0.5
        p.decide(t, (1.5, 2.0, 0.0), CLEAR, config)
    assert p.given_up >= 1


def test_no_position_no_decision(config):
    p = FrontierPolicy(config)
    d, why = p.decide(0.0, None, CLEAR, config)
    assert d is None and "no local position" in why and p.way == "none"
    # Nothing seen yet (just airborne): all around is unknown, so it turns to look.
    d, why = p.decide(0.0, (0.0, 0.0, 0.0), CLEAR, config)
    assert d is not None and d.vx == 0.0 and d.yaw != 0.0


def test_a_room_seen_whole_hands_back_to_the_rule_policy(config):
    p = FrontierPolicy(config)
    for n, e in ((2.0, 2.0), (1.0, 1.0), (3.0, 3.0), (1.0, 3.0), (3.0, 1.0)):
        look_around(p.map, CLOSED, n, e, turns=16)
    d, why = p.decide(0.0, (2.0, 2.0, 0.0), CLEAR, config)
    assert d is None and "nothing left to explore" in why


def test_the_status_it_reports_goes_over_the_bus(config):
    """The orchestrator's heartbeat carries ``info()`` as msgpack: plain numbers only
    (numpy's floats crashed the orchestrator in ``dronesem up``)."""
    import msgspec

    from dronesem import messages

    p = FrontierPolicy(config)
    look_around(p.map, ROOM + BEYOND, 1.5, 2.0)
    p.decide(0.0, (1.5, 2.0, 0.0), CLEAR, config)
    info = p.info()
    assert info["plan_m"] is not None and info["explored_m2"] > 10
    wire = msgspec.msgpack.encode(messages.Health(process="orchestrator", pid=1, info={"frontier": info}))
    back = msgspec.msgpack.decode(wire, type=messages.Health)
    assert back.info["frontier"] == info


def test_the_way_says_the_bearing_to_five_degrees():
    from dronesem.decide.frontier_policy import way_text

    assert way_text(math.radians(2.0)) == "ahead 0"
    assert way_text(math.radians(42.0)) == "right 40" and way_text(math.radians(-13.0)) == "left 15"
