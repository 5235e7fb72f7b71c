"""The near memory (decide/near_memory.py) and the slow zone it feeds
(decide/shield.py ``slow_near_points``): a door jamb that left the camera's view
still slows the frame's corner that would meet it."""

import math
import time

import numpy as np
import pytest

from dronesem.config import load_config
from dronesem.decide import shield
from dronesem.decide.near_memory import NearMemory
from dronesem.messages import Frame
from dronesem.perception import corridor
from test_corridor import CX, CY, F, H, PITCH, W, _room

HALF = 0.16  # the default frame's half side
MARGIN = 250 - 160  # the sides' offset beyond its edge


def test_the_scan_is_the_nearest_surface_at_the_cameras_level_per_bearing():
    z = _room(jamb=(0.6, 0.12, 0.5))
    pts = corridor.level_points(z, F, F, CX, CY, PITCH)
    half = corridor.half_view_deg(W, F, CX)
    scan = corridor.scan_in(pts, half, 0.3, 2.5)
    n = (len(scan) - 1) // 2
    assert len(scan) == 2 * n + 1 and n == int(half // 2.5)
    at = dict(zip(corridor.profile_bearings_deg(len(scan), 2.5), scan))
    assert at[-20.0] == pytest.approx(3.0 / math.cos(math.radians(20)), rel=0.02)  # the wall, level
    assert at[30.0] == pytest.approx(0.6 / math.cos(math.radians(30)), rel=0.03)  # the jamb on the right
    assert at[0.0] == pytest.approx(3.0, rel=0.02)  # the floor lies below the band: not a surface ahead
    assert corridor.scan_in(pts, half, 0.3, 0.0) == []  # off


def test_the_depth_process_publishes_the_scan_by_default():
    from dronesem.perception.depth_node import DepthNode

    node = DepthNode(load_config(overrides=["mode=hardware", f"camera.pitch_deg={PITCH}"]))
    off = DepthNode(load_config(overrides=["mode=hardware", f"camera.pitch_deg={PITCH}", "shield.scan_step_deg=0"]))
    try:
        frame = Frame(frame_id=3, width=W, height=H, src_stamp=1.0, intrinsics=[F, F, CX, CY])
        msg = node._message(frame, _room(), "metric", "ground-truth", True)
        n = (len(msg.scan_mm) - 1) // 2
        assert msg.scan_step_deg == 2.5 and msg.scan_mm[n] == pytest.approx(3000, abs=40)
        assert node._message(frame, _room(), "relative", "", False).scan_mm == []  # no metres, no scan
        assert off._message(frame, _room(), "metric", "ground-truth", True).scan_mm == []
    finally:
        node._health.close()
        off._health.close()


def _scan_of(points_body, step=2.5, half_deg=37.5, camera_fwd=0.12):
    """A scan (mm from the camera) that sees the given (forward, right) points from the centre."""
    bearings = corridor.profile_bearings_deg(2 * int(half_deg // step) + 1, step)
    scan = [None] * len(bearings)
    for f, r in points_body:
        fc = f - camera_fwd
        b = math.degrees(math.atan2(r, fc))
        i = int(round(b / step)) + (len(bearings) - 1) // 2
        if fc > 0 and 0 <= i < len(bearings):
            scan[i] = int(round(math.hypot(fc, r) * 1000))
    return scan


def test_a_jamb_is_kept_once_it_leaves_the_view_and_forgotten_when_it_is_seen_gone():
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12)
    mem.track(0.0, (0.0, 0.0, 0.0))  # at the origin, facing north
    assert mem.observe(_scan_of([(1.0, 0.3)]), 2.5, 0.0, 0.0) == 1  # a jamb 1 m ahead, 0.3 m right
    mem.track(0.8, (0.8, 0.0, 0.0))  # flown 0.8 m north: the jamb 0.2 m ahead, out of the view
    mem.observe(_scan_of([]), 2.5, 0.8, 0.8)
    (f, r), = mem.near(0.8)
    assert (f, r) == pytest.approx((0.2, 0.3), abs=0.02)
    mem.track(1.0, (0.8, 0.0, math.pi / 2))  # turned to face east: the point now left behind ... no: behind-right
    assert mem.near(1.0)[0] == pytest.approx((0.3, -0.2), abs=0.02)
    # facing it again, a scan that sees nothing there: gone (a person walked off, a wrong pixel)
    mem.track(1.1, (0.0, 0.0, 0.0))
    mem.observe(_scan_of([]), 2.5, 1.1, 1.1)
    assert mem.near(1.1) == []


def test_points_expire_and_nothing_is_kept_without_a_position():
    mem = NearMemory(keep_s=2.0, camera_offset_fwd_m=0.12)
    mem.track(0.0, (0.0, 0.0, 0.0))
    mem.observe(_scan_of([(1.0, 0.3)]), 2.5, 0.0, 0.0)
    mem.track(1.0, (0.0, 0.0, math.pi))  # facing away: it is out of view, kept
    assert len(mem.near(1.0)) == 1
    for i in range(1, 16):  # flying south at 0.2 m/s
        mem.track(1.0 + 0.1 * i, (-0.02 * i, 0.0, math.pi))
    assert mem.near(2.5) == []  # 2 s of moving after it was last seen
    mem.track(3.0, (0.0, 0.0, 0.0))
    mem.observe(_scan_of([(1.0, 0.3)]), 2.5, 3.0, 3.0)
    mem.track(3.1, None)  # the position lost: a point placed by a guess would stop the drone at nothing
    assert mem.near(3.1) == [] and len(mem) == 0
    assert mem.observe(_scan_of([(1.0, 0.3)]), 2.5, 3.1, 3.1) == 0
    assert not NearMemory(keep_s=0.0, camera_offset_fwd_m=0.12).enabled


def test_a_point_is_kept_while_the_drone_holds_still_beside_it():
    # seed 8: the LLM held the frame beside a jamb for 8 s, slowed by its points; once they
    # expired, its next sideways answer met the jamb
    mem = NearMemory(keep_s=2.0, camera_offset_fwd_m=0.12)
    mem.track(0.0, (0.0, 0.0, 0.0))
    mem.observe(_scan_of([(1.0, 0.3)]), 2.5, 0.0, 0.0)
    mem.track(0.8, (0.8, 0.0, 0.0))  # flown up to it: 0.2 m ahead, out of the view
    mem.observe(_scan_of([]), 2.5, 0.8, 0.8)
    t = 0.8
    while t < 5.7:  # hovering, the position trembling by a few millimetres
        t += 0.05
        mem.track(t, (0.8 + 0.003 * math.sin(40 * t), 0.002 * math.cos(33 * t), 0.01 * math.sin(7 * t)))
    assert len(mem.near(t)) == 1  # 4.9 s still: the moving clock ran for well under 2 s
    assert mem.moving_s < 1.5
    while t < 6.2:
        t += 0.05
        mem.track(t, (0.8, 0.0, 0.0))
    assert mem.near(t) == []  # still for 3 x keep_s: dropped all the same (a person may have left)


def test_a_scan_is_placed_where_its_frame_was_captured():
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12)
    for i in range(5):  # flying north at 1 m/s, poses at 10 Hz
        mem.track(i * 0.1, (i * 0.1, 0.0, 0.0))
    mem.observe(_scan_of([(1.0, 0.0)]), 2.5, 0.1, 0.4)  # seen from 0.1 m, arrived at 0.4 s
    assert mem.near(0.4)[0] == pytest.approx((0.7, 0.0), abs=0.01)  # 1.1 m north, the drone at 0.4 m


def _beams(front=None, right=None, back=None, left=None):
    return {"front": front, "right": right, "back": back, "left": left}


def test_a_beams_reading_is_kept_as_an_arc_across_its_cone_that_no_scan_erases():
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12, beam_fov_deg=25.0)
    assert mem.keeps_beams and not NearMemory(8.0, 0.12).keeps_beams
    mem.track(0.0, (0.0, 0.0, 0.0))
    assert mem.observe_beams(_beams(front=300), 0.0) == 5
    pts = sorted(mem.near(0.0), key=lambda p: p[1])
    assert [math.hypot(*p) for p in pts] == pytest.approx([0.3] * 5, abs=0.02)  # from the centre
    assert math.degrees(math.atan2(pts[0][1], pts[0][0])) == pytest.approx(-12.5, abs=3)
    assert math.degrees(math.atan2(pts[-1][1], pts[-1][0])) == pytest.approx(12.5, abs=3)
    # the network's scan reads the same bearings 1.5 m off (a jamb against the room behind):
    # the camera's scan replaces its own points, never the beam's
    mem.observe(_scan_of([(1.5, 0.0)]), 2.5, 0.0, 0.0)
    assert sum(1 for f, r in mem.near(0.0) if math.hypot(f, r) < 0.35) == 5
    # the sides: right 90 deg, left -90, back 180; nothing beyond the memory's reach
    mem.observe_beams(_beams(right=400, left=2000), 0.1)
    right = [p for p in mem.near(0.1) if p[1] > 0.3]
    assert len(right) == 5 and all(abs(f) < 0.1 for f, _ in right)
    assert not [p for p in mem.near(0.1) if p[1] < -0.2]


def test_a_reading_that_reaches_past_the_kept_hits_clears_its_cone_only():
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12, beam_fov_deg=25.0)
    mem.track(0.0, (0.0, 0.0, 0.0))
    mem.observe_beams(_beams(front=300, right=400), 0.0)
    mem.observe_beams(_beams(front=None), 0.1)  # no reading: clears nothing
    assert len(mem.near(0.1)) == 10
    mem.observe_beams(_beams(front=320), 0.2)  # within the noise of the hits: kept
    assert sum(1 for f, r in mem.near(0.2) if f > 0.2) >= 5
    mem.observe_beams(_beams(front=2500), 0.3)  # the beam reaches past them: nothing there now
    assert [p for p in mem.near(0.3) if p[0] > 0.2] == []
    assert len([p for p in mem.near(0.3) if p[1] > 0.3]) == 5  # the right beam's hits are not in that cone
    mem.observe_beams(_beams(front=20), 0.4)  # under the sensor's minimum: at its minimum range
    assert min(math.hypot(*p) for p in mem.near(0.4)) == pytest.approx(0.03, abs=0.02)
    mem.observe_beams(_beams(), 0.5, far=["front"])  # out of range: nothing within its reach
    assert [p for p in mem.near(0.5) if abs(p[1]) < 0.2] == [] and len(mem.near(0.5)) == 5


def test_the_beams_are_taken_at_most_every_period():
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12, beam_fov_deg=25.0)
    mem.track(0.0, (0.0, 0.0, 0.0))
    assert mem.observe_beams(_beams(front=300), 0.0) == 5
    assert mem.observe_beams(_beams(front=600), 0.01) == 0  # 100 Hz sensors: every 5th is taken
    assert mem.observe_beams(_beams(front=600), 0.06) == 5


def test_a_jamb_the_front_beam_met_stops_the_corner_after_a_turn_the_network_misreads():
    """Traced with the trained network (seed 0, 79 s): the front beam met the door jamb
    46 mm off, the drone turned 12 degrees left and the beam looked through the doorway,
    the network read the jamb at the right edge 1.1 m off (0.2 m true), and a forward
    answer put the front-right corner on it. Kept from the beam, the jamb stops it."""
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12, beam_fov_deg=25.0)
    mem.track(0.0, (0.0, 0.0, 0.0))
    mem.observe_beams(_beams(front=296), 0.0)  # 46 mm beyond the offset
    heading = math.radians(-12.0)  # turned left (clockwise from north is positive)
    mem.track(0.5, (0.0, 0.0, heading))
    mem.observe(_scan_of([(1.1, 0.25)]), 2.5, 0.5, 0.5)  # what the network said at the right edge
    mem.observe_beams(_beams(front=2500), 0.5)  # through the doorway: its cone is past the jamb
    kept = [p for p in mem.near(0.5) if math.hypot(*p) < 0.4]
    assert kept and all(r > 0 for _, r in kept)  # ahead and to the right now
    s = shield.slow_near_points(0.5, 0.0, 0.0, mem.near(0.5), HALF, MARGIN, 30, 150)
    assert s.vx < 0.05 and s.nearest_mm is not None  # without the beam's hits it flew on at 0.5
    without = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12)
    without.track(0.5, (0.0, 0.0, heading))
    without.observe(_scan_of([(1.1, 0.25)]), 2.5, 0.5, 0.5)
    assert shield.slow_near_points(0.5, 0.0, 0.0, without.near(0.5), HALF, MARGIN, 30, 150).vx == 0.5


def test_box_gap_measures_from_the_frames_edge():
    assert shield.box_gap(0.5, 0.0, HALF) == pytest.approx((0.34, 1.0, 0.0))
    gap, nf, nr = shield.box_gap(0.26, 0.26, HALF)
    assert gap == pytest.approx(0.1 * math.sqrt(2)) and (nf, nr) == pytest.approx((math.sqrt(0.5),) * 2)
    assert shield.box_gap(0.1, 0.0, HALF)[0] == 0.0  # inside the frame


def test_a_jamb_at_the_front_corner_slows_the_drone_toward_it_and_lets_it_slide_past():
    # the hall door of the trials: the jamb 0.2 m ahead and 0.23 m right of the centre
    m = shield.slow_near_points(0.5, 0.1, 0.0, [(0.2, 0.23)], HALF, MARGIN, 30, 300)
    gap = shield.box_gap(0.2, 0.23, HALF)[0] * 1000 - MARGIN
    assert m.nearest_mm == round(gap) and gap < 30  # inside the reflex distance: nothing toward it
    _, nf, nr = shield.box_gap(0.2, 0.23, HALF)
    assert m.vx * nf + m.vy * nr == pytest.approx(0.0, abs=1e-9)
    assert m.vy < 0 and m.vx > 0  # it slides left past the jamb
    # farther off, part of the speed toward it is left; a point behind or beside a
    # velocity that runs along it does not slow the drone at all
    far = shield.slow_near_points(0.5, 0.0, 0.0, [(0.45, 0.35)], HALF, MARGIN, 30, 300)
    assert 0.3 < far.vx < 0.5
    assert shield.slow_near_points(0.5, 0.0, 0.0, [(-0.3, 0.0)], HALF, MARGIN, 30, 300).nearest_mm is None
    beside = shield.slow_near_points(0.5, 0.0, 0.0, [(0.0, 0.3)], HALF, MARGIN, 30, 300)
    assert (beside.vx, beside.vy) == (0.5, 0.0)
    assert shield.slow_near_points(0.5, 0.0, 0.0, [(2.0, 0.0)], HALF, MARGIN, 30, 300).vx == 0.5  # out of the zone


def test_a_jamb_just_behind_the_centre_slows_a_sideways_answer_but_no_turn():
    # seed 8's collision: the LLM flew right at 0.1 m/s into the living room's jamb,
    # 5 cm behind the frame's centre, past the side beam's narrow cone
    jamb = [(-0.05, HALF + 0.03)]
    side = shield.slow_near_points(0.0, 0.1, 0.0, jamb, HALF, MARGIN, 30, 300)
    assert side.nearest_mm is not None and side.vy < 0.1 * 0.2
    back = shield.slow_near_points(-0.3, 0.0, 0.0, [(-(HALF + 0.05), 0.0)], HALF, MARGIN, 30, 300)
    assert -0.3 < back.vx <= 0.0
    ahead = shield.slow_near_points(0.5, 0.0, 0.0, jamb, HALF, MARGIN, 30, 300)
    assert (ahead.vx, ahead.vy, ahead.nearest_mm) == (0.5, 0.0, None)  # forward runs along it
    turn = shield.slow_near_points(0.0, 0.0, 0.4, [(-0.12, 0.26)], HALF, MARGIN, 30, 300)
    assert not turn.turn_cut and turn.yaw == 0.4


def test_a_wall_of_many_points_slows_the_drone_as_one_point_does():
    one = shield.slow_near_points(0.5, 0.0, 0.0, [(0.3, 0.4)], HALF, MARGIN, 30, 300)
    wall = shield.slow_near_points(0.5, 0.0, 0.0, [(0.3 + 0.005 * i, 0.4) for i in range(-3, 4)],
                                   HALF, MARGIN, 30, 300)
    assert one.vx < 0.5 and wall.vx == pytest.approx(one.vx, abs=0.03)  # capped, not compounded
    assert one.nearest_right_m == pytest.approx(0.4)  # the side it lies on: the side to slide from


def test_a_turn_that_would_sweep_a_corner_into_a_point_is_cut():
    # a jamb beside the front half of the right side (the hall door of the trials):
    # turning right swings the front-right corner into it, turning left swings it away
    right = shield.slow_near_points(0.0, 0.0, 0.4, [(0.12, 0.26)], HALF, MARGIN, 30, 300)
    assert right.turn_cut and right.yaw == 0.0
    left = shield.slow_near_points(0.0, 0.0, -0.4, [(0.12, 0.26)], HALF, MARGIN, 30, 300)
    assert not left.turn_cut and left.yaw == -0.4
    # beside the middle of a side, either turn brings a corner nearer
    assert shield.slow_near_points(0.0, 0.0, -0.4, [(0.0, 0.26)], HALF, MARGIN, 30, 300).turn_cut
    # off the corner's diagonal, either turn draws the corner back from it
    assert not shield.slow_near_points(0.0, 0.0, 0.4, [(0.22, 0.22)], HALF, MARGIN, 30, 300).turn_cut
    # a part of the turn is kept where it keeps the corner out of the reflex distance
    part = shield.slow_near_points(0.0, 0.0, 0.4, [(0.12, 0.31)], HALF, MARGIN, 30, 300)
    assert part.turn_cut and 0.0 < part.yaw < 0.4
    # in the middle of a 1 m doorway the jambs are 0.5 m off: turning is free
    free = shield.slow_near_points(0.0, 0.0, 0.4, [(0.0, 0.5), (0.0, -0.5)], HALF, MARGIN, 30, 300)
    assert not free.turn_cut and free.yaw == 0.4


def _fly_past_a_jamb(bus_config, jamb, decision, yaw=0.0):
    """Over real sockets: the depth process's scan sees a jamb at ``jamb`` (forward,
    right from the centre); the vehicle then jumps 0.8 m north, which puts the jamb
    beside the front corner, out of the view. Returns the first command whose reason
    names the near memory."""
    from test_corridor import _sensors
    from test_decide_orchestrator import FakeVehicle, ScriptedBackend, running, wait_for

    from dronesem.bus import Publisher, Subscriber
    from dronesem.messages import Depth

    class FlyingVehicle(FakeVehicle):
        pos = (0.0, 0.0)

        def heading(self):
            return 0.0

        def position(self):
            return self.pos

    def depth(scan):
        z = np.full((24, 32), 3.0, np.float32)
        return Depth(frame_id=1, width=32, height=24, dtype="float32", scale=1.0, kind="metric",
                     conversion="ground-truth", scan_mm=scan, scan_step_deg=2.5, data=z.tobytes(),
                     src_stamp=time.time())

    bus_config["orchestrator"]["decision_hz"] = 10.0
    vx, vy = decision
    backend = ScriptedBackend(f'{{"output":{{"vx":{vx},"vy":{vy},"vz":0.0,"yaw":{yaw}}}}}')
    vehicle = FlyingVehicle()
    pub, depth_pub, sub = Publisher("sensors", bus_config), Publisher("depth", bus_config), Subscriber(
        "commands", bus_config)
    scan = [_scan_of([(jamb[0] + 0.8, jamb[1])])]
    try:
        with running(bus_config, vehicle=vehicle, backend=backend) as node:
            def feed():
                pub.send(_sensors(front=None))
                depth_pub.send(depth(scan[0]))

            wait_for(sub, lambda c: c.source == "llm", feed=feed)
            wait_for(sub, lambda c: len(node.near) > 0, feed=feed)
            vehicle.pos = (0.8, 0.0)
            # a real vehicle moves on between frames; here the scans after the jump must be
            # placed at the new pose, so the orchestrator takes it in first

            def moved(_):
                try:
                    return node.near.pose_at(time.monotonic()) == (0.8, 0.0, 0.0)
                except RuntimeError:  # the orchestrator's thread changed the history meanwhile
                    return False

            wait_for(sub, moved, feed=feed)
            scan[0] = _scan_of([])
            return wait_for(sub, lambda c: c.source in ("llm", "shield") and "near memory" in c.reason, feed=feed)
    finally:
        pub.close()
        depth_pub.close()
        sub.close()


def test_the_orchestrator_slows_a_decision_by_a_jamb_the_camera_no_longer_sees(bus_config):
    """The jamb 0.2 m ahead and 0.23 m right of the centre (inside the reflex distance of
    the front-right corner): the LLM's forward-right decision goes out with nothing
    toward it, left off it at least at the slide's 0.15 m/s, and the reason says so."""
    c = _fly_past_a_jamb(bus_config, (0.2, 0.23), (0.5, 0.1))
    assert c.vx < 0.5 and c.vy <= -0.15 + 1e-6
    assert "beside the frame (near memory)" in c.reason


def test_a_forward_decision_slides_off_a_jamb_at_the_front_corner(bus_config):
    """Farther off (0.25 m ahead, 0.32 m right) the slow band leaves most of the forward
    speed, and the decision slides left at 0.15 m/s: it threads the doorway."""
    c = _fly_past_a_jamb(bus_config, (0.25, 0.32), (0.5, 0.0))
    assert 0.3 < c.vx < 0.5 and c.vy == pytest.approx(-0.15)
    assert "slid left from it" in c.reason


def test_a_turn_in_place_refused_by_a_jamb_steps_away_to_make_room(bus_config):
    """The LLM turns right in place with a jamb beside the front-right corner: the turn
    is refused, and instead of standing still (the same answer comes again) the drone
    steps left, away from the jamb, until the turn clears."""
    c = _fly_past_a_jamb(bus_config, (0.12, 0.26), (0.0, 0.0), yaw=0.4)
    assert c.yaw == pytest.approx(0.0) and "a corner would meet a point" in c.reason
    assert c.vy < -0.05 and c.vx <= 1e-6 and "to make room for the turn" in c.reason


def test_a_turn_whose_velocity_the_shield_stops_also_steps_away(bus_config):
    """Seed 5: the LLM asked to slide toward a jamb and turn the same way; the slide was
    slowed to nothing and the turn refused, and the drone stood 20 s. Stopped whole like
    a turn in place, it steps away from the jamb too."""
    c = _fly_past_a_jamb(bus_config, (0.12, 0.26), (0.0, 0.1), yaw=0.4)
    assert c.yaw == pytest.approx(0.0) and "a corner would meet a point" in c.reason
    assert c.vy < -0.05 and "to make room for the turn" in c.reason


def test_without_room_to_turn_the_refused_turn_stands_still(bus_config):
    bus_config["shield"]["room_to_turn_mps"] = 0.0
    c = _fly_past_a_jamb(bus_config, (0.12, 0.26), (0.0, 0.0), yaw=0.4)
    assert c.yaw == pytest.approx(0.0) and (c.vx, c.vy) == (0.0, 0.0) and "make room" not in c.reason


def test_a_turn_refused_whole_gives_the_way_away_from_the_point():
    """A jamb beside the front half of the right side refuses a right turn in place;
    the result says which way is away from it (to the left), so the drone can make
    room. A turn only shortened, or one that is free, has no such way."""
    blocked = shield.slow_near_points(0.0, 0.0, 0.4, [(0.12, 0.26)], HALF, MARGIN, 30, 300)
    assert blocked.turn_cut and blocked.yaw == 0.0
    fwd, right = blocked.away
    assert fwd <= 0 and right < 0 and math.hypot(fwd, right) == pytest.approx(1.0)
    assert shield.slow_near_points(0.0, 0.0, -0.4, [(0.12, 0.26)], HALF, MARGIN, 30, 300).away is None
    assert shield.slow_near_points(0.0, 0.0, 0.4, [(0.12, 0.31)], HALF, MARGIN, 30, 300).away is None


def _fly_at_a_jamb_only_the_beam_met(bus_config):
    """The orchestrator flying the trace of seed 0: the front beam reads the jamb 46 mm
    beyond its offset, the drone turns 12 degrees left, the beam looks through the
    doorway (2.5 m) and the map's scan sees nothing near. Returns the first forward
    command after the turn."""
    from test_corridor import _sensors
    from test_decide_orchestrator import FakeVehicle, ScriptedBackend, running, wait_for

    from dronesem.bus import Publisher, Subscriber
    from dronesem.messages import Depth

    class TurningVehicle(FakeVehicle):
        head = 0.0

        def heading(self):
            return self.head

        def position(self):
            return (0.0, 0.0)

    far = np.full((24, 32), 3.0, np.float32)
    depth = Depth(frame_id=1, width=32, height=24, dtype="float32", scale=1.0, kind="metric",
                  conversion="model", scan_mm=_scan_of([]), scan_step_deg=2.5, data=far.tobytes(),
                  src_stamp=time.time())
    bus_config["orchestrator"]["decision_hz"] = 10.0
    vehicle = TurningVehicle()
    backend = ScriptedBackend('{"output":{"vx":0.5,"vy":0.0,"vz":0.0,"yaw":0.0}}')
    pub, depth_pub, sub = Publisher("sensors", bus_config), Publisher("depth", bus_config), Subscriber(
        "commands", bus_config)
    front = [296]
    try:
        with running(bus_config, vehicle=vehicle, backend=backend) as node:
            def feed():
                pub.send(_sensors(front=front[0]))
                depth_pub.send(depth)

            wait_for(sub, lambda c: c.source == "llm", feed=feed)
            kept = len(node.near)
            vehicle.head = math.radians(-12.0)
            front[0] = 2500
            wait_for(sub, lambda c: node.near.pose_at(time.monotonic()) == (0.0, 0.0, vehicle.head), feed=feed)
            time.sleep(0.2)
            return kept, wait_for(sub, lambda c: c.source in ("llm", "shield"), feed=feed)
    finally:
        pub.close()
        depth_pub.close()
        sub.close()


def test_the_orchestrator_keeps_the_front_beams_jamb_after_a_turn(bus_config):
    kept, c = _fly_at_a_jamb_only_the_beam_met(bus_config)
    assert kept >= 5
    assert c.vx < 0.1 and "near memory" in c.reason


def test_without_the_beams_kept_the_same_answer_flies_on(bus_config):
    bus_config["shield"]["memory_tof"] = False
    kept, c = _fly_at_a_jamb_only_the_beam_met(bus_config)
    assert kept == 0 and c.vx == pytest.approx(0.5)
