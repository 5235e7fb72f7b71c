import math

from dronesem.decide import rule_policy
from dronesem.messages import DetectedObject

# The paper's example scene (Central LLM Performance), clearances as the policy sees them.
PAPER = {"left": 1243, "right": 1911, "front": 3592, "back": 1531, "up": 1833, "down": 1627}


def obj(name, x, z, dims, yaw_deg=0.0, dist=None):
    return DetectedObject(bbox=[0, 0, 1, 1], score=0.9, class_id=0, class_name=name,
                          center_m=[x, 0.0, z], dims_m=dims, yaw_rad=math.radians(yaw_deg), distance_m=dist)


PAPER_OBJECTS = [
    obj("sofa", -0.9, 3.5, [0.503, 0.462, 0.501], 104.85, 3.613),
    obj("table", 0.1, 1.98, [1.343, 0.692, 1.761], 101.99, 1.987),
    obj("table_decors", 0.1, 1.99, [0.201, 0.202, 0.103], 101.99, 1.993),
    obj("pillows", -0.9, 3.5, [0.403, 0.401, 0.202], 104.85, 3.627),
]


def test_paper_scene_moves_right_not_left_or_forward(bus_config):
    d = rule_policy.decide(PAPER, PAPER_OBJECTS, bus_config)
    assert d.vx <= 0.0, d  # not forward into the table and sofa
    assert d.vy > 0.0, d  # right (1911 mm) is roomier than left (1243 mm)
    assert d.vz == 0.0  # up 1833 and bottom 1627 are close enough: centred
    assert d.yaw >= 0.0  # turning toward the free side, never toward the sofa
    assert d.target == "right"
    assert "table" in d.reason


def test_paper_scene_after_shield_offsets(bus_config):
    from dronesem.decide import shield
    from dronesem.messages import Tof

    adj = shield.adjust(Tof(**PAPER), bus_config["shield"]["offsets_mm"])
    d = rule_policy.decide(adj, PAPER_OBJECTS, bus_config)
    assert d.vx <= 0.0 and d.vy > 0.0


def test_open_front_flies_forward(bus_config):
    d = rule_policy.decide(PAPER, [], bus_config)
    assert d.target == "front" and d.vx > 0 and d.vy == 0


def test_slows_down_near_objects(bus_config):
    far = rule_policy.decide({**PAPER, "front": 4000, "left": 3000, "right": 3000}, [], bus_config)
    near = rule_policy.decide({**PAPER, "front": 900, "left": 500, "right": 500, "back": 300}, [], bus_config)
    assert far.vx > near.vx > 0


def test_boxed_in_turns_in_place(bus_config):
    d = rule_policy.decide({"front": 100, "back": 100, "left": 200, "right": 300, "up": 500, "down": 500},
                           [], bus_config)
    assert (d.vx, d.vy) == (0.0, 0.0) and d.yaw > 0


def test_vertical_centring(bus_config):
    assert rule_policy.decide({**PAPER, "up": 2500, "down": 500}, [], bus_config).vz > 0
    assert rule_policy.decide({**PAPER, "up": 300, "down": 2000}, [], bus_config).vz < 0


def test_back_is_roomiest_turns_instead_of_reversing(bus_config):
    d = rule_policy.decide({"front": 500, "back": 3000, "left": 600, "right": 700, "up": 900, "down": 900},
                           [], bus_config)
    assert d.vx == 0 and abs(d.yaw) > 1.0


def test_no_readings_holds(bus_config):
    d = rule_policy.decide({s: None for s in PAPER}, [], bus_config)
    assert (d.vx, d.vy, d.yaw) == (0.0, 0.0, 0.0)


def test_limits_respected(bus_config):
    lim = bus_config["limits"]
    for adj in (PAPER, {**PAPER, "front": 9000}, {**PAPER, "up": 9000, "down": 0}):
        d = rule_policy.decide(adj, PAPER_OBJECTS, bus_config)
        assert abs(d.vx) <= lim["vxy"] and abs(d.vy) <= lim["vxy"] and abs(d.vz) <= lim["vz"]
        assert abs(d.yaw) <= lim["yaw"]
