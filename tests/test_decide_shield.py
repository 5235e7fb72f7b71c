import pytest

from dronesem.decide import shield
from dronesem.messages import TOF_SIDES, Tof

OFFSETS = {"front": 250, "back": 250, "right": 250, "left": 250, "up": 100, "down": 200}
CLEAR = {"front": 2000, "back": 1800, "right": 1500, "left": 1400, "up": 900, "down": 900}


@pytest.mark.parametrize("side,offset", sorted(OFFSETS.items()))
def test_each_offset_is_subtracted(side, offset):
    raw = {s: 3000 for s in TOF_SIDES}
    raw[side] = 1000
    adj = shield.adjust(Tof(**raw), OFFSETS)
    assert adj[side] == 1000 - offset
    for other in TOF_SIDES:
        if other != side:
            assert adj[other] == 3000 - OFFSETS[other]


def test_paper_offsets_are_the_defaults(bus_config):
    assert bus_config["shield"]["offsets_mm"] == OFFSETS
    assert bus_config["shield"]["reflex_mm"] == 30


def test_adjust_floors_at_zero_and_keeps_missing_readings():
    adj = shield.adjust(Tof(front=100, back=None, right=250, left=251, up=None, down=5), OFFSETS)
    assert adj == {"front": 0, "back": None, "right": 0, "left": 1, "up": None, "down": 0}


def test_no_reflex_when_every_side_is_clear():
    assert shield.reflex(CLEAR, 30, 0.3, 0.3) is None
    assert shield.reflex({**CLEAR, "left": 31}, 30, 0.3, 0.3) is None
    assert shield.reflex({s: None for s in TOF_SIDES}, 30, 0.3, 0.3) is None


@pytest.mark.parametrize("side", TOF_SIDES)
@pytest.mark.parametrize("reading", [30, 0])
def test_reflex_fires_for_each_side_and_moves_away(side, reading):
    adj = {**CLEAR, side: reading}
    r = shield.reflex(adj, 30, 0.3, 0.2)
    assert r is not None and r.sides == [side]
    d = shield.SIDE_DIRECTION[side]
    v = (r.vx, r.vy, r.vz)
    toward = sum(a * b for a, b in zip(v, d))
    assert toward < 0, f"moving toward {side}: {v}"
    if side in ("up", "down"):
        assert abs(r.vz) == pytest.approx(0.2)  # capped by limits.vz
        assert r.vx == 0 and r.vy == 0
    else:
        assert r.vz == 0  # up and down are equal: centred already
        assert (r.vx ** 2 + r.vy ** 2) ** 0.5 == pytest.approx(0.3)
    assert side in r.reason


def test_reflex_between_two_tight_walls_moves_toward_the_roomier():
    r = shield.reflex({**CLEAR, "left": 5, "right": 25}, 30, 0.3, 0.3)
    assert r.vy > 0  # right has more room
    r = shield.reflex({**CLEAR, "front": 10, "back": 10}, 30, 0.3, 0.3)
    assert r.vy > 0 and r.vx == 0  # equal: toward the greatest clearance (right 1500 > left 1400)


def test_reflex_keeps_vertical_centring():
    r = shield.reflex({**CLEAR, "front": 0, "up": 2000, "down": 400}, 30, 0.3, 0.3)
    assert r.vx < 0 and r.vz > 0
    r = shield.reflex({**CLEAR, "front": 0, "up": 400, "down": 2000}, 30, 0.3, 0.3)
    assert r.vz < 0


def test_centring_deadband_and_missing_readings():
    assert shield.centring_vz({"up": 1833, "down": 1627}, 300, 0.3) == 0.0
    assert shield.centring_vz({"up": 2000, "down": None}, 300, 0.3) == 0.0
    assert shield.centring_vz({"up": 3000, "down": 500}, 300, 0.3) == pytest.approx(0.3)


@pytest.mark.parametrize("raw_left", [0, 12, 29])
def test_touching_a_wall_triggers_the_reflex(raw_left):
    """A reading below the ToF's 30 mm minimum range is "too close", never unknown:
    from the frame on the wire to the reflex, the drone moves away from the wall."""
    from dronesem.link import codec

    frame = codec.encode_sensor(1, 10, [2000, 1800, 1500, raw_left, 900, 900], [0, 0, 9.81], [0, 0, 0])
    sample = codec.decode_frame(frame).value
    tof = Tof(**sample.tof_mm())
    assert tof.left == 0
    adj = shield.adjust(tof, OFFSETS)
    assert adj["left"] == 0
    r = shield.reflex(adj, 30, 0.3, 0.3)
    assert r is not None and r.sides == ["left"] and r.vy > 0  # away from the left wall


def test_below_minimum_range_is_zero_whatever_the_offset():
    adj = shield.adjust(Tof(front=15, back=29, right=30, left=None, up=2000, down=2000), {s: 0 for s in TOF_SIDES})
    assert adj == {"front": 0, "back": 0, "right": 30, "left": None, "up": 2000, "down": 2000}


def test_slow_zone_scales_the_speed_toward_a_near_side_only():
    adjusted = {"front": 150, "back": 2000, "right": 1800, "left": 1500, "up": 1200, "down": 1100}
    vx, vy, vz, sides = shield.slow_near(0.5, 0.4, 0.0, adjusted, reflex_mm=30, slow_mm=300)
    assert sides == ["front"]
    assert vx == pytest.approx(0.5 * (150 - 30) / 270)  # the linear ramp
    assert (vy, vz) == (0.4, 0.0)  # sideways, toward a far wall: untouched


@pytest.mark.parametrize("side,v,axis", [("front", (0.5, 0, 0), 0), ("back", (-0.5, 0, 0), 0),
                                         ("right", (0, 0.5, 0), 1), ("left", (0, -0.5, 0), 1),
                                         ("up", (0, 0, 0.3), 2), ("down", (0, 0, -0.3), 2)])
def test_slow_zone_stops_the_drone_at_the_reflex_distance_on_every_side(side, v, axis):
    adjusted = {s: 2000 for s in TOF_SIDES}
    adjusted[side] = 30
    out = shield.slow_near(*v, adjusted, reflex_mm=30, slow_mm=300)
    assert out[axis] == 0.0 and out[3] == [side]
    away = tuple(-x for x in v)  # leaving the wall is never slowed
    assert shield.slow_near(*away, adjusted, reflex_mm=30, slow_mm=300)[:3] == away


def test_slow_zone_off_and_missing_readings():
    adjusted = {s: 100 for s in TOF_SIDES}
    assert shield.slow_near(0.5, 0.5, 0.3, adjusted, reflex_mm=30, slow_mm=0) == (0.5, 0.5, 0.3, [])
    assert shield.slow_near(0.5, 0.5, 0.3, {s: None for s in TOF_SIDES}, 30, 300) == (0.5, 0.5, 0.3, [])
