"""The "H" landing-pad marker check: synthetic posters at many scales, yaws and
slants, letters and shapes that must not pass, JPEG frames, and real renders
of the simulator's pad."""

from __future__ import annotations

import copy
import math
import time

import cv2
import numpy as np
import pytest

from dronesem.messages import Frame
from dronesem.vehicle import Mission, Vehicle
from dronesem.vehicle.pad_marker import find_h_marker, floor_depth_m

W, H = 320, 240


def poster(px: int = 256, dark_h: bool = True) -> np.ndarray:
    """Like the simulator's texture: a light square, a blue ring, an H."""
    fg, bg = (15, 15, 15), (245, 245, 245)
    if not dark_h:
        fg, bg = bg, (20, 20, 20)
    img = np.full((px, px, 3), bg, np.uint8)
    yy, xx = np.mgrid[0:px, 0:px]
    r = np.hypot(xx - px / 2, yy - px / 2)
    img[(r > px * 0.40) & (r < px * 0.47)] = (170, 60, 30)
    bar = px // 9
    left, right, top, bottom = int(px * 0.30), int(px * 0.70), int(px * 0.25), int(px * 0.75)
    img[top:bottom, left:left + bar] = fg
    img[top:bottom, right - bar:right] = fg
    img[px // 2 - bar // 2:px // 2 + bar // 2, left:right] = fg
    return img


def glyph(shape: str, px: int = 256) -> np.ndarray:
    """A dark letter or shape on the same light poster (no ring)."""
    img = np.full((px, px, 3), 245, np.uint8)
    k = px // 9
    a, b, t, u = int(px * 0.3), int(px * 0.7), int(px * 0.25), int(px * 0.75)
    c = (15, 15, 15)
    if shape == "T":
        img[t:t + k, a:b] = c
        img[t:u, px // 2 - k // 2:px // 2 + k // 2] = c
    elif shape == "E":
        img[t:u, a:a + k] = c
        for y in (t, px // 2 - k // 2, u - k):
            img[y:y + k, a:b] = c
    elif shape == "U":
        img[t:u, a:a + k] = c
        img[t:u, b - k:b] = c
        img[u - k:u, a:b] = c
    elif shape == "L":
        img[t:u, a:a + k] = c
        img[u - k:u, a:b] = c
    elif shape == "box":
        img[t:u, a:b] = c
    elif shape == "ring":
        cv2.circle(img, (px // 2, px // 2), px // 4, c, k)
    elif shape == "X":
        cv2.line(img, (a, t), (b, u), c, k)
        cv2.line(img, (b, t), (a, u), c, k)
    elif shape == "short-T":  # notches side by side
        img[t:t + k, a:b] = c
        img[t:px // 2, px // 2 - k // 2:px // 2 + k // 2] = c
    return img


def place(img: np.ndarray, size: int = 80, angle: float = 0.0, squash: float = 1.0,
          bg: int = 110) -> np.ndarray:
    """The poster on a floor, rotated by ``angle`` and foreshortened by ``squash``."""
    out = np.full((H, W, 3), bg, np.uint8)
    p = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    src = np.float32([[0, 0], [size, 0], [size, size], [0, size]])
    pts = src - size / 2
    pts[:, 1] *= squash
    rot = np.float32([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    dst = (pts @ rot.T + np.float32([W / 2, H / 2])).astype(np.float32)
    m = cv2.getPerspectiveTransform(src, dst)
    warped = cv2.warpPerspective(p, m, (W, H))
    mask = cv2.warpPerspective(np.full((size, size), 255, np.uint8), m, (W, H)) > 0
    out[mask] = warped[mask]
    return out


@pytest.mark.parametrize("size", [40, 70, 140])
@pytest.mark.parametrize("angle", [0.0, 0.5, 1.2, 2.8])
@pytest.mark.parametrize("squash", [1.0, 0.55])
def test_h_found_at_any_scale_yaw_and_slant(size, angle, squash):
    hit = find_h_marker(place(poster(), size, angle, squash))
    assert hit is not None
    assert hit.center_px == pytest.approx((W / 2, H / 2), abs=size * 0.1)


def test_light_h_on_dark_pad_and_gray_input():
    img = place(poster(dark_h=False), 90, 0.3)
    for hit in (find_h_marker(img), find_h_marker(cv2.cvtColor(place(poster(), 90), cv2.COLOR_BGR2GRAY))):
        assert hit is not None and hit.center_px == pytest.approx((W / 2, H / 2), abs=9)


@pytest.mark.parametrize("shape", ["T", "E", "U", "L", "box", "ring", "X", "short-T"])
@pytest.mark.parametrize("angle", [0.0, 0.7])
def test_other_shapes_are_not_an_h(shape, angle):
    for size in (50, 60, 80, 90, 140):
        for squash in (1.0, 0.6):
            assert find_h_marker(place(glyph(shape), size, angle, squash)) is None, (size, squash)


def test_noise_and_plain_frames_are_not_an_h():
    for seed in range(5):
        rng = np.random.default_rng(seed)
        assert find_h_marker(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)) is None
        blobs = cv2.GaussianBlur(rng.integers(0, 255, (H, W), dtype=np.uint8), (0, 0), 4)
        assert find_h_marker(blobs) is None
    assert find_h_marker(np.full((H, W, 3), 128, np.uint8)) is None


def test_jpeg_frame_message():
    ok, jpeg = cv2.imencode(".jpg", place(poster(), 80, 0.4, 0.7), [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    hit = find_h_marker(Frame(frame_id=1, width=W, height=H, jpeg=jpeg.tobytes()))
    assert hit is not None and hit.center_px == pytest.approx((W / 2, H / 2), abs=8)
    with pytest.raises(ValueError, match="JPEG"):
        find_h_marker(Frame(frame_id=1, width=W, height=H, jpeg=b"not a jpeg"))


def test_mission_marker_mode_confirms_over_frames(bus_config):
    cfg = copy.deepcopy(bus_config)
    cfg["mission"].update({"pad_detect": "marker", "pad_confirm": 2})
    m = Mission(Vehicle(cfg, url="udpout:127.0.0.1:9"), cfg)
    h, other = place(poster(), 80), place(glyph("T"), 80)
    assert not m.pad_seen(None, frame=h)
    assert not m.pad_seen(None, frame=other)  # restarts the count
    assert not m.pad_seen(None, frame=h)
    assert m.pad_seen(None, frame=h)
    assert m.last_marker is not None
    cfg["mission"]["pad_detect"] = "never-mind"
    with pytest.raises(ValueError, match="mission.pad_detect"):
        Mission(Vehicle(cfg, url="udpout:127.0.0.1:9"), cfg)


def test_default_config_lands_on_a_marker_only_sighting(bus_config):
    """mission.pad_detect defaults to either: a COCO detector has no landing_pad
    class, so the "H" on the camera frame alone must land the drone; a detector
    trained with the pad class still does too."""
    from dronesem.config import load_config
    from dronesem.messages import DetectedObject, Detections

    assert load_config()["mission"]["pad_detect"] == "either"
    cfg = copy.deepcopy(bus_config)
    confirm = cfg["mission"]["pad_confirm"]
    coco = Detections(frame_id=1, objects=[DetectedObject(bbox=[10, 10, 60, 80], score=0.9, class_id=56,
                                                          class_name="chair", distance_m=2.0)])
    m = Mission(Vehicle(cfg, url="udpout:127.0.0.1:9"), cfg)
    h = place(poster(), 80)
    got = [m.pad_seen(coco, frame=h) for _ in range(confirm)]
    assert got == [False] * (confirm - 1) + [True]
    assert m.last_marker is not None and m.last_hit_by == "marker"
    # the land reason says where the marker was, so a false one can be found again
    assert m.sighting_text() == (f" (H marker, {m.last_marker.size_px:.0f} px at "
                                 f"{m.last_marker.center_px[0]:.0f},{m.last_marker.center_px[1]:.0f})")
    # a pad class from a trained detector, no frame
    m = Mission(Vehicle(cfg, url="udpout:127.0.0.1:9"), cfg)
    pad = Detections(frame_id=1, objects=[DetectedObject(bbox=[0, 0, 9, 9], score=0.9, class_id=0,
                                                         class_name="landing_pad", distance_m=1.0)])
    assert [m.pad_seen(pad) for _ in range(confirm)][-1] is True
    assert m.last_hit_by == "class" and m.sighting_text() == ""
    # neither: no landing
    m = Mission(Vehicle(cfg, url="udpout:127.0.0.1:9"), cfg)
    assert not any(m.pad_seen(coco, frame=place(glyph("T"), 80)) for _ in range(confirm + 2))


def test_real_renders_of_the_simulated_pad(bus_config):
    pytest.importorskip("pybullet")
    from dronesem.sim.node import Simulation

    cfg = copy.deepcopy(bus_config)
    cfg["sim"]["report"] = False
    sim = Simulation(cfg, gui=False, camera=True, receiver=False, udp=False)
    try:
        pad = sim.plan.pad
        views = {  # (x, y, z, yaw) of the drone; the world's yaw is CCW from east
            "pad 1.7 m ahead": ((pad.x - 1.7, pad.y, 1.0, 0.0), True),
            "pad 2.5 m ahead": ((pad.x - 2.5, pad.y, 1.0, 0.0), True),
            "pad ahead, 40 deg off": ((pad.x - 1.4, pad.y - 1.2, 1.0, math.radians(40)), True),
            "porch": ((2.0, 2.0, 1.0, 0.0), False),
            "living room": ((5.0, 2.0, 1.0, 0.0), False),
            "hall": ((5.0, 5.0, 1.0, math.pi / 2), False),
            "bed in room 6": ((9.0, 6.5, 1.0, 0.0), False),
        }
        for name, ((x, y, z, yaw), expected) in views.items():
            f = sim.camera.frame(np.array([x, y, z]), yaw, time.time())
            assert (find_h_marker(f) is not None) == expected, name
    finally:
        sim.close()


def test_floor_depth_of_image_rows():
    fy, cy, down, h = 208.0, 120.0, math.radians(10.0), 1.0

    def row(d):  # the image row of the floor d metres ahead
        return cy + fy * math.tan(math.atan2(h, d) - down)

    assert floor_depth_m((row(3.0), row(2.0)), fy, cy, down, h) == pytest.approx(1.0, abs=1e-6)
    assert floor_depth_m((row(3.0), row(2.0)), fy, cy, down, 2.0) > 2.0  # the same rows seen from higher
    horizon = cy - fy * math.tan(down)
    assert floor_depth_m((horizon - 5, row(2.0)), fy, cy, down, h) == math.inf


class _State:
    def __init__(self, alt_m, pitch=0.0, source="local"):
        self.alt_m, self.pitch, self.alt_source = alt_m, pitch, source


class _Flying:
    """A vehicle at a known height (what Mission reads of it here)."""

    def __init__(self, alt_m, pitch=0.0):
        self.state = _State(alt_m, pitch)


def _h_mission(cfg, alt_m, pitch=0.0):
    cfg = copy.deepcopy(cfg)
    cfg["mission"].update({"pad_detect": "marker", "pad_confirm": 1})
    return Mission(_Flying(alt_m, pitch), cfg)


def test_a_furniture_h_too_tall_for_the_pad_on_the_floor_does_not_land(bus_config):
    """A render from a flight that landed in the porch (seed 9 of the flights
    evaluation): a chair and a sofa make one H-shaped blob reaching up past the
    horizon. Seen from 0.94 m it would cover ~30 m of floor: not a 1 m pad."""
    from pathlib import Path

    img = cv2.imread(str(Path(__file__).parent / "data" / "false_h_furniture.png"))
    assert find_h_marker(img) is not None  # the shape check alone is fooled
    sim_k = [207.846, 207.846, 160.0, 120.0]  # the simulator's camera (60 deg vertical fov)
    frame = Frame(frame_id=1, width=W, height=H, intrinsics=sim_k,
                  jpeg=cv2.imencode(".png", img)[1].tobytes())
    bus_config = {**bus_config, "mode": "sim"}
    m = _h_mission(bus_config, 0.94)
    assert not m.pad_seen(None, frame=frame) and m.rejected_markers == 1
    unchecked = copy.deepcopy(bus_config)
    unchecked["mission"]["pad_size_m"] = 0  # the check off: the old behaviour
    assert _h_mission(unchecked, 0.94).pad_seen(None, frame=frame)
    assert Mission(Vehicle(unchecked, url="udpout:127.0.0.1:9"), unchecked) is not None


def test_the_simulated_pad_still_lands_with_the_floor_check(bus_config):
    pytest.importorskip("pybullet")
    from dronesem.sim.node import Simulation

    cfg = copy.deepcopy(bus_config)
    cfg["sim"]["report"] = False
    cfg["mode"] = "sim"
    sim = Simulation(cfg, gui=False, camera=True, receiver=False, udp=False)
    try:
        pad = sim.plan.pad
        for x, y, z, yaw in ((pad.x - 1.7, pad.y, 1.0, 0.0), (pad.x - 2.5, pad.y, 1.0, 0.0),
                             (pad.x - 1.4, pad.y - 1.2, 1.0, math.radians(40)), (pad.x - 3.0, pad.y, 1.6, 0.0),
                             (pad.x - 3.5, pad.y, 2.0, 0.0)):
            f = sim.camera.frame(np.array([x, y, z]), yaw, time.time())
            m = _h_mission(cfg, z)
            assert m.pad_seen(None, frame=f) and m.rejected_markers == 0, (x, y, z, yaw)
            # the H's strokes span about half the 1 m pad, from any height
            assert floor_depth_m(m.last_marker.rows_px, f.intrinsics[1], f.intrinsics[3],
                                 math.radians(cfg["sim"]["camera_pitch_deg"]), z) < 0.7
    finally:
        sim.close()
