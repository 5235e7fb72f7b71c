"""The depth map's corridor ahead (perception/corridor.py): what the frame would meet
flying straight on, which a door jamb beside the heading hides from every ToF beam."""

import math
import time

import numpy as np
import pytest

from dronesem.bus import Publisher, Subscriber
from dronesem.config import load_config
from dronesem.decide.orchestrator import Orchestrator
from dronesem.decide.rule_policy import RulePolicy
from dronesem.decide.structured_input import build
from dronesem.messages import Depth, Frame, Sensors, Tof
from dronesem.perception import corridor

H, W = 240, 320
F = 120 / math.tan(math.radians(30))  # the simulator's 60° vertical view
CX, CY, PITCH = 160.0, 120.0, 10.0


def _room(wall_m=3.0, jamb=None, floor_below_m=1.2, stray=None):
    """A depth map (along the camera's axis) of a wall ahead, the floor below and, with
    ``jamb=(forward_m, right_from_m, right_to_m)``, a flat jamb face across part of the view."""
    v = (np.arange(H)[:, None] - CY) / F
    u = (np.arange(W)[None, :] - CX) / F
    p = math.radians(PITCH)
    forward_per_z = np.cos(p) - v * np.sin(p)  # level forward distance per metre of depth
    down_per_z = np.sin(p) + v * np.cos(p)
    z = np.where(forward_per_z > 0, wall_m / forward_per_z, np.inf) * np.ones((1, W))
    z = np.minimum(z, np.where(down_per_z > 1e-6, floor_below_m / np.maximum(down_per_z, 1e-6), np.inf))
    if jamb is not None:
        fwd, r0, r1 = jamb
        zj = (fwd / forward_per_z) * np.ones((1, W))
        right = u * zj
        z = np.where((right >= r0) & (right <= r1) & (zj < z), zj, z)
    if stray is not None:
        z[stray] = 0.3
    return z.astype(np.float32)


def _ahead(z, width_m=0.4, height_m=0.3):
    found = corridor.nearest(z, F, F, CX, CY, PITCH, width_m, height_m)
    return None if found is None else found[0]


def test_a_jamb_beside_the_heading_is_in_the_corridor_and_one_outside_it_is_not():
    assert _ahead(_room()) == pytest.approx(3.0, abs=0.01)  # the wall ahead; the floor is below the corridor
    assert _ahead(_room(jamb=(0.6, 0.12, 0.5))) == pytest.approx(0.6, abs=0.01)  # 12 cm right: the frame meets it
    assert _ahead(_room(jamb=(0.6, -0.5, -0.15))) == pytest.approx(0.6, abs=0.01)  # and on the left
    assert _ahead(_room(jamb=(0.6, 0.25, 0.5))) == pytest.approx(3.0, abs=0.01)  # 25 cm right: it flies past
    assert _ahead(_room(jamb=(0.6, 0.12, 0.5)), width_m=0.2) == pytest.approx(3.0, abs=0.01)  # a narrower frame too
    fwd, right = corridor.nearest(_room(jamb=(0.6, 0.12, 0.5)), F, F, CX, CY, PITCH, 0.4, 0.3)
    assert fwd == pytest.approx(0.6, abs=0.01) and 0.12 <= right <= 0.2  # the frame's right side meets it
    assert corridor.nearest(_room(jamb=(0.6, -0.5, -0.15)), F, F, CX, CY, PITCH, 0.4, 0.3)[1] < -0.15


def test_a_stray_pixel_does_not_stop_the_drone_and_an_empty_corridor_says_nothing():
    assert _ahead(_room(stray=(110, 160))) == pytest.approx(3.0, abs=0.01)
    assert _ahead(np.full((H, W), np.nan, np.float32)) is None  # no valid depth
    assert _ahead(_room(), width_m=0) is None  # off


def test_the_corridor_counts_as_the_adjusted_front_does():
    cfg = load_config(None, [])
    # 600 mm ahead of the camera; the front ToF sits 120 mm behind it; 250 mm of offset
    assert corridor.adjusted_ahead_mm(600, cfg) == 600 + 120 - 250
    assert corridor.adjusted_ahead_mm(50, cfg) == 0 and corridor.adjusted_ahead_mm(None, cfg) is None


def test_the_depth_process_publishes_the_corridor_with_a_metric_map():
    from dronesem.perception.depth_node import DepthNode

    node = DepthNode(load_config(overrides=["mode=hardware", f"camera.pitch_deg={PITCH}", "shield.corridor_width_mm=400"]))
    off = DepthNode(load_config(overrides=["mode=hardware", f"camera.pitch_deg={PITCH}", "shield.corridor_width_mm=0"]))
    try:
        frame = Frame(frame_id=3, width=W, height=H, src_stamp=1.0, intrinsics=[F, F, CX, CY])
        z = _room(jamb=(0.6, 0.12, 0.5))
        msg = node._message(frame, z, "metric", "ground-truth", True)
        assert msg.ahead_mm == pytest.approx(600, abs=10) and 120 <= msg.ahead_right_mm <= 200
        half = z[::2, ::2]  # a map at half the frame's size: the intrinsics follow it
        assert node._message(frame, half, "metric", "tof-fit", False).ahead_mm == pytest.approx(600, abs=15)
        assert node._message(frame, z, "relative", "", False).ahead_mm is None  # no metres, no corridor
        assert off._message(frame, z, "metric", "ground-truth", True).ahead_mm is None
    finally:
        node._health.close()
        off._health.close()


def _depth(ahead_mm, right_mm=150, stamp=None):
    z = np.full((24, 32), 3.0, np.float32)
    return Depth(frame_id=1, width=32, height=24, dtype="float32", scale=1.0, kind="metric",
                 conversion="ground-truth", ahead_mm=ahead_mm, ahead_right_mm=None if ahead_mm is None else right_mm,
                 data=z.tobytes(), src_stamp=stamp or time.time())


def _sensors(front=3000, left=1500, right=1500):
    return Sensors(tof_mm=Tof(front=front, back=2000, right=right, left=left, up=800, down=800),
                   accel_mps2=[0.0, 0.0, 9.81], gyro_rps=[0.0, 0.0, 0.0], src_stamp=time.time())


def test_the_rule_policy_slides_away_from_a_jamb_that_no_beam_sees(bus_config):
    """Every beam clear (front 3 m): straight on, with the corridor at 570 mm (a wall met
    at a slant) too. At 370 mm (under rule_stop_mm), 150 mm right of the axis: it slides
    left without turning, so the doorway stays ahead, and flies on once it is clear."""
    from dronesem.decide.rule_policy import SLIDE_SPEED, SLIDE_STEPS

    def decide(policy, depth, **tof):
        j = build(_sensors(**tof), None, None, depth, bus_config)
        return j, policy.decide(j.adjusted, [], bus_config, ahead=j.ahead)

    free, d = decide(RulePolicy(bus_config), _depth(None))
    assert free.ahead is None and d.vx > 0 and d.yaw == 0
    slant, d = decide(RulePolicy(bus_config), _depth(700))
    assert slant.ahead == (700 + 120 - 250, 150) and d.vx > 0 and d.yaw == 0
    policy = RulePolicy(bus_config)
    jamb, d = decide(policy, _depth(500))
    assert jamb.ahead == (370, 150)
    assert (d.vx, d.vy, d.yaw) == (0.0, -SLIDE_SPEED, 0.0) and "on the right beside the front beam" in d.reason
    assert decide(policy, _depth(500, right_mm=-90))[1].vy == SLIDE_SPEED  # on the left: slide right
    _, d = decide(policy, _depth(None))
    assert d.vx > 0 and d.vy == 0 and policy.state.slides == 0  # clear: straight on
    for _ in range(SLIDE_STEPS):
        assert decide(policy, _depth(500))[1].vy == -SLIDE_SPEED
    _, d = decide(policy, _depth(500))
    assert d.vx == 0 and d.yaw != 0 and policy.state.mode.value == "turn"  # slid long enough: turns
    _, d = decide(RulePolicy(bus_config), _depth(500), left=500)  # no room on the left (250 mm)
    assert d.vx == 0 and d.yaw != 0
    turning = RulePolicy(bus_config)
    decide(turning, _depth(None), front=600)  # a wall ahead: it turns
    assert turning.state.mode.value == "turn"
    _, d = decide(turning, _depth(500))  # the beam opens past a jamb: it slides, not turns on
    assert d.vy == -SLIDE_SPEED and d.yaw == 0
    _, d = decide(RulePolicy(bus_config), _depth(500), front=700)  # a wall ahead (450 mm), the corridor as near
    assert d.vy == 0 and d.yaw != 0  # a turn, not a slide
    assert "depth:" in jamb.text and "ahead" not in jamb.text  # J_k itself is as it was


def test_the_shield_slows_a_decision_toward_a_jamb_in_the_corridor(bus_config):
    """Layer 3 takes the nearer of the front beam and the corridor: an LLM decision
    straight ahead with the beam clear is slowed by a jamb the depth map sees."""
    from test_decide_orchestrator import FakeVehicle, ScriptedBackend, running, wait_for

    bus_config["orchestrator"]["decision_hz"] = 10.0
    bus_config["shield"]["corridor_width_mm"] = 400
    backend = ScriptedBackend('{"output":{"vx":0.5,"vy":0.0,"vz":0.0,"yaw":0.0}}')
    pub, depth_pub, sub = Publisher("sensors", bus_config), Publisher("depth", bus_config), Subscriber(
        "commands", bus_config)
    try:
        with running(bus_config, vehicle=FakeVehicle(), backend=backend):
            def feed():
                pub.send(_sensors())
                depth_pub.send(_depth(400))  # 270 mm adjusted: inside the 300 mm slow zone

            c = wait_for(sub, lambda c: c.source == "llm" and "slowed" in c.reason, feed=feed)
            assert c.vx == pytest.approx(0.5 * (270 - 30) / 270)
            assert "slowed: front 270 mm (depth corridor)" in c.reason

            def feed_open():  # the beam sees nothing in range: through a doorway, beside its jamb
                pub.send(_sensors(front=None))
                depth_pub.send(_depth(350))

            c = wait_for(sub, lambda c: c.source == "llm" and "front 220 mm" in c.reason, feed=feed_open)
            assert c.vx == pytest.approx(0.5 * (220 - 30) / 270)
    finally:
        pub.close()
        depth_pub.close()
        sub.close()


def test_between_decisions_the_shield_sends_the_decision_again_slowed_and_sliding(bus_config):
    """At 0.5 m/s the drone flies 0.25 m between two decisions: a jamb seen after one is
    sent goes to the vehicle at once (source "shield"): slower, sliding away from the
    jamb's side, with what is left of its turn by the vehicle's heading."""
    from test_decide_orchestrator import FakeVehicle, ScriptedBackend, running, wait_for

    class TurningVehicle(FakeVehicle):
        now_heading = 1.0

        def heading(self):
            return self.now_heading

    bus_config["orchestrator"]["decision_hz"] = 0.5  # 2 s between decisions: the re-send comes between
    backend = ScriptedBackend('{"output":{"vx":0.5,"vy":0.0,"vz":0.0,"yaw":0.2}}')
    vehicle = TurningVehicle()
    pub, depth_pub, sub = Publisher("sensors", bus_config), Publisher("depth", bus_config), Subscriber(
        "commands", bus_config)
    ahead = [None]
    try:
        with running(bus_config, vehicle=vehicle, backend=backend) as node:
            def feed():
                pub.send(_sensors(front=None))  # the beam sees through the doorway
                depth_pub.send(_depth(ahead[0]))

            c = wait_for(sub, lambda c: c.source == "llm", feed=feed)
            assert (c.vx, c.vy, c.yaw) == pytest.approx((0.5, 0.0, 0.2))
            t_llm = time.monotonic()
            vehicle.now_heading = 1.1  # half the turn made
            ahead[0] = 330  # 200 mm adjusted, on the right of the beam
            c = wait_for(sub, lambda c: c.source == "shield", feed=feed)
            assert time.monotonic() - t_llm < 1.5  # before the next decision
            assert c.vx == pytest.approx(0.5 * (200 - 30) / 270) and c.vy == pytest.approx(-0.15)
            assert c.yaw == pytest.approx(0.1)  # the rest of the turn, not all of it again
            assert "slid left from a jamb 200 mm ahead" in c.reason
            assert c.llm_ms is None and c.raw is None and c.e2e_ms is None  # not the model's answer twice
            sent = vehicle.of("velocity")[-1]
            assert sent[1:] == pytest.approx((c.vx, c.vy, 0.0, 0.1))
            for _ in range(20):  # re-checked at every message: counted only as decisions sent slowed
                feed()
                time.sleep(0.01)
            assert node.counts.get("slowed", 0) <= node.counts["llm"]
    finally:
        pub.close()
        depth_pub.close()
        sub.close()


def test_a_wrong_corridor_setting_is_refused():
    with pytest.raises(Exception, match="corridor_width_mm"):
        Orchestrator(load_config(None, ["shield.corridor_width_mm=-5"]), connect_vehicle=False)


def test_the_free_profile_looks_along_each_bearing():
    z = _room(jamb=(0.6, 0.12, 0.5))
    free = corridor.profile(z, F, F, CX, CY, PITCH, 0.4, 0.3, 5.0)
    n = (len(free) - 1) // 2
    assert len(free) == 2 * n + 1 and n == int(math.degrees(math.atan2(CX, F)) // 5)  # the half view in 5° steps
    at = {k * 5: free[n + k] for k in range(-n, n + 1)}
    assert at[0] == pytest.approx(0.6, abs=0.02)  # the jamb on the right of the heading
    assert at[20] == pytest.approx(0.6, abs=0.1)  # ... and toward it
    assert at[-15] == pytest.approx(3.0 / math.cos(math.radians(15)), abs=0.05)  # left of it: the wall
    # a published profile: between two bearings the nearer counts; outside it nothing is known
    mm = [None if m is None else int(m * 1000) for m in free]
    assert corridor.free_along_mm(mm, 5.0, -2.5) == min(mm[n - 1], mm[n])
    assert corridor.free_along_mm(mm, 5.0, -15.0) == mm[n - 3]
    assert corridor.free_along_mm(mm, 5.0, 5.0 * n + 3) is None and corridor.free_along_mm([], 5.0, 0) is None
    assert corridor.profile(z, F, F, CX, CY, PITCH, 0.4, 0.3, 0.0) == []  # off


def test_the_depth_process_publishes_the_free_profile_by_default():
    from dronesem.perception.depth_node import DepthNode

    node = DepthNode(load_config(overrides=["mode=hardware", f"camera.pitch_deg={PITCH}"]))
    off = DepthNode(load_config(overrides=["mode=hardware", f"camera.pitch_deg={PITCH}", "shield.profile_step_deg=0"]))
    try:
        frame = Frame(frame_id=3, width=W, height=H, src_stamp=1.0, intrinsics=[F, F, CX, CY])
        msg = node._message(frame, _room(jamb=(0.6, 0.12, 0.5)), "metric", "ground-truth", True)
        n = (len(msg.free_mm) - 1) // 2
        assert msg.free_step_deg == 5.0 and msg.free_mm[n] == pytest.approx(600, abs=20)
        assert msg.free_mm[n - 3] == pytest.approx(3106, abs=50)
        assert node._message(frame, _room(), "relative", "", False).free_mm == []  # no metres, no profile
        assert off._message(frame, _room(), "metric", "ground-truth", True).free_mm == []
    finally:
        node._health.close()
        off._health.close()


def test_one_point_is_levelled_as_the_map_is():
    """level_point (a detection's box centre) and level_points (the depth map) are one
    geometry: a pixel's point comes out at the same forward, right and down."""
    z = np.full((H, W), 2.5, dtype=np.float32)
    fwd, right, down = corridor.level_points(z, F, F, CX, CY, PITCH, stride=1)
    row, col = 37, 251
    i = row * W + col
    x, y = (col - CX) / F * 2.5, (row - CY) / F * 2.5
    got = corridor.level_point(x, y, 2.5, math.radians(PITCH))
    assert got == pytest.approx((fwd[i], right[i], down[i]), abs=1e-4)
    # a point 2 m ahead on the optical axis of a camera tilted 10° lies below its level
    f, r, d = corridor.level_point(0.0, 0.0, 2.0, math.radians(10))
    assert (f, r) == pytest.approx((2 * math.cos(math.radians(10)), 0.0)) and d == pytest.approx(2 * math.sin(math.radians(10)))
