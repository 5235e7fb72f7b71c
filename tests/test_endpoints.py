"""bus.port_offset moves a whole system: the bus, the status API, the simulated
flight controller's UDP port, its serial link and the MAVLink URL that reaches
it; two systems then run side by side on one machine."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest
import yaml

from dronesem import endpoints
from dronesem.config import ConfigError, load_config


def cfg(offset: int, *sets: str) -> dict:
    return load_config(overrides=[f"bus.port_offset={offset}", *sets])


def test_api_and_simulator_ports_follow_the_offset():
    assert endpoints.api_port(cfg(0)) == 5000
    assert endpoints.api_port(cfg(300)) == 5300
    assert endpoints.sim_mavlink_udp(cfg(300)) == ("127.0.0.1", 14851)
    assert endpoints.sim_mavlink_udp(cfg(0)) == ("127.0.0.1", 14551)
    # 0 is "any free port", whatever the offset
    assert endpoints.api_port(cfg(300, "api.port=0")) == 0
    assert endpoints.sim_mavlink_udp(cfg(300, "sim.mavlink_udp=127.0.0.1:0")) == ("127.0.0.1", 0)
    with pytest.raises(ConfigError, match="sim.mavlink_udp 14551 \\+ bus.port_offset 60000"):
        endpoints.sim_mavlink_udp(cfg(60000))
    with pytest.raises(ConfigError, match="host:port"):
        endpoints.sim_mavlink_udp(cfg(0, "sim.mavlink_udp=localhost"))


def test_serial_link_follows_the_offset():
    assert endpoints.serial_link(cfg(0)).name == "sim-serial-0"
    assert endpoints.serial_link(cfg(300)).name == "sim-serial-300"
    assert endpoints.serial_link(cfg(300, "sim.serial_link=/tmp/x/link")).as_posix() == "/tmp/x/link"


def test_the_url_of_the_simulated_flight_controller_follows_the_offset():
    c = cfg(300)
    assert endpoints.mavlink_url(c, "udpout:127.0.0.1:14551") == "udpout:127.0.0.1:14851"
    assert endpoints.mavlink_url(c, "udpout:localhost:14551") == "udpout:localhost:14851"
    assert endpoints.mavlink_url(cfg(0), "udpout:127.0.0.1:14551") == "udpout:127.0.0.1:14551"
    for other in ("bridge", "tcp:127.0.0.1:5760", "udpin:127.0.0.1:14550", "/dev/ttyACM0",
                  "udpout:10.0.0.7:14551"):
        assert endpoints.mavlink_url(c, other) == other  # SITL, MAVProxy, a cable, another machine
    assert endpoints.mavlink_url(cfg(300, "mavlink.url=udpout:127.0.0.1:14551")) == "udpout:127.0.0.1:14851"


def test_the_vehicle_opens_the_shifted_url(monkeypatch):
    from dronesem.vehicle import transport

    seen = []
    monkeypatch.setattr(transport, "MavutilTransport", lambda url, *a: seen.append(url))
    transport.open_transport(cfg(300), "udpout:127.0.0.1:14551")
    assert seen == ["udpout:127.0.0.1:14851"]


def _get(url: str, timeout: float = 2.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.loads(r.read())


def _procs(status: dict) -> dict:
    return {p["name"]: p for p in status["processes"]}


def test_two_systems_side_by_side(bus_config, tmp_path):
    """`dronesem up` twice on one machine, the same config but for bus.port_offset
    and the run folder: each API answers on its own port about its own processes,
    each simulator listens on its own UDP port and serial link, and each
    orchestrator's vehicle (mavlink.url udpout to the simulator's configured
    address) reaches its own simulator's flight controller."""
    pytest.importorskip("pybullet")
    base = bus_config["bus"]["port_offset"]  # a block of 100 ports of this test's own
    systems = []
    try:
        for k, off in enumerate((base, base + 50)):
            conf = {
                "bus": {"port_offset": off},
                "run": {"dir": str(tmp_path / f"runs{k}")},
                "orchestrator": {"policy": "rule"},
                "mavlink": {"url": "udpout:127.0.0.1:14551"},
                "mission": {"enabled": False},
                "sim": {"gui": "off", "render_fps": 2.0, "report": False,
                        "serial_link": str(tmp_path / "sim-serial-{port_offset}")},
                "vlm": {"enabled": False}, "depth": {"enabled": False}, "gui": {"enabled": "off"},
                "api": {"token": "t"},
            }
            path = tmp_path / f"system{k}.yaml"
            path.write_text(yaml.safe_dump(conf))
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            proc = subprocess.Popen(
                [sys.executable, "-m", "dronesem.cli", "up", "--headless", "--only", "sim,api,orchestrator",
                 "--config", str(path), "--duration", "90"],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
            systems.append((off, proc))
        deadline = time.monotonic() + 75
        seen: dict[int, dict] = {}
        while time.monotonic() < deadline and len(seen) < 2:
            for off, proc in systems:
                assert proc.poll() is None, proc.stdout.read()[-3000:]
                try:
                    procs = _procs(_get(f"http://127.0.0.1:{5000 + off}/api/status"))
                except OSError:
                    continue
                veh = procs.get("orchestrator", {}).get("info", {}).get("vehicle", {})
                sim = procs.get("sim", {}).get("info", {}).get("sim", {})
                if veh.get("connected") and sim.get("mavlink_udp"):
                    seen[off] = {"sim": sim, "vehicle": veh}
            time.sleep(0.5)
        assert len(seen) == 2, f"not both up and connected: {seen}"
        for off, s in seen.items():
            assert s["sim"]["mavlink_udp"] == f"127.0.0.1:{14551 + off}"
            assert s["sim"]["serial_link"].endswith(f"sim-serial-{off}")
            assert not s["sim"].get("external")  # its own simulator, not the other system's
    finally:
        for _, proc in systems:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for _, proc in systems:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
