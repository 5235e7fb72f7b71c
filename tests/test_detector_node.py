"""The detector: tracked boxes -> 3D + Kalman -> messages, the YOLO process end
to end over real sockets with a tiny yolo11n built here, and the sim stand-in."""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import tiny_models

from dronesem.bus import Publisher, Subscriber
from dronesem.config import load_config
from dronesem.messages import Depth, Frame, SimFrame, SimObject
from dronesem.perception import detector_node
from dronesem.perception.calibration import Calibration
from dronesem.perception.detector_node import Box2D, DetectorNode, Lifter, SimBoxes, YoloTracker
from dronesem.perception.priors import Priors
from node_thread import Running

FRAMES = sorted((Path(__file__).parent / "data" / "frames").glob("*.jpg"))
PRIORS = Priors.load("configs/priors.yaml")
CAM = Calibration.from_intrinsics(200.0, 200.0, 160.0, 120.0, 320, 240)


@pytest.fixture(scope="session")
def yolo_confident(tmp_path_factory) -> Path:
    return tiny_models.yolo(tmp_path_factory.mktemp("models"), confident=True)


@pytest.fixture(scope="session")
def yolo_random(tmp_path_factory) -> Path:
    return tiny_models.yolo(tmp_path_factory.mktemp("models"), confident=False)


def _with(config: dict, *sets: str) -> dict:
    return load_config(
        overrides=[
            f"bus.port_offset={config['bus']['port_offset']}",
            f"run.dir={config['run']['dir']}",
            *sets,
        ]
    )


def _depth_msg(frame_id: int, stamp: float, metres: float | np.ndarray, kind="metric") -> Depth:
    m = (
        np.full((240, 320), metres, np.float16)
        if np.isscalar(metres)
        else metres.astype(np.float16)
    )
    return Depth(
        frame_id=frame_id,
        width=320,
        height=240,
        dtype="float16",
        scale=1.0,
        kind=kind,
        conversion="affine",
        data=m.tobytes(),
        src_stamp=stamp,
    )


def _frame(k: int, stamp: float) -> Frame:
    return Frame(
        frame_id=k,
        width=320,
        height=240,
        jpeg=FRAMES[k % len(FRAMES)].read_bytes(),
        src_stamp=stamp,
    )


# --- tracked boxes -> 3D -> Kalman -> DetectedObject ---------------------------------------
def test_known_box_is_placed_by_the_papers_equations():
    lifter = Lifter(PRIORS, "median", 1.0)
    depth = np.full((240, 320), 2.0, np.float32)
    box = Box2D([140.0, 100.0, 200.0, 160.0], 0.9, 0, "Chair", track_id=7)
    (obj,) = lifter.objects([box], depth, CAM, t=10.0)
    # p = z K^-1 [c, 1]: c = (170, 130) -> x = 2 (170 - 160) / 200 = 0.1, y = 0.1, z = 2.
    assert obj.center_m == pytest.approx([0.1, 0.1, 2.0])
    assert obj.dims_m == pytest.approx([0.83, 0.55, 0.59])  # the chair prior, case-insensitive
    assert obj.yaw_rad == pytest.approx(math.atan2(0.1, 2.0))  # not elongated: theta_ray
    assert obj.distance_m == pytest.approx(2.0)
    assert (obj.track_id, obj.class_name, obj.score, obj.bbox) == (
        7,
        "Chair",
        0.9,
        [140.0, 100.0, 200.0, 160.0],
    )
    # Kalman state of a new track = the measurement, [x, y, z, w, h, l, theta], velocities 0.
    assert obj.state == pytest.approx(
        [0.1, 0.1, 2.0, 0.55, 0.83, 0.59, math.atan2(0.1, 2.0), 0, 0, 0, 0]
    )
    # Corner 0 = R_y(theta) [l/2, h/2, w/2] + p, projected by hand with K.
    th = math.atan2(0.1, 2.0)
    lx, hy, wz = 0.59 / 2, 0.83 / 2, 0.55 / 2
    X = math.cos(th) * lx + math.sin(th) * wz + 0.1
    Y = hy + 0.1
    Z = -math.sin(th) * lx + math.cos(th) * wz + 2.0
    assert len(obj.corners_px) == 8
    assert obj.corners_px[0] == pytest.approx([200 * X / Z + 160, 200 * Y / Z + 120])


def test_generic_class_and_the_elongated_yaw_rule():
    lifter = Lifter(PRIORS, "median", 1.0)
    depth = np.full((240, 320), 3.0, np.float32)
    wide_left = Box2D(
        [20.0, 100.0, 120.0, 140.0], 0.5, 3, "crate", track_id=1
    )  # 100 x 40, left of cx
    wide_right = Box2D([200.0, 100.0, 300.0, 140.0], 0.5, 3, "crate", track_id=2)
    left, right = lifter.objects([wide_left, wide_right], depth, CAM, t=0.0)
    # generic: h = 40 * 3 / 200 = 0.6, w = l = 100 * 3 / 200 = 1.5
    assert left.dims_m == pytest.approx([0.6, 1.5, 1.5])
    assert left.yaw_rad == pytest.approx(math.atan2(left.center_m[0], 3.0) + math.pi / 2)
    assert right.yaw_rad == pytest.approx(math.atan2(right.center_m[0], 3.0) - math.pi / 2)


def test_the_region_statistic_is_the_median_inside_the_box():
    depth = np.full((240, 320), 5.0, np.float32)
    depth[100:160, 140:200] = 2.0
    depth[100:110, 140:200] = 0.1  # a sliver of something nearer inside the box
    box = Box2D([140.0, 100.0, 200.0, 160.0], 0.9, 0, "chair", track_id=1)
    (median,) = Lifter(PRIORS, "median").objects([box], depth, CAM, 0.0)
    (nearest,) = Lifter(PRIORS, "min").objects([box], depth, CAM, 0.0)
    assert median.distance_m == pytest.approx(2.0) and nearest.distance_m == pytest.approx(
        0.1, abs=1e-6
    )


def test_kalman_follows_a_moving_track_and_estimates_its_velocity():
    lifter = Lifter(PRIORS, "median", 1.0)
    depth = np.full((240, 320), 2.0, np.float32)
    dt = 0.1
    obj = None
    for k in range(40):
        # 4 px per frame at z = 2 m and f = 200 px: 0.04 m per 0.1 s = 0.4 m/s to the right.
        x1 = 100.0 + 4 * k
        (obj,) = lifter.objects(
            [Box2D([x1, 100.0, x1 + 40, 140.0], 0.8, 0, "chair", 3)], depth, CAM, t=k * dt
        )
    assert obj.state[7] == pytest.approx(0.4, abs=0.03)
    assert obj.state[8] == pytest.approx(0.0, abs=0.02) and obj.state[9] == pytest.approx(
        0.0, abs=0.02
    )
    assert obj.center_m[0] == pytest.approx(2 * (100 + 4 * 39 + 20 - 160) / 200, abs=0.02)
    assert 3 in lifter.tracks


def test_tracks_are_dropped_when_unseen_and_untracked_boxes_get_no_state():
    lifter = Lifter(PRIORS, "median", max_age_s=0.5)
    depth = np.full((240, 320), 2.0, np.float32)
    lifter.objects([Box2D([0, 0, 40, 40], 0.8, 0, "chair", 1)], depth, CAM, t=0.0)
    assert 1 in lifter.tracks
    (untracked,) = lifter.objects([Box2D([0, 0, 40, 40], 0.8, 0, "chair", None)], depth, CAM, t=1.0)
    assert 1 not in lifter.tracks
    assert untracked.state == [] and untracked.center_m[2] == pytest.approx(2.0)


def test_without_depth_a_box_is_2d_only():
    (obj,) = Lifter(PRIORS).objects([Box2D([0, 0, 40, 40], 0.8, 0, "chair", 1)], None, CAM, 0.0)
    assert obj.distance_m is None and obj.state == [] and obj.corners_px == []
    assert obj.center_m == [0.0, 0.0, 0.0]


def test_a_mixed_frame_matches_the_per_box_equations():
    """Boxes with and without depth and track ids in one frame, on the paper's K."""
    from dronesem.perception.geometry import box_corners, estimate_box, project

    cam = Calibration.from_intrinsics(1356.29847, 1437.35719, 360.59406, 245.234035, 720, 480)
    K, P = cam.K, cam.P
    depth = np.full((480, 720), 2.0, np.float32)
    depth[50:300, 400:450] = 3.0
    depth[10:20, 10:20] = np.nan  # no depth for the cup
    depth[300:400, 500:600] = 1.5
    boxes = [Box2D([100, 100, 300, 200], 0.9, 0, "bed", 7), Box2D([400, 50, 450, 300], 0.8, 1, "person", 8),
             Box2D([10, 10, 20, 20], 0.7, 2, "cup", 9), Box2D([500, 300, 600, 400], 0.6, 3, "chair", None)]
    lifter = Lifter(PRIORS, "median", 1.0)
    bed, person, cup, chair = lifter.objects(boxes, depth, cam, t=0.0)
    for obj, b, z in ((bed, boxes[0], 2.0), (person, boxes[1], 3.0), (chair, boxes[3], 1.5)):
        ref = estimate_box(b.bbox, b.class_name, z, K, PRIORS)
        assert obj.center_m == pytest.approx(ref.center.tolist())
        assert obj.dims_m == pytest.approx(ref.dims.tolist())
        assert obj.yaw_rad == pytest.approx(ref.yaw) and obj.distance_m == pytest.approx(z)
        # A new track starts at its measurement; the corners are those of that box.
        np.testing.assert_allclose(obj.corners_px, project(box_corners(ref.center, ref.dims, ref.yaw), P),
                                   rtol=1e-9)
    assert bed.state[:3] == pytest.approx(bed.center_m) and len(bed.state) == 11
    assert cup.distance_m is None and cup.state == [] and cup.corners_px == []  # no depth: 2D only
    assert chair.state == [] and chair.corners_px  # no track id: measured box, no filter
    assert 7 in lifter.tracks and 8 in lifter.tracks and 9 not in lifter.tracks
    bed2, person2 = lifter.objects(boxes[:2], depth, cam, t=0.1)
    assert lifter.tracks.tracks[7].hits == 2
    np.testing.assert_allclose([bed2.state, person2.state], lifter.tracks.states([7, 8]))


def test_true_sizes_are_not_used_and_a_repeated_track_id_is_filtered_once():
    depth = np.full((240, 320), 2.0, np.float32)
    lifter = Lifter(PRIORS, "median", 1.0)
    a = Box2D([100, 100, 140, 140], 0.9, 0, "chair", 4, dims_m=[1.0, 0.5, 0.25])
    b = Box2D([200, 100, 240, 140], 0.9, 0, "chair", 4)
    first, second = lifter.objects([a, b], depth, CAM, t=0.0)
    # Sized by the chair prior, not by the (simulator's) true size the box carries.
    assert first.dims_m == pytest.approx([0.83, 0.55, 0.59]) and first.state[3:6] == pytest.approx([0.55, 0.83, 0.59])
    assert second.state == [] and second.track_id == 4 and second.dims_m == pytest.approx([0.83, 0.55, 0.59])
    assert lifter.tracks.tracks[4].hits == 1


def test_a_frame_without_boxes_or_depth_drops_old_tracks():
    lifter = Lifter(PRIORS, "median", max_age_s=0.5)
    depth = np.full((240, 320), 2.0, np.float32)
    lifter.objects([Box2D([10, 10, 50, 40], 0.8, 0, "chair", 1)], depth, CAM, t=0.0)
    assert lifter.objects([], depth, CAM, t=1.0) == [] and len(lifter.tracks) == 0
    lifter.objects([Box2D([10, 10, 50, 40], 0.8, 0, "chair", 2)], depth, CAM, t=2.0)
    (obj,) = lifter.objects([Box2D([10, 10, 50, 40], 0.8, 0, "chair", 2)], None, CAM, t=3.0)
    assert obj.state == [] and len(lifter.tracks) == 0


def test_production_runs_the_one_estimator(bus_config):
    """The detector process lifts with Lifter; kalman has no second estimator,
    and the benchmark times Lifter."""
    from dronesem.perception import kalman

    assert not hasattr(kalman, "Estimator3D") and not hasattr(kalman, "Frame3D")
    # The stand-in: this is about the estimator, not the trained network (loading it takes seconds).
    node = DetectorNode(_with(bus_config, "detector.ground_truth=true"))
    try:
        node.setup()
        assert type(node.lifter) is Lifter
    finally:
        node.teardown()
        node.close()
    bench = (Path(__file__).resolve().parents[1] / "bench" / "perception.py").read_text()
    assert "Lifter(" in bench and "Estimator3D" not in bench


def test_sim_boxes_from_the_segmentation_mask():
    seg = np.full((120, 160), -1, np.int32)
    seg[10:30, 20:60] = 4
    seg[50:100, 100:120] = 9
    seg[0, 0] = 11  # a speck: not a detection
    seg[60:110, 5:7] = 12  # 100 pixels, but a sliver 2 px wide: not a detection either
    sim = SimFrame(
        frame_id=3,
        width=160,
        height=120,
        intrinsics=[100, 100, 80, 60],
        seg=seg.tobytes(),
        objects=[
            SimObject(uid=4, class_name="table", dims_m=[0.7, 0.8, 1.2], center_world=[0, 0, 0]),
            SimObject(
                uid=9, class_name="potted plant", dims_m=[0.5, 0.3, 0.3], center_world=[0, 0, 0]
            ),
            SimObject(uid=11, class_name="cup", dims_m=[0.1, 0.08, 0.08], center_world=[0, 0, 0]),
            SimObject(uid=12, class_name="bed", dims_m=[0.6, 1.5, 2.0], center_world=[0, 0, 0]),
        ],
    )
    boxes = SimBoxes(PRIORS.names())(sim, 320, 240)  # the frame is twice the render's size
    assert [b.track_id for b in boxes] == [4, 9]
    table, plant = boxes
    assert table.bbox == [40.0, 20.0, 120.0, 60.0] and table.class_name == "table"
    assert plant.bbox == [200.0, 100.0, 240.0, 200.0] and plant.dims_m == [0.5, 0.3, 0.3]
    assert table.class_id == PRIORS.names().index("table")
    with pytest.raises(ValueError, match="seg has"):
        SimBoxes([])(
            SimFrame(frame_id=1, width=4, height=4, intrinsics=[1, 1, 2, 2], seg=b"12"), 4, 4
        )


# --- the real YOLO -------------------------------------------------------------------------
def test_random_yolo11n_loads_and_keeps_to_its_threshold(yolo_random):
    """Random weights: the model loads with its class names, and none of its (weak)
    detections clears conf 0.25, while below the threshold it has plenty: the
    empty list is the threshold at work, not a pipeline that returns nothing."""
    import cv2
    from ultralytics import YOLO

    det = YoloTracker(yolo_random, 0.25, 0.45, 320, "bytetrack.yaml", "cpu")
    assert det.names[0] == "chair" and det.names[5] == "sofa" and len(det.names) == 80
    img = cv2.imread(str(FRAMES[0]))
    assert det(img) == []
    weak = YOLO(str(yolo_random)).predict(img, conf=1e-6, iou=0.45, imgsz=320, verbose=False)[0].boxes
    assert len(weak) > 0 and float(weak.conf.max()) < 0.25


def test_yolo_tracker_boxes_are_the_detections_with_lasting_track_ids(yolo_confident):
    """The confident tiny model: the tracker's boxes are the model's own detections
    (same boxes, scores and class, in the frame's pixels), each with a track id that
    stays the same on the next frame of the same scene."""
    import cv2
    from ultralytics import YOLO

    img = cv2.imread(str(FRAMES[0]))
    h, w = img.shape[:2]
    det = YoloTracker(yolo_confident, 0.25, 0.45, 320, "bytetrack.yaml", "cpu")
    first, second = det(img), det(img)
    ref = YOLO(str(yolo_confident)).predict(img, conf=0.25, iou=0.45, imgsz=320, verbose=False)[0].boxes
    assert len(first) == len(ref) >= 1
    key = lambda bb: tuple(round(v, 1) for v in bb)  # noqa: E731
    assert sorted(key(b.bbox) for b in first) == sorted(key(bb) for bb in ref.xyxy.numpy().tolist())
    assert sorted(round(b.score, 4) for b in first) == sorted(round(float(c), 4) for c in ref.conf)
    for b in first:
        x1, y1, x2, y2 = b.bbox
        assert 0 <= x1 < x2 <= w and 0 <= y1 < y2 <= h, b.bbox
        assert (b.class_id, b.class_name) == (0, "chair") and 0.25 <= b.score <= 1.0
    ids = [b.track_id for b in first]
    assert None not in ids and len(set(ids)) == len(ids)
    assert {b.track_id: key(b.bbox) for b in second} == {b.track_id: key(b.bbox) for b in first}
    warm = YoloTracker(yolo_confident, 0.25, 0.45, 320, "bytetrack.yaml", "cpu")
    warm.warm_up(w, h)
    assert warm.model.predictor is not None, "the warm-up built ultralytics' predictor in setup"
    trackers = warm.model.predictor.trackers
    assert trackers and all(t.frame_id == 0 and not t.tracked_stracks for t in trackers)
    # The camera's first frame after the warm-up is the tracker's first: the same boxes and ids at once.
    assert {b.track_id: key(b.bbox) for b in warm(img)} == {b.track_id: key(b.bbox) for b in first}


def _collect(sub, n, timeout_s=30.0, feed=None):
    got, k = [], 0
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        if feed:
            feed(k)
            k += 1
        m = sub.recv(250)
        if m is not None:
            got.append(m)
    return got


def test_detector_process_end_to_end(bus_config, yolo_confident):
    cfg = _with(
        bus_config, "mode=hardware", f"detector.model={yolo_confident}", "detector.rate_hz=30.0"
    )
    frames, depth = Publisher("frames", cfg), Publisher("depth", cfg)
    sub = Subscriber("detections", cfg)

    def feed(k):
        stamp = 2000.0 + k * 0.1
        depth.send(_depth_msg(k, stamp, 2.5))  # the depth of this very frame, sent first
        time.sleep(0.02)
        frames.send(_frame(k, stamp))

    with Running(DetectorNode(cfg)) as node:
        got = [m for m in _collect(sub, 4, feed=feed) if m.objects]
    for s in (frames, depth, sub):
        s.close()
    assert len(got) >= 3, "the confident tiny model detects something"
    last = got[-1]
    assert last.depth_frame_id == last.frame_id and not last.standin
    assert (last.width, last.height) == (320, 240)
    assert last.src_stamp == pytest.approx(2000.0 + last.frame_id * 0.1)
    o = last.objects[0]
    assert o.class_name == "chair" and o.class_id == 0 and 0.25 <= o.score <= 1
    assert o.track_id is not None
    assert o.center_m[2] == pytest.approx(2.5, abs=0.01) and o.distance_m == pytest.approx(
        2.5, abs=0.01
    )
    assert len(o.state) == 11 and len(o.corners_px) == 8
    assert o.dims_m == pytest.approx([0.83, 0.55, 0.59], abs=1e-6)  # the chair prior
    ids = [{x.track_id for x in m.objects} for m in got]
    assert ids[-1] & ids[-2], "track ids persist across frames"
    assert node.info["model"]["standin"] is False and node.info["detector"]["tracks"] >= 1


def test_older_depth_is_used_within_the_age_and_recorded(bus_config, yolo_confident):
    cfg = _with(
        bus_config,
        "mode=hardware",
        f"detector.model={yolo_confident}",
        "detector.depth_wait_s=0.05",
        "detector.depth_max_age_s=1.0",
    )
    frames, depth = Publisher("frames", cfg), Publisher("depth", cfg)
    sub = Subscriber("detections", cfg)

    def feed(k):
        depth.send(_depth_msg(0, 3000.0, 1.5))  # only ever the depth of frame 0 (re-sent: the
        time.sleep(0.02)  # node may not be subscribed yet)
        frames.send(_frame(k + 1, 3000.0 + 0.2 * (k + 1)))  # frames 1, 2, ...: 0.2 s apart

    with Running(DetectorNode(cfg)) as node:
        # A slow-joining depth subscription would leave the first frames without
        # any depth at all, which is not what this test is about: wait for it.
        deadline = time.monotonic() + 10.0
        while not node.depths and time.monotonic() < deadline:
            depth.send(_depth_msg(0, 3000.0, 1.5))
            time.sleep(0.05)
        assert node.depths, "the depth subscription never connected"
        got = [m for m in _collect(sub, 8, feed=feed) if m.objects]
    for s in (frames, depth, sub):
        s.close()
    fresh = [m for m in got if m.src_stamp - 3000.0 <= 1.0]
    stale = [m for m in got if m.src_stamp - 3000.0 > 1.0]
    assert fresh and all(m.depth_frame_id == 0 for m in fresh)
    assert all(o.center_m[2] == pytest.approx(1.5, abs=0.01) for m in fresh for o in m.objects)
    assert stale, "frames more than depth_max_age_s after the only depth"
    for m in stale:  # depth older than depth_max_age_s: 2D only
        assert m.depth_frame_id is None and all(o.distance_m is None for o in m.objects)
    assert node.errors.get("no_depth", 0) >= 1


def test_sim_standin_goes_through_the_same_3d_path(bus_config, tmp_path):
    cfg = _with(bus_config, "mode=sim", f"detector.model={tmp_path / 'absent.pt'}")
    frames, depth, sim = (
        Publisher("frames", cfg),
        Publisher("depth", cfg),
        Publisher("sim_camera", cfg),
    )
    sub = Subscriber("detections", cfg)
    seg = np.full((240, 320), -1, np.int32)
    seg[100:160, 140:200] = 21
    objects = [SimObject(uid=21, class_name="sofa", dims_m=[0.8, 0.9, 1.9], center_world=[1, 2, 0])]

    def feed(k):
        fid, stamp = 70 + k, 4000.0 + 0.1 * k
        sim.send(
            SimFrame(
                frame_id=fid,
                width=320,
                height=240,
                intrinsics=[200, 200, 160, 120],
                seg=seg.tobytes(),
                objects=objects,
                src_stamp=stamp,
            )
        )
        depth.send(_depth_msg(fid, stamp, 3.0))
        time.sleep(0.02)
        frames.send(
            Frame(
                frame_id=fid,
                width=320,
                height=240,
                jpeg=FRAMES[0].read_bytes(),
                src_stamp=stamp,
                intrinsics=[200.0, 200.0, 160.0, 120.0],
            )
        )

    with Running(DetectorNode(cfg)) as node:
        got = [m for m in _collect(sub, 3, feed=feed) if m.objects]
    for s in (frames, depth, sim, sub):
        s.close()
    assert len(got) >= 2
    m = got[-1]
    assert m.standin and m.depth_frame_id == m.frame_id
    (o,) = m.objects
    assert (o.class_name, o.track_id, o.score) == ("sofa", 21, 1.0)
    assert o.bbox == [140.0, 100.0, 200.0, 160.0]
    # p = z K^-1 [c, 1] with the frame's own intrinsics: c = (170, 130), z = 3.
    assert o.center_m == pytest.approx([0.15, 0.15, 3.0], abs=1e-3)
    assert o.dims_m == pytest.approx([0.85, 0.92, 1.87], abs=1e-6)  # the sofa prior, not the true [0.8, 0.9, 1.9]
    assert o.yaw_rad == pytest.approx(math.atan2(0.15, 3.0), abs=1e-3)  # sofa: theta_ray
    assert len(o.state) == 11 and len(o.corners_px) == 8
    assert node.info["model"]["standin"] is True


def test_missing_detector_outside_sim_is_one_line(bus_config, tmp_path, caplog):
    cfg = _with(bus_config, "mode=hardware", f"detector.model={tmp_path / 'yolo-nowhere.pt'}")
    with caplog.at_level(logging.ERROR, logger="dronesem.detector"):
        assert detector_node.main(cfg) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "\n" not in errors[0]
    assert str(tmp_path / "yolo-nowhere.pt") in errors[0] and "scripts/fetch_models.py" in errors[0]


def test_a_file_that_is_no_yolo_is_one_line(bus_config, tmp_path, caplog):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"this is not a torch checkpoint")
    cfg = _with(bus_config, "mode=hardware", f"detector.model={bad}")
    with caplog.at_level(logging.ERROR, logger="dronesem.detector"):
        assert detector_node.main(cfg) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "\n" not in errors[0]
    assert str(bad) in errors[0] and "cannot be loaded" in errors[0]


def test_tracker_without_lap_is_one_line(monkeypatch, yolo_random):
    real = detector_node.importlib.util.find_spec
    monkeypatch.setattr(
        detector_node.importlib.util,
        "find_spec",
        lambda name, *a: None if name == "lap" else real(name, *a),
    )
    with pytest.raises(detector_node.models.ModelLoadError, match="pip install lap"):
        YoloTracker(yolo_random, 0.25, 0.45, 320, "bytetrack.yaml", "cpu")


@pytest.fixture(scope="session")
def depth_model(tmp_path_factory) -> Path:
    return tiny_models.depth_anything(tmp_path_factory.mktemp("models"))


def test_camera_depth_detector_pipeline_on_recorded_frames(bus_config, yolo_confident, depth_model):
    """The three processes on their real sockets: recorded frames in, 3D detections out."""
    from dronesem.perception.camera_node import CameraNode
    from dronesem.perception.depth_node import DepthNode

    cfg = _with(
        bus_config,
        "mode=hardware",
        "camera.source=folder",
        f"camera.path={FRAMES[0].parent}",
        "camera.fps=15.0",
        f"depth.model={depth_model}",
        f"detector.model={yolo_confident}",
    )
    sub = Subscriber("detections", cfg)
    nodes = [DetectorNode(cfg), DepthNode(cfg), CameraNode(cfg)]
    threads = [
        threading.Thread(target=n.run, kwargs={"duration_s": 30.0}, daemon=True) for n in nodes
    ]
    for t in threads:
        t.start()
    got = []
    try:
        deadline = time.monotonic() + 40
        while (
            time.monotonic() < deadline
            and len([m for m in got if m.depth_frame_id is not None]) < 3
        ):
            m = sub.recv(500)
            if m is not None:
                got.append(m)
    finally:
        for n in nodes:
            n.stop()
        for t in threads:
            t.join(10)
        sub.close()
    with_depth = [m for m in got if m.depth_frame_id is not None and m.objects]
    assert len(with_depth) >= 3
    m = with_depth[-1]
    assert abs(m.depth_frame_id - m.frame_id) <= 16  # depth_max_age_s = 1 s is 15 frames at 15 FPS
    o = m.objects[0]
    assert o.distance_m is not None and o.distance_m > 0 and len(o.state) == 11
    # No ToF on the bus: the depth process fell back to the affine map, within its range.
    assert 0.3 <= o.distance_m <= 3.3 + 1e-3
    assert nodes[1].errors.get("tof_fallback", 0) >= 1
