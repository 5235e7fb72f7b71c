"""The vehicle layer and the mission against the project's simulated ArduCopter
(dronesem.sim: pybullet body + MAVLink flight controller) over real UDP.

The closed-loop flights are marked slow (run them with ``-m slow``); the
bridge test runs by default. Two independent implementations of the frame
conventions meet here: climbing
must raise the simulated body, "forward" must move it along its heading and a
positive yaw must turn it clockwise seen from above.
"""

from __future__ import annotations

import copy
import math
import socket
import threading
import time

import pytest

pytest.importorskip("pybullet")

from dronesem.messages import DetectedObject, Detections  # noqa: E402
from dronesem.vehicle import Mission, Vehicle  # noqa: E402

SPEED = 4.0  # simulated seconds per wall second


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class SimRunner:
    """Steps dronesem.sim.node.Simulation in a thread at SPEED x real time."""

    def __init__(self, config: dict, receiver: bool = False, udp: bool = True):
        from dronesem.sim.node import Simulation

        self.sim = Simulation(config, gui=False, camera=False, receiver=receiver, udp=udp)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set():
            with self.lock:
                self.sim.tick(render=False)
                ahead = self.sim.t / SPEED - (time.monotonic() - t0)
            if ahead > 0:
                time.sleep(min(ahead, 0.01))

    def start(self) -> "SimRunner":
        self._thread.start()
        return self

    def read(self):
        with self.lock:
            v = self.sim.vehicle
            return v.altitude, tuple(v.state.pos), v.state.yaw, self.sim.fc.armed, self.sim.fc.mode

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(3.0)
        try:
            self.sim.close()
        except Exception:
            pass


@pytest.fixture
def sim_setup(bus_config):
    cfg = copy.deepcopy(bus_config)
    port = free_udp_port()
    # sim.mavlink_udp follows bus.port_offset: configure the port that lands on the free one.
    cfg["sim"]["mavlink_udp"] = f"127.0.0.1:{port - int(cfg['bus']['port_offset'])}"
    cfg["sim"]["report"] = False
    cfg["mavlink"].update({"ack_timeout_s": 0.5, "retries": 3, "stream_hz": 0})
    cfg["mission"].update({"sync_s": 0.3, "takeoff_m": 1.0, "pad_confirm": 1, "connect_timeout_s": 5.0,
                           "takeoff_timeout_s": 10.0, "land_timeout_s": 10.0})
    runner = SimRunner(cfg).start()
    yield cfg, runner, f"udpout:127.0.0.1:{port}"
    runner.stop()


@pytest.mark.slow
def test_mission_flies_the_simulated_arducopter(sim_setup):
    cfg, runner, url = sim_setup
    v = Vehicle(cfg, url=url)
    v.connect(timeout_s=5.0)
    m = Mission(v, cfg)
    try:
        m.start()
        deadline = time.monotonic() + 10
        while m.phase != "explore" and time.monotonic() < deadline:
            assert m.phase != "failed", m.error
            time.sleep(0.02)
        assert m.phase == "explore", m.phase
        alt, pos0, yaw0, armed, mode = runner.read()
        assert armed and mode == 4 and alt > 0.85
        assert v.state.alt_m == pytest.approx(alt, abs=0.15)

        # Climb (vz up), then forward, then a turn to the right, each for ~1 s of sim time.
        for _ in range(5):
            v.send_velocity(0.0, 0.0, 0.3, 0.0)
            time.sleep(0.05)
        time.sleep(0.3)
        alt2, _, _, _, _ = runner.read()
        assert alt2 > alt + 0.1, (alt, alt2)

        _, pos1, yaw1, _, _ = runner.read()
        for _ in range(5):
            v.send_velocity(0.4, 0.0, 0.0, 0.0)
            time.sleep(0.05)
        time.sleep(0.3)
        _, pos2, _, _, _ = runner.read()
        dx, dy = pos2[0] - pos1[0], pos2[1] - pos1[1]
        along = dx * math.cos(yaw1) + dy * math.sin(yaw1)  # sim yaw: CCW from +x (east)
        across = -dx * math.sin(yaw1) + dy * math.cos(yaw1)
        assert along > 0.15 and abs(across) < 0.5 * along, (along, across)

        v.hover()
        _, _, yaw_a, _, _ = runner.read()
        v.send_velocity(0.0, 0.0, 0.0, 0.6)  # turn right once (relative yaw)
        time.sleep(0.6)
        _, _, yaw_b, _, _ = runner.read()
        turn = math.atan2(math.sin(yaw_b - yaw_a), math.cos(yaw_b - yaw_a))
        assert turn == pytest.approx(-0.6, abs=0.15)  # right = clockwise = CCW angle decreases

        pad = Detections(frame_id=1, objects=[DetectedObject(
            bbox=[0, 0, 9, 9], score=0.9, class_id=0, class_name="landing_pad", distance_m=1.0)])
        assert m.pad_seen(pad)
        m.request_land("landing pad seen")
        deadline = time.monotonic() + 10
        while m.phase != "landed" and time.monotonic() < deadline:
            assert m.phase != "failed", m.error
            time.sleep(0.02)
        assert m.phase == "landed"
        alt3, _, _, armed3, mode3 = runner.read()
        assert not armed3 and mode3 == 9 and alt3 < 0.1
    finally:
        m.stop()
        v.close()


def test_bridge_through_the_sensors_process_and_the_simulated_receiver(bus_config, tmp_path):
    """url: bridge end to end: Vehicle -> mavlink_tx -> sensors process -> pty ->
    simulated ESP32 receiver -> flight controller, and back as telemetry."""
    from dronesem.link.sensors import SensorsNode

    cfg = copy.deepcopy(bus_config)
    cfg["sensors"]["port"] = "sim"
    cfg["sim"]["serial_link"] = str(tmp_path / "sim-serial")
    cfg["sim"]["report"] = False
    cfg["mavlink"].update({"url": "bridge", "ack_timeout_s": 0.5, "retries": 4, "stream_hz": 0})
    runner = SimRunner(cfg, receiver=True, udp=False).start()
    node = SensorsNode(cfg)
    th = threading.Thread(target=node.run, daemon=True)
    th.start()
    v = Vehicle(cfg)
    try:
        v.connect(timeout_s=10.0)
        v.set_mode("GUIDED")
        v.arm()
        v.takeoff(0.6)
        deadline = time.monotonic() + 5
        while v.state.alt_m < 0.5 and time.monotonic() < deadline:
            time.sleep(0.05)
        alt, _, _, armed, mode = runner.read()
        assert armed and mode == 4 and alt > 0.5, (alt, armed, mode)
        assert v.state.alt_m == pytest.approx(alt, abs=0.15)
        v.land()
        deadline = time.monotonic() + 6
        while v.state.armed and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not v.state.armed and v.state.mode == "LAND"
        assert [c["result"] for c in v.command_log()] == ["ACCEPTED"] * 4
    finally:
        v.close()
        node.stop()
        th.join(3.0)
        runner.stop()


@pytest.mark.slow
@pytest.mark.parametrize("control,takeoff", [("rc_override", "auto"), ("guided_nogps", "command")])
def test_old_board_controls_fly_the_simulated_arducopter(sim_setup, control, takeoff):
    """ALT_HOLD with RC overrides (climb on the throttle) and GUIDED_NOGPS with
    attitude targets: both reach the exploration height, fly forward, land."""
    cfg, runner, url = sim_setup
    cfg = copy.deepcopy(cfg)
    cfg["mavlink"]["control"] = control
    cfg["mission"].update({"takeoff": takeoff, "climb_mps": 0.6})
    v = Vehicle(cfg, url=url)
    v.connect(timeout_s=5.0)
    m = Mission(v, cfg)
    try:
        m.start()
        deadline = time.monotonic() + 10
        while m.phase != "explore" and time.monotonic() < deadline:
            assert m.phase != "failed", m.error
            time.sleep(0.02)
        assert m.phase == "explore", m.phase
        alt, pos1, yaw1, armed, mode = runner.read()
        assert armed and mode == {"rc_override": 2, "guided_nogps": 20}[control] and alt > 0.8
        for _ in range(8):
            v.send_velocity(0.4, 0.0, 0.0, 0.0)
            time.sleep(0.05)
        v.hover()
        time.sleep(0.2)
        _, pos2, _, _, _ = runner.read()
        dx, dy = pos2[0] - pos1[0], pos2[1] - pos1[1]
        along = dx * math.cos(yaw1) + dy * math.sin(yaw1)
        across = -dx * math.sin(yaw1) + dy * math.cos(yaw1)
        assert along > 0.1 and abs(across) < 0.5 * along, (along, across)
        m.request_land("test")
        deadline = time.monotonic() + 10
        while m.phase != "landed" and time.monotonic() < deadline:
            assert m.phase != "failed", m.error
            time.sleep(0.02)
        assert m.phase == "landed"
        assert not runner.read()[3]
    finally:
        m.stop()
        v.close()


class RecordingTransport:
    """A UDP transport that keeps every datagram it writes and reads."""

    def __init__(self, url: str):
        from dronesem.vehicle.transport import MavutilTransport

        self.inner = MavutilTransport(url)
        self.describe = "recording " + url
        self.sent: list[bytes] = []
        self.received: list[bytes] = []

    def write(self, data: bytes) -> int:
        self.sent.append(bytes(data))
        return self.inner.write(data)

    def read(self, timeout_s: float) -> bytes:
        data = self.inner.read(timeout_s)
        if data:
            self.received.append(data)
        return data

    def take_decoded(self):
        return []

    def close(self) -> None:
        self.inner.close()


@pytest.mark.parametrize("control", ["guided", "guided_nogps", "rc_override"])
def test_mavlink_1_in_each_control_mode(sim_setup, control):
    """mavlink.version: 1 against the simulated ArduCopter: the vehicle sends
    only MAVLink 1 packets (start byte 0xFE), the flight controller answers in
    MAVLink 1, and each control mode still takes off and flies forward."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    cfg, runner, url = sim_setup
    cfg = copy.deepcopy(cfg)
    cfg["mavlink"].update({"version": 1, "control": control})
    rec: list[RecordingTransport] = []
    v = Vehicle(cfg, url=url, transport_factory=lambda c, u: rec.append(RecordingTransport(u)) or rec[-1])
    try:
        v.connect(timeout_s=5.0)
        v.set_mode({"guided": "GUIDED", "guided_nogps": "GUIDED_NOGPS", "rc_override": "ALT_HOLD"}[control])
        v.arm()
        if control == "rc_override":  # ALT_HOLD has no take-off command: climb on the throttle
            deadline = time.monotonic() + 5
            while runner.read()[0] < 0.5 and time.monotonic() < deadline:
                v.send_velocity(0.0, 0.0, 0.6, 0.0)
                time.sleep(0.05)
        else:
            v.takeoff(0.6)
        deadline = time.monotonic() + 5
        while runner.read()[0] < 0.5 and time.monotonic() < deadline:
            time.sleep(0.05)
        alt, pos1, yaw1, armed, mode = runner.read()
        assert armed and alt > 0.5 and mode == {"guided": 4, "guided_nogps": 20, "rc_override": 2}[control]
        for _ in range(8):
            v.send_velocity(0.4, 0.0, 0.0, 0.0)
            time.sleep(0.05)
        v.hover()
        time.sleep(0.2)
        _, pos2, _, _, _ = runner.read()
        dx, dy = pos2[0] - pos1[0], pos2[1] - pos1[1]
        along = dx * math.cos(yaw1) + dy * math.sin(yaw1)
        assert along > 0.05, (control, along)
        assert v.state.armed and v.state.mode in ("GUIDED", "GUIDED_NOGPS", "ALT_HOLD")
    finally:
        v.close()
    t = rec[0]
    # Every datagram both ways is one or more MAVLink 1 packets, and parses as such.
    assert len(t.sent) > 10 and len(t.received) > 10
    for direction in (t.sent, t.received):
        assert {d[0] for d in direction} == {0xFE}
        parser = mavlink.MAVLink(None)
        msgs = [m for d in direction for m in parser.parse_buffer(d) or []]
        assert msgs and all(m.get_msgbuf()[0] == 0xFE for m in msgs)
        assert parser.total_receive_errors == 0
    types = {m.get_type() for m in mavlink.MAVLink(None).parse_buffer(b"".join(t.sent))}
    setpoint = {"guided": "SET_POSITION_TARGET_LOCAL_NED", "guided_nogps": "SET_ATTITUDE_TARGET",
                "rc_override": "RC_CHANNELS_OVERRIDE"}[control]
    assert {"HEARTBEAT", "COMMAND_LONG", setpoint} <= types
    assert any(r[2] == setpoint for r in runner.sim.fc.received)  # the FC acted on them
