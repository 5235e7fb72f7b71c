"""Placing a detection by where it stands on the floor (perception/ground.py), in
the detector's Lifter, in the detector process (camera height from the down ToF),
and in `eval perception`'s distance table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dronesem.config import load_config
from dronesem.messages import Depth, Frame, Sensors, Tof
from dronesem.perception import ground
from dronesem.perception.calibration import Calibration
from dronesem.perception.detector_node import Box2D, DetectorNode, Lifter
from dronesem.perception.priors import Priors

FY, CY, H_PX = 200.0, 120.0, 240
CAM = Calibration.from_intrinsics(200.0, FY, 160.0, CY, 320, H_PX)
PRIORS = Priors.load("configs/priors.yaml")


def _row_of_floor_point(z_cam: float, height: float, down: float) -> float:
    """The image row of the floor point whose camera-frame depth is z_cam."""
    # Camera frame (x right, y down, z forward) pitched down by `down`: the floor is
    # height below the camera, along the level "down" axis = (0, cos, sin) in camera coordinates.
    # A point (0, y, z) on it: y cos(down) + z sin(down) = height.
    y = (height - z_cam * math.sin(down)) / math.cos(down)
    return CY + FY * y / z_cam


@pytest.mark.parametrize("z,down_deg", [(1.5, 10.0), (3.0, 10.0), (6.0, 10.0), (3.0, 0.0), (6.0, 0.0)])
def test_contact_depth_is_where_the_bottom_edge_meets_the_floor(z, down_deg):
    view = ground.FloorView(1.0, math.radians(down_deg))
    row = _row_of_floor_point(z, 1.0, view.down_rad)
    assert row < H_PX - 2  # in view
    got = ground.contact_depth_m([100, 50, 140, row], FY, CY, H_PX, view)
    assert got == pytest.approx(z, rel=1e-9)


def test_no_contact_when_the_bottom_is_cut_off_at_or_above_the_horizon_or_too_far():
    view = ground.FloorView(1.0, math.radians(10.0))
    assert math.isnan(ground.contact_depth_m([0, 100, 50, H_PX], FY, CY, H_PX, view))  # cut by the border
    horizon = CY - FY * math.tan(view.down_rad)
    assert math.isnan(ground.contact_depth_m([0, 10, 50, horizon - 1], FY, CY, H_PX, view))  # looks up
    assert math.isnan(ground.contact_depth_m([0, 10, 50, horizon + 0.5], FY, CY, H_PX, view))  # > 8 m
    assert math.isnan(ground.contact_depth_m([0, 10, 50, 200], FY, CY, H_PX, ground.FloorView(0.0, 0.17)))


def test_fuse_keeps_the_depth_map_for_an_object_that_is_not_on_the_floor():
    assert ground.fuse(1.4, 2.0, 0.3) == (2.0, "floor")  # the network runs short: the floor wins
    assert ground.fuse(0.5, 4.0, 0.3) == (0.5, "region")  # far nearer than its contact: on a table
    assert ground.fuse(math.nan, 2.0, 0.3) == (2.0, "floor")
    assert ground.fuse(1.2, math.nan, 0.3) == (1.2, "region")
    view = ground.FloorView(1.0, 0.17)
    zs, src = ground.fuse_boxes([[0, 130, 10, 170], [0, 130, 10, 170]], ["chair", "landing_pad"], [1.0, 1.0],
                                FY, CY, H_PX, view, 0.3)
    assert src == ["floor", "floor"]
    # The pad lies flat: placed by the ray through its centre (row 150), not its near rim (row 170).
    assert zs[0] == pytest.approx(ground.contact_depth_m([0, 0, 10, 170], FY, CY, H_PX, view))
    assert zs[1] == pytest.approx(ground.contact_depth_m([0, 0, 10, 150], FY, CY, H_PX, view)) and zs[1] > zs[0]
    assert ground.fuse_boxes([[0, 0, 10, 150]], ["chair"], [1.0], FY, CY, H_PX, None, 0.3) == ([1.0], ["region"])


def test_lifter_places_a_standing_box_by_its_floor_contact():
    view = ground.FloorView(1.0, math.radians(10.0))
    row = _row_of_floor_point(2.5, 1.0, view.down_rad)
    depth = np.full((H_PX, 320), 1.2, np.float32)  # the network's map: too near
    lifter = Lifter(PRIORS, "median", 1.0, 0.3)
    box = Box2D([140, row - 60, 180, row], 0.9, 1, "chair", 5)
    (obj,) = lifter.objects([box], depth, CAM, 1.0, view)
    assert obj.distance_m == pytest.approx(2.5, rel=1e-6) and obj.placed_by == "floor"
    (obj,) = Lifter(PRIORS, "median", 1.0, 0.3).objects([box], depth, CAM, 1.0, None)
    assert obj.distance_m == pytest.approx(1.2, rel=1e-3)  # without a view: the region depth, as before


class _SM:
    """What the node reads of a SubMaster: the sensors messages of the last update."""

    def __init__(self, sensors):
        self.msgs = {"sensors": [sensors] if sensors is not None else []}

    def give(self, sensors):  # the next update brings this message
        self.msgs["sensors"] = [sensors]


def _node(sensors, *sets):
    cfg = load_config(overrides=list(sets))
    node = DetectorNode(cfg, sm=_SM(sensors))
    node._down_rad = math.radians(10.0)
    node.sm = node._sm
    node.floor.add_sensors(node.sm.msgs["sensors"])  # as step() does after each update
    return node


def _frame(stamp=10.0):
    return Frame(frame_id=1, width=320, height=240, src_stamp=stamp)


def _depth(standin=False):
    return Depth(frame_id=1, width=320, height=240, dtype="float16", scale=1.0, kind="metric", standin=standin)


def _sensors(down, stamp=10.0):
    return Sensors(tof_mm=Tof(front=2000, down=down), accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0], src_stamp=stamp)


def test_the_detector_process_takes_its_camera_height_from_the_down_tof():
    node = _node(_sensors(960))
    v = node.floor_view(_frame(), _depth())
    assert v.height_m == pytest.approx(0.96 + 0.04) and v.down_rad == pytest.approx(math.radians(10))
    assert node.floor_view(_frame(), _depth(standin=True)) is None  # auto: not on the simulator's true map
    assert _node(_sensors(960), "detector.ground_contact=always").floor_view(_frame(), _depth(standin=True))
    assert _node(_sensors(960), "detector.ground_contact=never").floor_view(_frame(), _depth()) is None
    assert _node(_sensors(960, stamp=8.0)).floor_view(_frame(), _depth()) is None  # a stale reading
    assert _node(_sensors(None)).floor_view(_frame(), _depth()) is None  # no reading
    assert _node(_sensors(0)).floor_view(_frame(), _depth()) is None  # below the sensor's range
    assert _node(None).floor_view(_frame(), _depth()) is None  # no sensors yet


def test_a_moment_over_furniture_does_not_raise_the_floor():
    node = _node(_sensors(960, stamp=9.5))
    assert node.floor_view(_frame(), _depth()).height_m == pytest.approx(1.0)
    node.sm.give(_sensors(420, stamp=9.9))  # over a chair's seat
    node.floor.add_sensors(node.sm.msgs["sensors"])
    assert node.floor_view(_frame(), _depth()).height_m == pytest.approx(1.0)
    node.sm.give(_sensors(420, stamp=11.2))  # a second on, still over the seat: the seat it is
    node.floor.add_sensors(node.sm.msgs["sensors"])
    assert node.floor_view(_frame(11.3), _depth()).height_m == pytest.approx(0.46)


def test_a_wrong_ground_contact_setting_is_one_line():
    with pytest.raises(ValueError, match="detector.ground_contact 'sometimes': use one of auto, always, never"):
        _node(None, "detector.ground_contact=sometimes")
    with pytest.raises(ValueError, match="ground_min_ratio"):
        _node(None, "detector.ground_min_ratio=2")


def test_the_rule_policy_takes_a_floor_placed_box_at_its_near_face():
    from dronesem.decide.rule_policy import front_clearance_with_objects
    from dronesem.messages import DetectedObject

    def sofa(placed_by):
        return DetectedObject(bbox=[0, 0, 1, 1], score=0.9, class_id=2, class_name="sofa", center_m=[0.0, 0.0, 2.0],
                              dims_m=[0.8, 0.9, 2.0], distance_m=2.0, placed_by=placed_by)

    # At the region depth the box's centre is 2 m away: its near face 1 m; at the floor contact, 2 m.
    assert front_clearance_with_objects(3000, [sofa("region")], 250.0, 20.0)[0] == 750
    assert front_clearance_with_objects(3000, [sofa("floor")], 250.0, 20.0)[0] == 1750


def test_a_depth_map_is_cut_where_it_says_beyond_the_floor():
    """Below the horizon nothing along a ray lies beyond the floor: a depth farther
    than the floor's at its row is cut to it; nearer ones (an object) and the rows
    above the horizon stay as they are."""
    view = ground.FloorView(1.0, math.radians(10.0))
    rows = ground.floor_depth_rows(H_PX, FY, CY, view)
    for z in (1.5, 3.0, 6.0):  # the same geometry as a box's floor contact
        r = _row_of_floor_point(z, 1.0, view.down_rad)
        assert np.interp(r, np.arange(H_PX), rows) == pytest.approx(z, rel=0.01)
    horizon = int(CY - FY * math.tan(view.down_rad))
    assert np.isinf(rows[: horizon + 1]).all() and np.isfinite(rows[horizon + 1:]).all()
    metres = np.full((H_PX, 320), 9.0, np.float32)  # a network that sees 9 m everywhere
    metres[200:, :100] = 0.8  # an object near the drone, in front of the floor
    out, share = ground.clamp_to_floor(metres, FY, CY, view)
    assert out.dtype == np.float32 and out.shape == metres.shape
    assert (out[: horizon + 1] == 9.0).all()  # above the horizon: a wall, a ceiling, anything
    assert out[230, 200] == pytest.approx(rows[230], rel=1e-6) and out[230, 200] < 9.0
    assert (out[200:, :100] == 0.8).all()
    assert share == pytest.approx(float((metres > rows[:, None]).mean()))
    same, none_cut = ground.clamp_to_floor(np.minimum(metres, 0.5), FY, CY, view)
    assert none_cut == 0.0 and (same == 0.5).all()
    at, at_share = ground.clamp_at_height(metres, FY, CY, 1.0, 10.0)  # the callers' one call
    assert at_share == share and (at == out).all()
    assert ground.clamp_at_height(metres, FY, CY, None, 10.0) == (metres, None)  # height not known yet


def test_the_depth_process_cuts_the_networks_map_at_the_floor(bus_config):
    """depth.floor_clamp: the depth process takes the camera's height from the down
    ToF as the detector does, and cuts the map there; without a reading, or off,
    the map is the network's."""
    from dronesem.perception.depth_node import DepthNode

    node = DepthNode(load_config(overrides=["mode=hardware"]))
    off = DepthNode(load_config(overrides=["mode=hardware", "depth.floor_clamp=false"]))
    try:
        frame = Frame(frame_id=1, width=320, height=240, src_stamp=10.0, intrinsics=[200.0, FY, 160.0, CY])
        metres = np.full((240, 320), 9.0, np.float32)
        assert (node.floor_clamped(metres, frame) == 9.0).all() and node.floor_cut is None  # no reading yet
        for n in (node, off):
            n.floor.add_sensors([_sensors(960, stamp=9.9)])
        out = node.floor_clamped(metres, frame)
        view = ground.FloorView(0.96 + 0.04, math.radians(bus_config["camera"]["pitch_deg"]))
        assert out[239, 0] == pytest.approx(ground.floor_depth_rows(240, FY, CY, view)[239], rel=1e-5)
        assert 0.3 < node.floor_cut < 0.6
        assert (off.floor_clamped(metres, frame) == 9.0).all() and off.floor_cut is None
    finally:
        node._health.close()
        off._health.close()


def test_the_floor_follows_the_drone_and_ignores_furniture_under_it():
    """The camera's height is the newest down reading while the drone climbs or
    descends, and the window's longest while something is under it."""
    from dronesem.perception.ground import FloorWindow

    fw = FloorWindow(window_s=1.0, max_age_s=0.5, camera_over_tof_m=0.04)
    for k, mm in enumerate((1000, 980, 960, 940)):  # coming down 2 cm a frame
        fw.add(10.0 + 0.25 * k, mm)
    assert fw.height_m(10.75) == pytest.approx(0.94 + 0.04)
    fw.add(11.0, 400)  # over a bed: 54 cm shorter
    assert fw.height_m(11.0) == pytest.approx(1.00 + 0.04)  # the longest of the window (10.0 s on)
    fw.add(11.25, None)
    fw.add(11.5, 10)  # below the sensor's range: not a reading, the bed is still the newest
    assert fw.height_m(11.5) == pytest.approx(1.00 + 0.04)  # the window: 1.5 s back with the readings' age
    assert fw.height_m(100.0) is None  # nothing near that time
