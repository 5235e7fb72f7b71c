"""The closed loop, headless, for 60 simulated seconds with the rule policy:
`dronesem up` runs the simulator, the sensors bridge and the orchestrator; the
drone takes off and explores; every command reaches the simulated flight
controller as MAVLink; nothing is hit; the flight report agrees with the
readings that went over the bus."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml

pytest.importorskip("pybullet")

from dronesem.bus import Subscriber  # noqa: E402
from dronesem.link import codec  # noqa: E402
from dronesem.sim import report as rep  # noqa: E402

SIM_SECONDS = 60.0


class Recorder(threading.Thread):
    def __init__(self, topic: str, cfg: dict):
        super().__init__(daemon=True)
        self.sub = Subscriber(topic, cfg)
        self.msgs: list = []
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.is_set():
            m = self.sub.recv(timeout_ms=100)
            if m is not None:
                self.msgs.append(m)
        self.sub.close()


@pytest.mark.slow
def test_closed_loop_flight(bus_config, tmp_path):
    cfg = {
        "bus": {"port_offset": bus_config["bus"]["port_offset"]},
        "run": {"dir": str(tmp_path / "runs")},
        "orchestrator": {"policy": "rule"},
        "mission": {"sync_s": 3.0, "land_on": "never"},
        "sim": {"serial_link": str(tmp_path / "sim-serial"), "mavlink_udp": "127.0.0.1:0", "gui": "off",
                "duration_s": 0.0},
        "api": {"enabled": False}, "vlm": {"enabled": False}, "depth": {"enabled": False},
        "gui": {"enabled": "off"},
    }
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    commands = Recorder("commands", bus_config)
    sensors = Recorder("sensors", bus_config)
    commands.start()
    sensors.start()
    # Wall seconds: start-up (slow on a loaded machine), then more than SIM_SECONDS of flight.
    out = subprocess.run(
        [sys.executable, "-m", "dronesem.cli", "up", "--headless", "--only", "sim,sensors,orchestrator",
         "--config", str(path), "--duration", str(SIM_SECONDS + 30)],
        capture_output=True, text=True, timeout=SIM_SECONDS + 150,
    )
    commands.halt.set()
    sensors.halt.set()
    commands.join(5)
    sensors.join(5)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    run = Path(tmp_path / "runs" / "latest").resolve()
    report = json.loads((run / rep.REPORT_NAME).read_text())
    log = rep.FlightLog.load(run / rep.LOG_NAME)
    fc = json.loads((run / rep.FC_LOG_NAME).read_text())
    a = log.arrays()

    # It flew for the whole minute: took off to the mission's 1 m and moved.
    assert report["duration_s"] >= SIM_SECONDS
    assert report["flight_time_s"] > 30
    took_off = [i for i in range(1, len(a["t"])) if a["phase"][i - 1] == "takeoff" and a["phase"][i] != "takeoff"]
    assert took_off and a["alt"][took_off[0]] == pytest.approx(1.0, abs=0.1)
    # (the rule policy then centres it between floor and ceiling)
    assert 0.5 < a["alt"][-1] < 2.2
    assert report["path_length_m"] > 1.0
    assert report["collisions"] == 0, report["collision_list"]

    # Every command the orchestrator published while exploring reached the flight
    # controller as SET_POSITION_TARGET_LOCAL_NED, in order (body frame, z down).
    sp = [e for e in fc["applied"] if e.get("msg") == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sp) > 20 and all(e["frame"] in (8, 9) for e in sp)
    vel = lambda c: (c.vx, c.vy, -c.vz)  # noqa: E731
    # MAVLink carries float32; the FC's log rounds to 3 decimals
    same = lambda a, b: all(abs(x - y) < 2e-3 for x, y in zip(a, b))  # noqa: E731
    moving = [e for e in sp if any(e["vel"])]
    assert moving, "the drone was never told to move"
    t_first, t_last = moving[0]["wall"], sp[-1]["wall"]
    # (the commands' wall stamps and the FC's receipt times are on the same clock)
    # A reflex is published at the sensor rate but sent again only when it changes
    # (or at reflex_send_hz): those repeats are not expected at the FC.
    expected, last_reflex = [], None
    for c in commands.msgs:
        if c.source == "reflex":
            key = (round(c.vx, 3), round(c.vy, 3), round(c.vz, 3))  # as the orchestrator compares them
            if key == last_reflex:
                continue
            last_reflex = key
        else:
            last_reflex = None
        expected.append(c)
    # The orchestrator sends to the vehicle just before it publishes (stamp), so
    # the FC may see a command a moment before its stamp.
    lo, hi = -0.25, 2.0
    window = [c for c in expected if t_first + 0.5 < c.stamp < t_last - 2.0]
    assert len(window) > 10
    # Match each command, in order, to the next unused set-point with its values
    # (on a loaded 2-core machine the hop through the bridge can take a while).
    used: set[int] = set()
    for c in window:
        hit = next((i for i, e in enumerate(sp) if i not in used and same(e["vel"], vel(c))
                    and lo <= e["wall"] - c.stamp < hi), None)
        if hit is None:
            near = [(round(x.stamp - c.stamp, 3), x.source, vel(x)) for x in commands.msgs if abs(x.stamp - c.stamp) < 1.5]
            fcn = [(round(e["wall"] - c.stamp, 3), e["vel"], e["type_mask"]) for e in sp if abs(e["wall"] - c.stamp) < 1.5]
            raise AssertionError(f"command {vel(c)} ({c.source}, {c.reason}) at {c.stamp:.2f} never reached the FC;"
                                 f" published near: {near}; FC near: {fcn}")
        used.add(hit)
    for e in moving:
        near = [(round(c.stamp - e["wall"], 3), c.source, vel(c)) for c in commands.msgs
                if abs(c.stamp - e["wall"]) < 1.0]
        # (a held command may go out again later than its first publication)
        assert any(same(e["vel"], vel(c)) and lo <= e["wall"] - c.stamp for c in commands.msgs), \
            f"the FC got {e['vel']} at {e['wall']:.2f} which nobody published; published near: {near}"
    kinds = {k for _, link, k in fc["received"]}
    assert {"COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds
    assert {link for _, link, _ in fc["received"]} == {"serial"}  # through the receiver pty

    # The report agrees with the readings: those that went over the bus are the
    # logged raw values, and the numbers recomputed from the log are the report's.
    by_seq = {int(s): row for s, row in zip(a["seq"], a["tof"])}
    assert len(sensors.msgs) > 0.8 * SIM_SECONDS * 100
    for m in sensors.msgs:
        raw = by_seq[m.sender_seq]
        for side, v in zip(codec.TOF_ORDER, raw):
            assert getattr(m.tof_mm, side) == codec.tof_valid(int(v))
    again = rep.build_report(log, offsets_mm=report["shield_offsets_mm"], collisions=report["collision_list"])
    for k in ("shield_breaches", "shield_breaches_by_side", "mean_clearance_mm", "rooms_visited", "path_length_m"):
        assert again[k] == report[k], k
