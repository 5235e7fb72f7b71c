"""The real `sensors` and `camera` processes against the `sim` process: the pty
serial link both ways, and simulated frames through the camera process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

pytest.importorskip("pybullet")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from dronesem.bus import Publisher, Subscriber  # noqa: E402
from dronesem.messages import MavlinkBytes  # noqa: E402


@pytest.fixture
def procs(bus_config, tmp_path):
    cfg = bus_config
    cfg["sim"].update({"serial_link": str(tmp_path / "sim-serial"), "mavlink_udp": "127.0.0.1:0", "gui": "off"})
    cfg["camera"].update({"source": "sim", "width": 160, "height": 120, "fps": 10.0})
    cfg["sensors"]["port"] = "sim"
    cfg["sensors"]["reopen_s"] = 0.2
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    started = []
    for name in ("sim", "sensors", "camera"):
        started.append(subprocess.Popen([sys.executable, "-m", "dronesem.runner", name, str(path)], env=env,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    yield cfg
    for p in started:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in started:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def wait_for(sub, cond, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = sub.recv(timeout_ms=200)
        if m is not None and cond(m):
            return m
    return None


def test_sensors_and_camera_processes_read_the_simulator(procs):
    cfg = procs
    sensors = Subscriber("sensors", cfg)
    telemetry = Subscriber("telemetry", cfg)
    frames = Subscriber("frames", cfg)
    tx = Publisher("mavlink_tx", cfg)
    try:
        # ToF and IMU frames through the pty: the drone sits at the porch's centre.
        s = wait_for(sensors, lambda m: m.tof_mm.back is not None)
        assert s is not None, "no sensors message from the simulated receiver"
        assert abs(s.tof_mm.back - 1950) < 60 and abs(s.accel_mps2[2] - 9.81) < 0.3
        n0, t0 = s.sender_seq, time.monotonic()
        time.sleep(1.0)
        last = sensors.drain()
        if last:
            rate = (last[-1].sender_seq - n0) / (time.monotonic() - t0)
            assert rate > 50  # 100 Hz of simulated time, on a loaded machine
        # The flight controller's MAVLink comes out as telemetry ...
        hb = wait_for(telemetry, lambda m: m.msg_type == "HEARTBEAT")
        assert hb is not None and hb.fields["autopilot"] == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        # ... and MAVLink sent on mavlink_tx reaches it through the pty.
        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        ack = None
        for _ in range(10):
            tx.send(MavlinkBytes(data=gcs.set_mode_encode(1, 1, 4).pack(gcs)))
            ack = wait_for(telemetry, lambda m: m.msg_type == "COMMAND_ACK", timeout=1.0)
            if ack is not None:
                break
        assert ack is not None and ack.fields["command"] == 11 and ack.fields["result"] == 0
        hb = wait_for(telemetry, lambda m: m.msg_type == "HEARTBEAT" and m.fields["custom_mode"] == 4)
        assert hb is not None
        # Simulated frames through the camera process, with the simulator's intrinsics.
        f = wait_for(frames, lambda m: True)
        assert f is not None, "no frame from the camera process"
        assert (f.width, f.height) == (160, 120) and f.intrinsics and f.jpeg[:2] == b"\xff\xd8"
    finally:
        for x in (sensors, telemetry, frames, tx):
            x.close()
