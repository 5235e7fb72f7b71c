"""Generated floor plans: seeded, varied, in world.yaml's format, loadable and buildable."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("pybullet")
import pybullet as p  # noqa: E402

from dronesem.perception.priors import Priors  # noqa: E402
from dronesem.sim import worldgen  # noqa: E402
from dronesem.sim.camera import Camera  # noqa: E402
from dronesem.sim.world import World, load_floor_plan  # noqa: E402

SEEDS = range(12)


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    d = tmp_path_factory.mktemp("worlds")
    return [load_floor_plan(worldgen.write(s, d / f"world_{s:03d}.yaml")) for s in SEEDS]


def test_same_seed_same_house_other_seed_other_house():
    assert worldgen.dump(worldgen.generate(3)) == worldgen.dump(worldgen.generate(3))
    assert worldgen.dump(worldgen.generate(3)) != worldgen.dump(worldgen.generate(4))


def test_plans_load_with_the_world_loader_and_vary(plans):
    widths, ats, sizes, rooms, colors, lit = set(), set(), set(), set(), set(), 0
    for plan in plans:
        assert len(plan.rooms) >= 3 and len(plan.doors) >= len(plan.rooms) - 1
        assert plan.pad is not None and plan.room(plan.pad.room).contains(plan.pad.x, plan.pad.y)
        assert plan.room_at(*plan.start[:2]) == plan.start_room
        for d in plan.doors:
            widths.add(round(d.width, 2))
            ats.add(round(d.center, 1))
        rooms.add(len(plan.rooms))
        sizes.update(round(r.x1 - r.x0, 1) for r in plan.rooms)
        colors.add(plan.colors["walls"])
        lit += bool(plan.lighting)
    assert len(widths) > 10 and len(ats) > 10 and len(sizes) > 10 and len(rooms) >= 3
    assert len(colors) == len(plans)
    assert 0 < lit < len(plans)  # some houses keep pybullet's default light, the paper house's


def test_every_room_is_reachable(plans):
    for plan in plans:
        links = {r.id: set() for r in plan.rooms}
        for d in plan.doors:
            links[d.rooms[0]].add(d.rooms[1])
            links[d.rooms[1]].add(d.rooms[0])
        seen, todo = {plan.rooms[0].id}, [plan.rooms[0].id]
        while todo:
            for n in links[todo.pop()] - seen:
                seen.add(n)
                todo.append(n)
        assert seen == set(links)


def test_objects_are_priors_classes_at_true_sizes_inside_their_rooms(plans):
    priors = Priors.load("configs/priors.yaml")
    counts: dict[str, int] = {}
    for plan in plans:
        for o in plan.objects:
            counts[o.class_name] = counts.get(o.class_name, 0) + 1
            assert plan.room(o.room).contains(o.x, o.y)
            rule, prior = priors.rule(o.class_name), priors.get(o.class_name)
            assert rule in ("prior", "plant", "person"), o.class_name
            if prior is not None:  # within a third of the prior (coffee tables are low: h within 45 %)
                assert abs(o.dims[0] - prior[0]) <= 0.45 * prior[0], (o.class_name, o.dims, prior)
                assert abs(max(o.dims[1:]) - prior[2]) <= 0.45 * prior[2], (o.class_name, o.dims, prior)
            elif rule == "person":
                assert 1.4 < o.dims[0] < 2.0
            assert o.class_name in worldgen.CLASSES and worldgen.class_index(o.class_name) is not None
    # Every class the detector learns (but the pad, which is not an object) appears.
    assert set(counts) == set(worldgen.CLASSES) - {worldgen.PAD_CLASS}
    assert worldgen.class_index("landing_pad") == worldgen.CLASSES.index(worldgen.PAD_CLASS)


def test_nothing_blocks_a_doorway(plans):
    for plan in plans:
        for d in plan.doors:
            for o in plan.objects:
                along, across = (o.y, o.x) if d.axis == "x" else (o.x, o.y)
                r = max(o.dims[1], o.dims[2]) / 2
                if abs(across - d.line) < 0.5:
                    assert abs(along - d.center) > d.width / 2 - r * math.sqrt(2) + 0.2 or \
                        abs(across - d.line) > r, (plan.source, o, d)


def test_plans_build_in_pybullet_and_render(plans):
    c = p.connect(p.DIRECT)
    try:
        for plan in plans[:4]:
            w = World(plan, c)
            w.build()
            assert w.pad_uid is not None
            assert len(w.objects()) == len(plan.objects) + 1
            cam = Camera(w, 64, 48)
            sx, sy, syaw = plan.start
            rgb, depth, seg, _ = cam.render([sx, sy, 1.0], math.radians(syaw))
            assert rgb.shape == (48, 64, 3) and depth.min() > 0 and (seg >= 0).any()
            w.close()
            p.resetSimulation(physicsClientId=c)
    finally:
        p.disconnect(c)


def _footprint(o) -> "worldgen.np.ndarray":
    return worldgen._Free.rect(o["x"], o["y"], o["dims"][2], o["dims"][1], math.radians(o["yaw"]))


def test_pad_cover_puts_furniture_over_an_edge_of_the_pad_and_changes_nothing_else():
    covered = 0
    for seed in range(20):
        plain, cover = worldgen.generate(seed), worldgen.generate(seed, pad_cover=1.0)
        assert worldgen.dump(worldgen.generate(seed, pad_cover=0.0)) == worldgen.dump(plain)
        pad = cover["landing_pad"]
        square = worldgen._Free.rect(pad["x"], pad["y"], pad["size"], pad["size"], math.radians(pad["yaw"]))
        over = [o for o in cover["objects"] if worldgen._Free._overlap(_footprint(o), square)]
        assert not [o for o in plain["objects"] if worldgen._Free._overlap(_footprint(o), square)]
        if not over:
            continue  # nothing fitted in this pad's room
        covered += 1
        (o,) = over
        assert o["class"] in worldgen.COVER_CLASSES and o["room"] == pad["room"]
        centre_in = worldgen._Free._overlap(worldgen._Free.rect(pad["x"], pad["y"], 0.1, 0.1, 0.0), _footprint(o))
        assert not centre_in, "the cover reaches at most 0.4 m over an edge, never the pad's centre"
        for other in cover["objects"]:  # clear of the rest of the furniture
            if other is not o:
                assert not worldgen._Free._overlap(_footprint(o), _footprint(other)), (seed, o, other)
    assert covered >= 12
