"""The floor plan and the pybullet world built from it."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("pybullet")
import pybullet as p  # noqa: E402

from dronesem.config import load_config  # noqa: E402
from dronesem.sim.world import World, WorldError, load_floor_plan, parse_floor_plan  # noqa: E402


@pytest.fixture
def plan():
    return load_floor_plan(load_config()["sim"]["world"])


@pytest.fixture
def world(plan):
    c = p.connect(p.DIRECT)
    w = World(plan, c)
    w.build()
    yield w
    w.close()
    p.disconnect(c)


def _ray(world, a, b):
    return p.rayTest(a, b, physicsClientId=world.client)[0]


def test_paper_environment(plan):
    assert sorted(r.id for r in plan.rooms) == [1, 2, 3, 4, 5, 6]
    assert plan.room(1).name == "porch" and plan.start_room == 1
    assert plan.pad is not None and plan.pad.room == 6 and plan.room(6).contains(plan.pad.x, plan.pad.y)
    classes = {o.class_name for o in plan.objects}
    assert {"sofa", "table", "chair", "potted plant", "bed", "person"} <= classes
    # The paper's direct route 1 -> 2 -> 4 -> 6 exists door by door.
    joined = {tuple(sorted(d.rooms)) for d in plan.doors}
    assert {(1, 2), (2, 4), (4, 6)} <= joined
    for o in plan.objects:
        assert plan.room(o.room).contains(o.x, o.y), f"{o.class_name} is not inside room {o.room}"


def test_doorways_open_and_walls_closed(world, plan):
    door = next(d for d in plan.doors if set(d.rooms) == {1, 2})
    assert door.axis == "x" and door.line == 4.0
    z = 1.0
    # Through the doorway: the ray crosses x = 4 without hitting the wall there.
    hit = _ray(world, [3.0, door.center, z], [4.6, door.center, z])
    assert hit[0] < 0 or hit[3][0] > 4.2
    # Beside the doorway the same ray stops at the wall's face (x = 4 - thickness / 2).
    y_wall = door.center + door.width / 2 + 0.3
    hit = _ray(world, [3.0, y_wall, z], [4.6, y_wall, z])
    assert world.bodies[hit[0]].kind == "wall"
    assert hit[3][0] == pytest.approx(4.0 - plan.wall_thickness / 2, abs=1e-3)
    # Above the doorway there is a lintel up to the ceiling.
    hit = _ray(world, [3.0, door.center, plan.door_height + 0.2], [4.6, door.center, plan.door_height + 0.2])
    assert world.bodies[hit[0]].kind == "wall"


def test_objects_have_their_true_sizes(world, plan):
    bodies = [b for b in world.objects() if b.kind == "object"]
    assert len(bodies) == len(plan.objects)
    for b, o in zip(bodies, plan.objects):
        lo, hi = p.getAABB(b.uid, physicsClientId=world.client)
        h, w, l = o.dims
        assert hi[2] - lo[2] == pytest.approx(h, abs=0.03), o
        assert lo[2] == pytest.approx(0.0, abs=0.03)
        yaw = math.radians(o.yaw_deg)
        if o.shape == "box":
            ex = abs(l * math.cos(yaw)) + abs(w * math.sin(yaw))
            ey = abs(l * math.sin(yaw)) + abs(w * math.cos(yaw))
        else:
            ex = ey = w
        assert hi[0] - lo[0] == pytest.approx(ex, abs=0.05), o
        assert hi[1] - lo[1] == pytest.approx(ey, abs=0.05), o
        assert b.class_name == o.class_name and tuple(b.dims) == o.dims
    pad = next(b for b in world.objects() if b.kind == "pad")
    assert pad.class_name == "landing_pad" and pad.room == 6


def test_room_lookup(plan):
    assert plan.room_at(2.0, 2.0) == 1
    assert plan.room_at(10.0, 5.6) == 6
    assert plan.room_at(-1.0, 2.0) is None


BASE = {
    "rooms": [{"id": 1, "x": [0, 4], "y": [0, 4]}, {"id": 2, "x": [4, 8], "y": [0, 4]}],
    "start": {"x": 1, "y": 1},
}


@pytest.mark.parametrize("change, message", [
    ({"rooms": [{"id": 1, "x": [0, 4], "y": [0, 4]}, {"id": 2, "x": [3, 8], "y": [0, 4]}]}, "overlap"),
    ({"doors": [{"rooms": [1, 3]}]}, "two room ids"),
    ({"rooms": [{"id": 1, "x": [0, 4], "y": [0, 4]}, {"id": 2, "x": [5, 8], "y": [0, 4]}],
      "doors": [{"rooms": [1, 2]}]}, "share no wall"),
    ({"doors": [{"rooms": [1, 2], "width": 9}]}, "does not fit"),
    ({"objects": [{"class": "sofa", "x": 1, "y": 1, "dims": [1, 2]}]}, "dims"),
    ({"start": {"x": 20, "y": 1}}, "inside no room"),
])
def test_bad_plans_say_what_is_wrong(change, message):
    with pytest.raises(WorldError, match=message):
        parse_floor_plan({**BASE, **change}, "test.yaml")


def test_shared_wall_is_one_wall_with_the_door_cut(plan):
    walls = parse_floor_plan({**BASE, "doors": [{"rooms": [1, 2], "width": 1.0}]}).walls()
    on_line = sorted((w.y0, w.y1) for w in walls if w.x0 == w.x1 == 4 and w.z0 == 0)
    assert on_line == [(0.0, 1.5), (2.5, 4.0)]
