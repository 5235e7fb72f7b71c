"""The pad approach (decide/pad_approach.py): the line check, facing the pad, dead
reckoning by the set-points sent, cut boxes and stalls."""

import math

import numpy as np
import pytest

from dronesem.config import load_config
from dronesem.decide.pad_approach import PadApproach, Sighting, cut_by_border
from dronesem.messages import Depth, DetectedObject, Detections

PITCH = math.radians(10.0)  # the simulator's camera pitch (sim.camera_pitch_deg)


def _pad_at(forward_m, right_m, bbox=(100, 100, 140, 130), size=(320, 240)):
    """Detections of a pad on the floor at a body-frame point, 1.1 m below the camera."""
    # the inverse of body_position: camera frame of a point `forward` ahead, 1.1 m down
    y_level, f = 1.1, forward_m
    z = f * math.cos(PITCH) + y_level * math.sin(PITCH)
    y = y_level * math.cos(PITCH) - f * math.sin(PITCH)
    obj = DetectedObject(bbox=list(bbox), score=0.9, class_id=80, class_name="landing_pad",
                         center_m=[right_m, y, z])
    return Detections(frame_id=1, objects=[obj], width=size[0], height=size[1])


def _depth(free_mm, step=5.0):
    return Depth(frame_id=1, width=4, height=4, dtype="float32", scale=1.0, kind="metric",
                 conversion="ground-truth", free_mm=free_mm, free_step_deg=step,
                 data=np.zeros((4, 4), np.float32).tobytes())


@pytest.fixture
def approach():
    """An approach with an instant vehicle (no lag): the travel is the set-points'."""
    return PadApproach(load_config(None, ["mission.approach_lag_s=0", "sim.camera_offset_fwd_m=0"]))


def test_the_pad_is_placed_in_the_body_frame(approach):
    assert approach.sighting(_pad_at(2.0, 0.3), 0.0) is Sighting.PLACED
    t = approach.target
    assert t.forward_m == pytest.approx(2.0, abs=1e-6) and t.right_m == pytest.approx(0.3)


def test_it_turns_to_face_a_pad_off_the_heading_then_flies_at_it(approach):
    approach.sighting(_pad_at(2.0, 2.0), 0.0)  # 45° right
    assert approach.command(0.0) == (0.0, 0.0, 0.0)  # first it stops: no turn at speed
    approach.sent(0.0, 0.0, 0.0, 0.0)
    vx, vy, yaw = approach.command(0.0)
    assert (vx, vy) == (0.0, 0.0) and yaw == pytest.approx(0.5)  # mission.approach_turn_rad a set-point
    approach.sent(vx, vy, yaw, 0.0)
    assert math.degrees(approach.target.bearing_rad) == pytest.approx(45 - math.degrees(0.5), abs=0.01)
    vx, vy, yaw = approach.command(0.5)
    approach.sent(vx, vy, yaw, 0.5)
    assert abs(approach.target.bearing_rad) < math.radians(10)  # faced: within approach_face_deg
    vx, vy, yaw = approach.command(1.0)
    assert math.hypot(vx, vy) == pytest.approx(0.3) and vx > 0.29  # mission.approach_speed, straight on
    assert approach.target.distance_m == pytest.approx(math.hypot(2, 2), abs=1e-6)  # turning moves it not


def test_it_dead_reckons_the_set_points_sent_and_lands_near_the_pad(approach):
    approach.sighting(_pad_at(1.0, 0.0), 0.0)
    approach.command(0.0)  # the stop
    approach.sent(*approach.command(0.0), 0.0)
    assert approach.command(2.0) == pytest.approx((0.3, 0.0, 0.0))  # 0.6 m flown: 0.4 m to go
    assert approach.target.distance_m == pytest.approx(0.4)
    approach.sent(0.1, 0.0, 0.0, 2.0)  # the slow zone cut it to a third: that is what counts
    approach.command(4.0)
    assert approach.target.distance_m == pytest.approx(0.2)
    approach.sent(0.0, 0.0, 0.0, 4.0)  # a hover (the reflex cleared) moves it not
    approach.command(9.0)
    assert approach.target.distance_m == pytest.approx(0.2)
    approach.sent(0.3, 0.0, 0.0, 9.0)
    assert approach.command(9.5) is None  # within mission.land_within_m (0.15 m): land


def test_a_box_cut_by_the_border_does_not_re_aim_the_approach(approach):
    cut = _pad_at(1.0, 0.0, bbox=(100, 200, 150, 239))  # its near edge below the view
    assert cut_by_border(cut.objects[0].bbox, cut) and not cut_by_border([10, 10, 20, 20], cut)
    assert approach.sighting(cut, 0.0) is Sighting.PLACED  # the first: better than none
    approach.sighting(_pad_at(2.5, 0.0), 0.0)
    assert approach.sighting(cut, 1.0) is Sighting.KEPT
    assert approach.target.forward_m == pytest.approx(2.5)  # the whole one's
    assert approach.sighting(Detections(frame_id=2), 1.0) is Sighting.NONE


def test_a_blocked_line_goes_round_by_a_free_bearing_or_not_at_all(approach):
    n = 7  # bearings -35 .. +35 in 5° steps
    free = [1000] * (2 * n + 1)  # a wall 1 m off everywhere ...
    free[n + 2] = 4000  # ... but a doorway at 10° right
    at_30 = _pad_at(3.0 * math.cos(math.radians(30)), 3.0 * math.sin(math.radians(30)))
    # seen past the door frame: first to a way point along the doorway's bearing
    assert approach.sighting(at_30, 0.0, depth=_depth(free)) is Sighting.PLACED
    via = approach.via
    assert math.degrees(via.bearing_rad) == pytest.approx(10.0) and via.distance_m == pytest.approx(1.5)
    approach.command(0.0)  # the stop
    vx, vy, yaw = approach.command(0.0)
    assert (vx, vy) == (0.0, 0.0) and yaw == pytest.approx(math.radians(10))  # it faces the way point
    approach.sent(vx, vy, yaw, 0.0)
    vx, vy, yaw = approach.command(0.0)
    assert vx == pytest.approx(0.3, abs=0.01)  # and flies at it
    approach.sent(vx, vy, yaw, 0.0)
    approach.sent(*approach.command(3.0), 3.0)
    approach.command(5.0)  # 1.5 m flown: the way point is reached, on to the pad
    assert approach.via is None and approach.active
    # with no bearing free within 35° of the pad's: no approach, and a flying one ends
    free[n + 2] = 1000
    assert approach.sighting(at_30, 6.0, depth=_depth(free)) is Sighting.BLOCKED
    assert not approach.active and "nor a way round" in approach.last_blocked
    # free to the pad less mission.approach_clear_m (0.2 m) is a straight line; no profile: no check
    free[n + 6] = free[n + 7] = 2850
    assert approach.sighting(at_30, 7.0, depth=_depth(free)) is Sighting.PLACED and approach.via is None
    assert approach.sighting(at_30, 8.0, depth=_depth([])) is Sighting.PLACED and approach.via is None


def test_no_approach_starts_too_near_a_surface_to_turn(approach):
    assert approach.sighting(_pad_at(2.0, 1.0), 0.0, nearest_mm=120) is Sighting.BLOCKED
    assert "too near to turn" in approach.last_blocked and not approach.active
    assert approach.sighting(_pad_at(2.0, 1.0), 0.5, nearest_mm=450) is Sighting.PLACED
    assert approach.sighting(_pad_at(2.0, 1.0), 1.0, nearest_mm=120) is Sighting.PLACED  # flying: the shield's


def test_a_stalled_approach_is_given_up_and_rests_before_another(approach):
    approach.sighting(_pad_at(3.0, 0.0), 0.0)
    assert not approach.stalled(0.0)
    approach.sent(0.0, 0.0, 0.0, 0.0)  # held: no progress
    assert not approach.stalled(10.0) and approach.stalled(15.5)  # mission.approach_stall_s 15
    approach.give_up(15.5)
    assert not approach.active
    assert approach.sighting(_pad_at(3.0, 0.0), 20.0) is Sighting.RESTING
    assert approach.sighting(_pad_at(3.0, 0.0), 31.0) is Sighting.PLACED
    # progress keeps it going
    approach.sent(0.3, 0.0, 0.0, 31.0)
    approach.command(35.0)
    assert not approach.stalled(35.0) and not approach.stalled(49.0)


def test_the_vehicle_heading_turns_the_target_not_the_yaws_sent(approach):
    """A relative yaw counts from where the drone points when it arrives: a turn
    the next set-point cut short must not be taken for whole (it landed beside the pad)."""
    approach.observe_heading(1.0)
    approach.sighting(_pad_at(2.0, 2.0), 0.0)  # 45° right
    approach.sent(*approach.command(0.0), 0.0)  # the stop
    vx, vy, yaw = approach.command(0.0)
    approach.sent(vx, vy, yaw, 0.0)  # 0.5 rad asked for ...
    approach.observe_heading(1.2)  # ... 0.2 turned
    assert math.degrees(approach.target.bearing_rad) == pytest.approx(45 - math.degrees(0.2), abs=0.01)
    # flying: the velocity is turned by the heading at its receipt, as ArduCopter does
    approach.observe_heading(1.0 + math.pi / 4)
    vx, vy, yaw = approach.command(0.5)
    assert (vx, vy) == pytest.approx((0.3, 0.0), abs=1e-9)
    approach.sent(vx, vy, yaw, 0.5)
    approach.observe_heading(1.0)  # a yaw while it flies does not swing the travel
    approach.command(3.5)  # 0.9 m along the old heading
    assert approach.target.distance_m == pytest.approx(math.hypot(2, 2) - 0.9, abs=1e-6)
    assert math.degrees(approach.target.bearing_rad) == pytest.approx(45, abs=0.01)
    # no heading from the vehicle: the yaws sent are summed
    approach.observe_heading(None)
    approach.sent(0.0, 0.0, -0.3, 3.5)
    assert math.degrees(approach.target.bearing_rad) == pytest.approx(45 + math.degrees(0.3), abs=0.01)


def test_an_approach_from_a_cut_box_faces_the_pad_and_flies_only_once_it_is_whole(approach):
    """A pad at the side of the view is cut by the border, its centre inward of the
    pad's: flown on from it, the drone landed beside the pad."""
    from dronesem.decide.pad_approach import CONFIRM_WAIT_S

    cut = _pad_at(1.5, 1.0, bbox=(280, 120, 319, 160))  # cut by the right border
    assert approach.sighting(cut, 0.0) is Sighting.PLACED and approach.provisional
    approach.sent(*approach.command(0.0), 0.0)  # the stop
    vx, vy, yaw = approach.command(0.1)
    assert (vx, vy) == (0.0, 0.0) and yaw > 0  # it turns to face it, no nearer
    approach.sent(vx, vy, yaw, 0.1)
    assert approach.command(0.6) == (0.0, 0.0, 0.0)  # faced: it waits for a whole box
    assert approach.command(0.6 + CONFIRM_WAIT_S - 0.1) == (0.0, 0.0, 0.0)
    assert approach.sighting(_pad_at(2.0, 0.2), 1.0) is Sighting.PLACED and not approach.provisional
    assert approach.target.right_m == pytest.approx(0.2)  # the whole box's place
    vx, vy, yaw = approach.command(1.0)
    assert vx > 0  # and it flies
    # no whole box comes (too near to see whole): after the wait it flies on the cut one
    late = PadApproach(load_config(None, ["mission.approach_lag_s=0", "sim.camera_offset_fwd_m=0"]))
    late.sighting(_pad_at(1.0, 0.05, bbox=(100, 200, 150, 239)), 0.0)
    late.sent(*late.command(0.0), 0.0)
    assert late.command(0.5) == (0.0, 0.0, 0.0) and late.command(0.5 + CONFIRM_WAIT_S + 0.1)[0] > 0


def test_the_dead_reckoning_lags_as_the_vehicle_does_and_lands_where_it_will_stop():
    """The velocity follows a set-point with mission.approach_lag_s (0.35 s): counted
    as instant, the target came 0.1 m too near, and the stop drifted 0.1 m on."""
    approach = PadApproach(load_config(None, ["sim.camera_offset_fwd_m=0"]))
    approach.sighting(_pad_at(1.0, 0.0), 0.0)
    approach.sent(*approach.command(0.0), 0.0)  # the stop
    approach.sent(*approach.command(0.0), 0.0)  # 0.3 m/s from rest
    approach.command(2.0)
    lag = 0.35
    flown = 0.3 * 2.0 - 0.3 * lag * (1 - math.exp(-2.0 / lag))
    assert approach.target.distance_m == pytest.approx(1.0 - flown, abs=1e-6)
    # it lands once the stop point (the target less 0.35 s of its speed) is within 0.15 m
    t = 2.0
    while approach.command(t) is not None:
        t += 0.02
        assert t < 5.0
    assert approach.stop_point().distance_m <= 0.15 < approach.target.distance_m
    assert approach.target.distance_m == pytest.approx(0.15 + 0.3 * lag, abs=0.02)


def test_the_target_is_the_pad_from_the_drones_centre_not_from_the_camera():
    """The camera sits camera.offset_fwd_m ahead of the centre (the simulator's 0.12 m):
    brought over the pad by the camera's view of it, the centre came down 0.12 m short."""
    sim = PadApproach(load_config(None, ["mission.approach_lag_s=0"]))
    sim.sighting(_pad_at(2.0, 0.3), 0.0)
    assert sim.target.forward_m == pytest.approx(2.12) and sim.target.right_m == pytest.approx(0.3)
    real = PadApproach(load_config(None, ["mode=hardware", "camera.offset_fwd_m=0.05", "camera.pitch_deg=10"]))
    real.sighting(_pad_at(2.0, 0.3), 0.0)
    assert real.target.forward_m == pytest.approx(2.05)
