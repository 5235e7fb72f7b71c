"""The sim process: paced in real time or as fast as possible, same behaviour; report on stop."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from dronesem.bus import Subscriber  # noqa: E402
from dronesem.sim import report as rep  # noqa: E402
from dronesem.sim.node import SimNode  # noqa: E402


def configure(cfg, tmp_path, name, **sim):
    cfg = json.loads(json.dumps(cfg))
    run = tmp_path / name
    cfg["run"]["dir"] = str(run)
    cfg["sim"].update({"serial_link": str(run / "serial"), "mavlink_udp": "127.0.0.1:0", "gui": "off", **sim})
    cfg["camera"].update({"width": 80, "height": 60})
    return cfg, run


def test_realtime_and_fast_give_the_same_flight(bus_config, tmp_path):
    logs = {}
    for name, realtime, speed in (("fast", False, 1.0), ("paced", True, 4.0)):
        cfg, run = configure(bus_config, tmp_path, name, realtime=realtime, speed=speed, duration_s=2.0)
        node = SimNode(cfg)
        t0 = time.monotonic()
        assert node.run() == 0
        wall = time.monotonic() - t0
        logs[name] = (run / rep.LOG_NAME).read_text()
        report = json.loads((run / rep.REPORT_NAME).read_text())
        assert report["duration_s"] == pytest.approx(2.0, abs=0.02)
        assert (run / rep.TOF_PLOT).exists() and (run / rep.PATH_PLOT).exists()
        assert not (run / "serial").exists()  # the symlink goes with the process
        if realtime:
            assert wall > 2.0 / speed * 0.9  # it was paced, not run flat out
    assert logs["fast"] == logs["paced"]


def test_publishes_camera_and_reports_state(bus_config, tmp_path):
    cfg, run = configure(bus_config, tmp_path, "pub", realtime=True, speed=1.0, duration_s=0.0)
    node = SimNode(cfg)
    sub = Subscriber("sim_camera", cfg)
    import threading

    th = threading.Thread(target=node.run, daemon=True)
    th.start()
    got = None
    deadline = time.monotonic() + 15
    while got is None and time.monotonic() < deadline:
        got = sub.recv(timeout_ms=200)
    time.sleep(0.6)
    state = dict(node.info.get("state", {}))
    node.stop()
    th.join(15)
    sub.close()
    assert got is not None and got.width == 80
    assert state["phase"] == "ground" and state["room"] == 1
    assert node.info["sim"]["serial_link"] == str(Path(cfg["sim"]["serial_link"]))
    assert node.report is not None and (run / rep.REPORT_NAME).exists()


def test_uses_a_simulator_that_already_runs(bus_config, tmp_path):
    """`dronesem sim` in one terminal, `dronesem up` in another: the second sim process stays idle."""
    from dronesem.sim.node import Simulation

    cfg, run = configure(bus_config, tmp_path, "ext", realtime=True, duration_s=0.0)
    first = Simulation(cfg, camera=False)
    # the running one's port, as this config names it (its port + bus.port_offset)
    cfg["sim"]["mavlink_udp"] = f"127.0.0.1:{first.udp.port - cfg['bus']['port_offset']}"
    target = str(Path(cfg["sim"]["serial_link"]).resolve())
    try:
        node = SimNode(cfg)
        node.setup()
        assert node.external and node.info["sim"]["external"]
        node.step()
        node.teardown()
        assert str(Path(cfg["sim"]["serial_link"]).resolve()) == target  # the running one's link is kept
        assert not (run / rep.REPORT_NAME).exists()
    finally:
        first.close()
    # with nothing running, a busy port is still an error
    busy = Simulation(cfg, camera=False, receiver=False)
    try:
        with pytest.raises(OSError, match="another simulator"):
            SimNode(cfg).setup()
    finally:
        busy.close()


def test_window_only_with_a_display(bus_config, monkeypatch):
    from dronesem.sim.node import want_gui

    cfg = json.loads(json.dumps(bus_config))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert not want_gui(cfg)  # auto, headless
    monkeypatch.setenv("DISPLAY", ":0")
    assert want_gui(cfg)
    cfg["gui"]["enabled"] = "off"  # --headless
    assert not want_gui(cfg)
    cfg["sim"]["gui"] = "on"
    assert want_gui(cfg)
    cfg["sim"]["gui"] = "off"
    assert not want_gui(cfg)


def test_a_display_without_x_falls_back_to_headless(bus_config, tmp_path, monkeypatch):
    from dronesem.sim.node import Simulation

    monkeypatch.setenv("DISPLAY", ":97")  # nothing listens there
    cfg, _ = configure(bus_config, tmp_path, "nox")
    s = Simulation(cfg, gui=True, camera=False, receiver=False, udp=False)
    try:
        assert not s.gui and "window" in s.gui_error
        s.run_for(0.1)
    finally:
        s.close()


def test_supervised_flight_ends_but_the_process_stays(bus_config, tmp_path):
    import threading

    cfg, run = configure(bus_config, tmp_path, "sup", realtime=False, duration_s=1.0)
    node = SimNode(cfg, exit_at_end=False)
    th = threading.Thread(target=node.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 30
    while not node.finished and time.monotonic() < deadline:
        time.sleep(0.05)
    assert node.finished and (run / rep.REPORT_NAME).exists()
    t_end = node.sim.t
    time.sleep(0.3)
    assert th.is_alive() and node.sim.t == t_end  # frozen, not restarted by exiting
    first = (run / rep.REPORT_NAME).read_text()
    node.stop()
    th.join(15)
    assert (run / rep.REPORT_NAME).read_text() == first
