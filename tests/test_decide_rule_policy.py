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


# The paper's label of that scene: vx 0, vy +0.5 (right), vz 0, yaw -8.02 deg.
PAPER_LABEL = {"vx": 0.0, "vy": 0.5, "vz": 0.0, "yaw": math.radians(-8.02)}


def test_paper_scene_moves_right_not_left_or_forward(bus_config):
    d = rule_policy.decide(PAPER, PAPER_OBJECTS, bus_config)
    # The translation agrees with the paper's label.
    assert d.vx == PAPER_LABEL["vx"], d  # not forward into the table and sofa
    assert d.vy > 0.0, d  # right (1911 mm) is roomier than left (1243 mm)
    assert d.vz == PAPER_LABEL["vz"]  # up 1833 and bottom 1627 are close enough: centred
    # The yaw deliberately does not (rule_policy's docstring, README "rule policy"):
    # the paper turns slightly counter-clockwise for the room's layout; the policy
    # turns toward the side it moves to, to bring the front ToF round to it.
    assert PAPER_LABEL["yaw"] < 0.0 < d.yaw, d
    assert d.yaw == bus_config["orchestrator"]["rule_turn_rad"]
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


# --- exploring: wall following, doorways, dead ends (RulePolicy keeps the state) ---------------

ROOM = {"front": 2500, "back": 1500, "left": 2500, "right": 600, "up": 900, "down": 900}


def test_follows_the_wall_on_the_right(bus_config):
    pol = rule_policy.RulePolicy(bus_config)
    d = pol.decide(ROOM, [], bus_config)
    assert d.vx > 0 and abs(d.vy) < 0.05 and "following the wall" in d.reason
    far = pol.decide({**ROOM, "right": 1000}, [], bus_config)
    assert far.vx > 0 and far.vy > 0  # drifted off: back toward the wall
    pol.reset()
    near = pol.decide({**ROOM, "right": 250}, [], bus_config)
    assert near.vy < 0  # too close: away from it


def test_wall_coming_closer_yaws_back_parallel(bus_config):
    bus_config["orchestrator"]["rule_align_gain"] = 0.5
    pol = rule_policy.RulePolicy(bus_config)
    pol.decide(ROOM, [], bus_config)
    d = pol.decide({**ROOM, "right": 520}, [], bus_config)  # nearer after a step forward
    assert d.yaw < 0  # turned toward the wall: yaw left
    bus_config["orchestrator"]["rule_align_gain"] = 0.0
    pol.reset()
    pol.decide(ROOM, [], bus_config)
    assert pol.decide({**ROOM, "right": 520}, [], bus_config).yaw == 0.0  # off by default


def test_seeing_through_an_opening_flies_straight(bus_config):
    pol = rule_policy.RulePolicy(bus_config)
    pol.decide(ROOM, [], bus_config)
    d = pol.decide({**ROOM, "right": 900, "front": None}, [], bus_config)  # beyond range ahead
    assert d.vx > 0 and (d.vy, d.yaw) == (0.0, 0.0) and "straight on" in d.reason


def test_doorway_on_the_right_is_passed_then_entered(bus_config):
    pol = rule_policy.RulePolicy(bus_config)
    for _ in range(3):
        pol.decide(ROOM, [], bus_config)
    # the right reading jumps (beyond range through the doorway): fly past its edge, no turn yet
    door = {**ROOM, "right": None}
    d = pol.decide(door, [], bus_config)
    assert d.vx > 0 and d.yaw == 0 and "opening on the right" in d.reason
    assert d.vx <= bus_config["orchestrator"]["rule_door_speed"]
    modes = []
    for _ in range(30):
        d = pol.decide(door, [], bus_config)
        modes.append((pol.state.mode, d.yaw, d.vx))
        if pol.state.mode == "enter":
            break
    assert any(m == "turn_in" and yaw > 0 and vx == 0 for m, yaw, vx in modes)  # turns right in place
    assert modes[-1][0] == "enter"
    d = pol.decide({**door, "front": 3500, "left": 300, "right": 300}, [], bus_config)
    assert d.vx > 0 and "through the opening" in d.reason
    # Off the centre it slides back toward it, but no faster than it flies through: the
    # beams see past the jambs, and the corner on the slide's side is in no beam.
    d = pol.decide({**door, "front": 3500, "left": 1200, "right": 240}, [], bus_config)
    assert d.vy == -bus_config["orchestrator"]["rule_door_speed"] and "through the opening" in d.reason
    d = pol.decide({**door, "front": 3500, "left": 200, "right": 300}, [], bus_config)
    assert d.vy == 0.05  # near the centre: the gentle correction as before


def test_missing_reading_after_a_far_one_is_far(bus_config):
    pol = rule_policy.RulePolicy(bus_config)
    pol.decide({**ROOM, "front": 2800}, [], bus_config)
    d = pol.decide({**ROOM, "front": None}, [], bus_config)  # beyond the ToF range: a doorway ahead
    assert d.vx > 0


def test_dead_end_turns_round_one_way(bus_config):
    pol = rule_policy.RulePolicy(bus_config)
    dead = {"front": 350, "back": 2500, "left": 450, "right": 500, "up": 900, "down": 900}
    yaws = [pol.decide(dead, [], bus_config).yaw for _ in range(6)]
    assert all(y > 0 for y in yaws) or all(y < 0 for y in yaws), yaws  # no dithering left-right
    d = pol.decide(dead, [], bus_config)
    assert (d.vx, abs(d.yaw) > 1.0) == (0.0, True)  # the way out is behind: turning round
    # the way opens after the turn: it flies on
    d = pol.decide({"front": 2500, "back": 350, "left": 500, "right": 450, "up": 900, "down": 900}, [], bus_config)
    assert d.vx > 0


def test_blocked_turn_keeps_its_direction(bus_config):
    pol = rule_policy.RulePolicy(bus_config)
    first = pol.decide({"front": 300, "back": 800, "left": 1800, "right": 1900, "up": 900, "down": 900}, [],
                       bus_config)
    assert first.yaw > 0
    # left now looks a little roomier, but the turn goes on the same way until the front opens
    d = pol.decide({"front": 400, "back": 800, "left": 2000, "right": 1700, "up": 900, "down": 900}, [],
                   bus_config)
    assert d.yaw > 0


def test_same_inputs_same_decisions(bus_config):
    seq = [ROOM, {**ROOM, "right": 700}, {**ROOM, "right": None}, {**ROOM, "front": 500}, PAPER]
    runs = []
    for _ in range(2):
        pol = rule_policy.RulePolicy(bus_config)
        runs.append([(d.vx, d.vy, d.vz, d.yaw, d.reason) for d in (pol.decide(a, [], bus_config) for a in seq)])
    assert runs[0] == runs[1]


# --- the state machine ---------------------------------------------------------------------------

def test_the_six_states_are_an_enum_and_each_a_method(bus_config):
    Mode = rule_policy.Mode
    assert [m.value for m in Mode] == ["seek", "follow", "pass", "turn_in", "enter", "turn"]
    pol = rule_policy.RulePolicy(bus_config)
    assert pol.state.mode is Mode.SEEK
    pol.decide(ROOM, [], bus_config)
    assert pol.state.mode is Mode.FOLLOW
    pol.decide({**ROOM, "front": 300}, [], bus_config)
    assert pol.state.mode is Mode.TURN and pol.state.turn_sign == -1.0  # left is roomier
    # A state's method returns the decision and the next state.
    x = pol._inputs({**ROOM, "front": 300}, [], bus_config, 0.0)
    decision, nxt = pol._turn(x)
    assert isinstance(decision, rule_policy.RuleDecision) and nxt is Mode.TURN and decision.yaw < 0


def test_hand_overs_happen_within_one_call(bus_config, monkeypatch):
    """decide() never calls itself: the end of a wall (FOLLOW to PASS) and a pass
    that cannot go on (PASS to SEEK) hand over inside one decision."""
    pol = rule_policy.RulePolicy(bus_config)
    calls = []
    real = rule_policy.RulePolicy.decide

    def counting(self, *a, **kw):
        calls.append(1)
        return real(self, *a, **kw)

    monkeypatch.setattr(rule_policy.RulePolicy, "decide", counting)
    for _ in range(3):
        pol.decide(ROOM, [], bus_config)
    d = pol.decide({**ROOM, "right": None}, [], bus_config)  # the wall ends: FOLLOW hands over to PASS
    assert pol.state.mode is rule_policy.Mode.PASS and "opening on the right" in d.reason
    # boxed in at the sides: PASS cannot fly on, hands over to SEEK, which decides
    d = pol.decide({**ROOM, "right": None, "left": 150}, [], bus_config)
    assert pol.state.mode in (rule_policy.Mode.SEEK, rule_policy.Mode.FOLLOW) and d.vx == 0.0
    assert len(calls) == 5


def test_memory_names_the_state_the_next_decision_starts_from(bus_config):
    """RulePolicy.memory is J_k's mode line with llm.memory: rule: the state and the
    side it concerns, as the state machine moves through a doorway and a turn."""
    pol = rule_policy.RulePolicy(bus_config)
    assert pol.memory() == "seek"
    pol.decide(ROOM, [], bus_config)
    assert pol.memory() == "follow right"  # the nearer wall, within reach
    door = {**ROOM, "right": None}
    pol.decide(door, [], bus_config)
    assert pol.memory() == "pass right"
    seen = set()
    for _ in range(30):
        pol.decide(door, [], bus_config)
        seen.add(pol.memory())
        if pol.state.mode == "enter":
            break
    assert {"turn in right", "enter"} <= seen
    pol.decide({"front": 300, "back": 800, "left": 1800, "right": 600, "up": 900, "down": 900}, [], bus_config)
    assert pol.memory() == "turn left"  # blocked ahead: toward the roomier side


def test_an_object_below_the_flight_level_does_not_block_the_way(bus_config):
    """A bed (0.6 m tall) seen 1.2 m ahead through a doorway from 1.3 m up lies well below
    the camera: the drone flies over it and the way stays open; a chair's back at the
    camera's level, or the same bed with rule_fly_over_mm 0, still blocks."""
    import copy

    pitch = math.radians(10.0)  # the simulator's camera tilt (sim.camera_pitch_deg)

    def at(name, forward_m, top_below_m, dims):
        # the camera-frame centre of a box whose top lies top_below_m under the camera's level
        down = top_below_m + dims[0] / 2
        y = down * math.cos(pitch) - forward_m * math.sin(pitch)
        z = down * math.sin(pitch) + forward_m * math.cos(pitch)
        return DetectedObject(bbox=[0, 0, 1, 1], score=0.9, class_id=0, class_name=name, center_m=[0.0, y, z],
                              dims_m=dims, distance_m=z)

    bed = at("bed", 1.2, 0.7, [0.6, 1.5, 2.0])
    chair = at("chair", 1.2, 0.0, [0.83, 0.55, 0.59])
    assert rule_policy.below_flight_level(bed, pitch, 0.3)
    assert not rule_policy.below_flight_level(chair, pitch, 0.3)
    assert not rule_policy.below_flight_level(bed, pitch, 0.0)  # 0: every object blocks
    clear = {"left": 1500, "right": 1500, "front": 3000, "back": 1500, "up": 1200, "down": 1000}
    cfg = copy.deepcopy(bus_config)
    cfg["mode"] = "sim"
    cfg["sim"]["camera_pitch_deg"] = 10.0
    d = rule_policy.decide(clear, [bed], cfg)
    assert d.vx > 0.0 and "bed" not in d.reason, d
    d = rule_policy.decide(clear, [chair], cfg)
    assert d.vx == 0.0 and "limited to" in d.reason and "chair" in d.reason, d
    cfg["orchestrator"]["rule_fly_over_mm"] = 0
    d = rule_policy.decide(clear, [bed], cfg)
    assert d.vx == 0.0 and "bed" in d.reason, d


def test_a_doorway_with_both_jambs_near_is_crept_through_not_held_in(bus_config):
    """In a 0.9 m door both side clearances can sit under rule_stop_mm / 2, where the
    speed is 0; with the way on open and neither side inside its offset the drone creeps
    on, centring, instead of edging from one jamb to the other forever. A blocked way on
    or a side inside its offset still holds it."""
    clear = {"left": 190, "right": 115, "front": 3000, "back": 2000, "up": 1200, "down": 1000}
    d = rule_policy.decide(clear, [], bus_config)
    assert d.vx == rule_policy.NARROW_CREEP_SPEED and "creeping on" in d.reason, d
    assert d.vy < 0.0  # toward the roomier left
    d = rule_policy.decide(dict(clear, right=0), [], bus_config)
    assert d.vx == 0.0, d
    d = rule_policy.decide(dict(clear, front=1000), [], bus_config)
    assert d.vx == 0.0, d
    # One jamb near and room on the other side: it edges away first, as before.
    d = rule_policy.decide(dict(clear, right=338, left=151), [], bus_config)
    assert d.vx == 0.0 and "creeping" not in d.reason and "edging away from the left" in d.reason, d
