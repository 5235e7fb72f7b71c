"""The simulated ESP32 receiver: a real pty whose frames the real codec parses."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("pybullet")
import serial  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from dronesem.link import codec  # noqa: E402
from dronesem.sim.node import Simulation  # noqa: E402


@pytest.fixture
def sim(bus_config, tmp_path):
    bus_config["sim"]["serial_link"] = str(tmp_path / "serial-link")
    s = Simulation(bus_config, camera=False, udp=False)
    yield s
    s.close()


def read_frames(port, parser, sim, seconds):
    out = []
    end = sim.t + seconds
    while sim.t < end:
        sim.tick()
        data = port.read(65536)
        if data:
            out += parser.feed(data)
    return out


def test_pty_carries_sensor_and_link_frames(sim, tmp_path):
    link = tmp_path / "serial-link"
    assert link.is_symlink() and os.readlink(link) == sim.receiver.slave_name
    port = serial.Serial(str(link), 921600, timeout=0)
    parser = codec.FrameParser()
    frames = read_frames(port, parser, sim, 2.0)
    port.close()
    assert parser.total_errors() == 0
    samples = [f.value for f in frames if f.ftype == codec.TYPE_SENSOR]
    status = [f.value for f in frames if f.ftype == codec.TYPE_LINK_STATUS]
    mav = [f.value for f in frames if f.ftype == codec.TYPE_MAVLINK]
    assert 195 <= len(samples) <= 201  # 100 Hz for 2 simulated seconds
    assert [s.sender_seq for s in samples] == list(range(samples[0].sender_seq, samples[0].sender_seq + len(samples)))
    assert np.diff([s.sender_ms for s in samples]).mean() == pytest.approx(10, abs=0.5)
    assert len(status) in (2, 3) and status[-1].espnow_ok >= 195 and -60 < status[-1].rssi < -20
    # The flight controller's streams come through the serial link as 0x02 frames.
    mp = mavlink.MAVLink(None)
    msgs = [m for chunk in mav for m in (mp.parse_buffer(chunk) or [])]
    assert "HEARTBEAT" in {m.get_type() for m in msgs}
    # On the floor at the porch's centre: the walls are 2 m away (minus half their thickness),
    # the ceiling 2.6 m up; the IMU feels gravity.
    last = samples[-10:]
    tof = np.array([s.tof_raw for s in last])
    med = dict(zip(codec.TOF_ORDER, np.median(tof, axis=0)))
    assert med["back"] == pytest.approx(1950, abs=40)
    assert med["left"] == pytest.approx(1950, abs=40)
    assert med["right"] == pytest.approx(1950, abs=40)
    assert med["up"] == pytest.approx(2600 - 60, abs=40)
    acc = np.array([s.accel_mps2 for s in last]).mean(axis=0)
    assert acc[2] == pytest.approx(9.81, abs=0.1) and abs(acc[0]) < 0.1


def test_tof_noise_is_about_the_papers(sim):
    pos = np.array([2.0, 2.0, 1.0])
    truth = sim.tof.true_ranges(pos, 0.0)
    errs = []
    for _ in range(300):
        raw, _ = sim.tof.read(pos, 0.0)
        for r, t in zip(raw, truth):
            if r != codec.TOF_OUT_OF_RANGE and np.isfinite(t):
                errs.append(abs(r / 1000 - t))
    assert 0.008 < np.mean(errs) < 0.025  # MAE ~1.4 cm


def test_out_of_range_reads_8190(sim):
    # Look east from the porch's doorway down the long axis: more than 4 m of open space.
    raw, truth = sim.tof.read(np.array([3.9, 2.0, 1.0]), 0.0)
    assert truth[0] > 4.0 or not np.isfinite(truth[0])
    assert raw[0] == codec.TOF_OUT_OF_RANGE


def test_mavlink_relayed_to_the_flight_controller(sim, tmp_path):
    port = serial.Serial(str(tmp_path / "serial-link"), 921600, timeout=0)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    for msg in (gcs.heartbeat_encode(6, 8, 0, 0, 0),
                gcs.set_mode_encode(1, 1, 4),
                gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)):
        for frame in codec.encode_mavlink(msg.pack(gcs)):
            port.write(frame)
    port.write(b"\x00garbage\xa5")  # the receiver resynchronises like the host does
    parser = codec.FrameParser()
    frames = read_frames(port, parser, sim, 0.5)
    port.close()
    mp = mavlink.MAVLink(None)
    msgs = [m for f in frames if f.ftype == codec.TYPE_MAVLINK for m in (mp.parse_buffer(f.value) or [])]
    acks = [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert (11, 0) in acks and (400, 0) in acks
    assert sim.fc.armed and sim.fc.mode == 4
    assert [k for _, link, k in sim.fc.received] == ["SET_MODE", "COMMAND_LONG"]
    assert {link for _, link, _ in sim.fc.received} == {"serial"}


def test_nobody_reading_does_not_block_and_link_is_removed(bus_config, tmp_path):
    bus_config["sim"]["serial_link"] = str(tmp_path / "link")
    s = Simulation(bus_config, camera=False, udp=False)
    while s.receiver.flushes == 0 and s.t < 60.0:  # until the pty's buffer is full
        s.run_for(1.0)
    assert s.receiver.flushes > 0
    t_full = s.t
    s.run_for(0.5)
    port = serial.Serial(str(tmp_path / "link"), 921600, timeout=0)
    parser = codec.FrameParser()
    frames = read_frames(port, parser, s, 0.2)
    port.close()
    # a reader that comes late gets recent samples, not seconds-old ones
    samples = [f.value for f in frames if f.ftype == codec.TYPE_SENSOR]
    assert samples and samples[0].sender_ms > (t_full - 1.0) * 1000
    s.close()
    assert not (tmp_path / "link").exists() and not (tmp_path / "link").is_symlink()


def test_refuses_to_replace_a_real_file(bus_config, tmp_path):
    real = tmp_path / "not-a-link"
    real.write_text("keep me")
    bus_config["sim"]["serial_link"] = str(real)
    with pytest.raises(OSError, match="not a symlink"):
        Simulation(bus_config, camera=False, udp=False)
    assert real.read_text() == "keep me"


def test_udp_port_in_use_says_so(bus_config, tmp_path):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    bus_config["sim"].update({"serial_link": str(tmp_path / "serial"),
                              # the busy port, as this config names it (port + bus.port_offset)
                              "mavlink_udp": f"127.0.0.1:{s.getsockname()[1] - bus_config['bus']['port_offset']}"})
    try:
        with pytest.raises(OSError, match="another simulator"):
            Simulation(bus_config, camera=False, receiver=False)
    finally:
        s.close()


def test_tof_cone_sees_the_nearest_surface(sim):
    from dronesem.sim.receiver import TofModel

    # Facing north-west at a wall 1.95 m away, the axis points through the bedroom
    # doorway; the cone's edge (12.5 degrees nearer the wall's normal) does not.
    pos, yaw = np.array([2.5, 2.0, 1.0]), np.radians(120)
    cone = sim.tof.true_ranges(pos, yaw)[0]
    assert cone == pytest.approx(1.95 / np.cos(np.radians(17.5)), abs=0.01)
    one_ray = TofModel(sim.client, np.random.default_rng(0), fov_deg=0.0).true_ranges(pos, yaw)[0]
    assert one_ray > 2.5
    # side sensors do not see the floor, even on the ground
    low = sim.tof.true_ranges(np.array([2.0, 2.0, 0.06]), 0.0)
    assert low[1] == pytest.approx(1.95, abs=0.01)


def test_a_surface_inside_the_minimum_range_reads_too_close():
    """A wall closer than the ToF's 30 mm minimum range gives a raw reading below 30 mm
    (never 8190 or 0xFFFF), which the host reads as too close (0 mm), not unknown."""
    import pybullet as p

    from dronesem.sim.receiver import TofModel

    client = p.connect(p.DIRECT)
    try:
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.5, 2.0, 2.0], physicsClientId=client)
        p.createMultiBody(0, box, basePosition=[0.51, 0.0, 0.0], physicsClientId=client)  # face at x = 0.01 m
        tof = TofModel(client, np.random.default_rng(0))
        for _ in range(50):
            raw, truth = tof.read(np.array([0.0, 0.0, 0.0]), 0.0)  # facing +x: the front sensor sees the wall
            assert truth[0] == pytest.approx(0.01, abs=1e-3)
            assert 0 <= raw[0] < codec.TOF_MIN_MM
            assert codec.tof_valid(raw[0]) == 0
    finally:
        p.disconnect(client)
