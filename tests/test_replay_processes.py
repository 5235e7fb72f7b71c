"""Process replay: the committed simulated flight (tests/data/sim_flight.dslog)
played back on the bus with its original timing feeds real processes, as
openpilot's process replay does: the orchestrator decides on the recorded
sensors and detections, and the status API serves the recorded streams."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from dronesem.bus import Subscriber
from dronesem.decide.orchestrator import Orchestrator
from dronesem.recording import Player, messages

LOG = Path(__file__).parent / "data" / "sim_flight.dslog"


class RecordingVehicle:
    def __init__(self):
        self.velocities: list[tuple] = []

    def send_velocity(self, vx, vy, vz_up, yaw):
        self.velocities.append((vx, vy, vz_up, yaw))

    def hover(self):
        self.velocities.append((0.0, 0.0, 0.0, 0.0))

    def land(self):
        pass


class Exploring:
    def exploring(self):
        return True

    def pad_seen(self, det, frame=None):
        return False

    def sighting_text(self):
        return ""

    def request_land(self, reason):
        pass

    def info(self):
        return {"phase": "explore"}


def play(config, topics, speed=1.0):
    player = Player(LOG, config, topics, speed=speed)
    th = threading.Thread(target=player.run, daemon=True)
    th.start()
    return player, th


def test_orchestrator_decides_on_the_recorded_flight(bus_config):
    bus_config["orchestrator"].update(policy="rule", decision_hz=5.0)
    veh = RecordingVehicle()
    node = Orchestrator(bus_config, connect_vehicle=False, vehicle=veh, mission=Exploring())
    commands = Subscriber("commands", bus_config)
    t_node = threading.Thread(target=node.run, kwargs={"duration_s": 30}, daemon=True)
    t_node.start()
    time.sleep(0.5)
    player, t_play = play(bus_config, ["sensors", "detections", "scene", "depth", "telemetry"])
    got = []
    t_end = time.monotonic() + 20
    while t_play.is_alive() and time.monotonic() < t_end:
        c = commands.recv(100)
        if c is not None:
            got.append(c)
    player.stop()
    node.stop()
    t_node.join(5)
    commands.close()
    sources = {c.source for c in got}
    assert "rule" in sources, sources
    rule = [c for c in got if c.source == "rule"]
    # Sensors arrive at the recorded 100 Hz, so decisions are made on fresh data...
    assert len(rule) >= 20
    assert all(c.e2e_ms is not None and 0 <= c.e2e_ms < 1000 for c in rule)
    # ...and they are clamped and reach the vehicle.
    lim = bus_config["limits"]
    assert all(abs(c.vx) <= lim["vxy"] and abs(c.vy) <= lim["vxy"] and abs(c.vz) <= lim["vz"] for c in got)
    assert veh.velocities
    # The recorded flight never came near a wall: no reflex on these readings.
    recorded_min = min(
        min(v for v in (s.tof_mm.front, s.tof_mm.back, s.tof_mm.left, s.tof_mm.right) if v is not None)
        for _, _, s in messages(LOG, ["sensors"])
    )
    if recorded_min > 400:
        assert "reflex" not in sources


def test_api_serves_the_recorded_streams(bus_config):
    from dronesem.api.app import create_app
    from dronesem.api.state import BusState

    state = BusState(bus_config)
    state.start()
    time.sleep(0.5)
    player, t_play = play(bus_config, ["frames", "sensors", "detections", "commands", "health"], speed=2.0)
    t_play.join(20)
    time.sleep(0.3)
    client = create_app(state, bus_config).test_client()
    r = client.get("/api/topics/sensors/latest")
    assert r.status_code == 200
    body = r.get_json()
    # the last sample of the recording, as recorded
    (last,) = [s for _, _, s in messages(LOG, ["sensors"])][-1:]
    assert body["message"]["tof_mm"] == {k: getattr(last.tof_mm, k) for k in body["message"]["tof_mm"]}
    assert set(body["message"]["tof_mm"]) == {"front", "back", "right", "left", "up", "down"}
    assert body["message"]["sender_seq"] == last.sender_seq
    r = client.get("/api/frame.jpg")
    assert r.status_code == 200 and r.data[:2] == b"\xff\xd8"
    lat = client.get("/api/latency").get_json()
    assert "sensors" in lat["stages"]
    state.stop()
