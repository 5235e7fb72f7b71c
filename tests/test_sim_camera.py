"""The simulated camera: renders with ground truth, published as SimFrames on real ZeroMQ."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("pybullet")

from dronesem.bus import Publisher, Subscriber  # noqa: E402
from dronesem.sim.node import Simulation  # noqa: E402


@pytest.fixture
def sim(bus_config, tmp_path):
    bus_config["sim"]["serial_link"] = str(tmp_path / "serial")
    bus_config["camera"]["width"], bus_config["camera"]["height"] = 160, 120
    s = Simulation(bus_config, receiver=False, udp=False)
    yield s
    s.close()


def project(cam, pos, yaw, point):
    eye, target, up = cam.pose(pos, yaw)
    eye, f, u = np.array(eye), np.array(target) - np.array(eye), np.array(up)
    r = np.cross(f, u)
    d = np.array(point) - eye
    xc, yc, zc = d @ r, -(d @ u), d @ f
    fx, fy, cx, cy = cam.K
    return fx * xc / zc + cx, fy * yc / zc + cy, zc


def test_frames_at_the_render_rate_with_ground_truth(sim):
    """sim.render_fps (10 by default: the detector's rate), or camera.fps when it is 0."""
    v = sim.vehicle
    v.start_motors()
    v.takeoff(1.0)
    frames = sim.run_for(2.0, render=True)
    assert sim.config["sim"]["render_fps"] == 10.0
    assert len(frames) == pytest.approx(2.0 * 10.0, abs=1)
    f = frames[-1]
    assert (f.width, f.height) == (160, 120)
    rgb = np.frombuffer(f.rgb, np.uint8).reshape(120, 160, 3)
    depth = np.frombuffer(f.depth, np.float32).reshape(120, 160)
    seg = np.frombuffer(f.seg, np.int32).reshape(120, 160)
    assert rgb.std() > 5  # a real picture, not a blank
    assert v.uid not in np.unique(seg)  # the drone does not see itself
    # The table in the living room, seen through the porch's doorway: its front face
    # projects where the seg mask says "table" and the depth is its distance.
    table = next(b for b in sim.world.objects() if b.class_name == "table" and b.room == 2)
    pt = [table.center[0] - table.dims[2] / 2, table.center[1], 0.3]
    u, w, z = project(sim.camera, v.state.pos, v.state.yaw, pt)
    assert 0 <= u < 160 and 0 <= w < 120
    assert seg[int(w), int(u)] == table.uid
    assert depth[int(w), int(u)] == pytest.approx(z, rel=0.03)
    names = {o.class_name for o in f.objects}
    assert "table" in names
    obj = next(o for o in f.objects if o.uid == table.uid)
    assert obj.dims_m == list(table.dims)
    fx, fy, cx, cy = f.intrinsics
    assert fy == pytest.approx(60 / math.tan(math.radians(30)), rel=1e-6) and fx == fy and (cx, cy) == (80, 60)


def test_landing_pad_is_visible_from_the_guest_room_door(sim):
    pad = sim.plan.pad
    frame = sim.camera.frame(np.array([pad.x - 1.4, pad.y, 1.0]), 0.0, time.time())
    assert "landing_pad" in {o.class_name for o in frame.objects}


def test_published_on_zeromq(sim, bus_config):
    pub = Publisher("sim_camera", bus_config)
    sub = Subscriber("sim_camera", bus_config)
    time.sleep(0.3)  # slow joiner
    got = None
    for _ in range(30):
        for f in sim.run_for(0.1, render=True):
            pub.send(f)
        got = sub.recv_latest(timeout_ms=50) or got
        if got is not None:
            break
    pub.close()
    sub.close()
    assert got is not None and got.frame_id >= 1
    assert len(got.rgb) == 160 * 120 * 3 and len(got.depth) == 160 * 120 * 4 and len(got.seg) == 160 * 120 * 4
    assert got.src_stamp is not None and got.stamp >= got.src_stamp
