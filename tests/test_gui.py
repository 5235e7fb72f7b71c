"""The ground-station window, offscreen (pytest-qt): panels fed by the
worker's signal and by real sockets, stale streams, the API buttons, and a
screenshot of the full window."""

import threading
import time

import cv2
import numpy as np
import pytest
from PyQt6.QtCore import Qt
from PyQt6.QtGui import QImage

from dronesem.api.app import ControlSender, create_app
from dronesem.api.state import BusState
from dronesem.bus import Broker, Publisher
from dronesem.gui import sample
from dronesem.gui.api_client import ApiClient, api_url
from dronesem.gui.app import display_problem
from dronesem.gui.window import MainWindow, mavlink_line, truncate
from dronesem.gui.worker import BusWorker, colourise_depth, prepare_batch
from dronesem.messages import (
    Command, Depth, Frame, Health, MavlinkBytes, ProcessState, Scene, Sensors, Tof,
)
from dronesem.processes import by_name

TOKEN = "gui-test-token"


@pytest.fixture
def window(qtbot, bus_config):
    win = MainWindow(bus_config)
    qtbot.addWidget(win)
    win.show()
    return win


def colourfulness(img: QImage) -> float:
    """Mean channel spread of a grabbed widget: ~0 when greyed."""
    img = img.convertToFormat(QImage.Format.Format_RGB888)
    w, h = img.width(), img.height()
    ptr = img.constBits()
    ptr.setsize(img.sizeInBytes())
    arr = np.frombuffer(ptr, np.uint8).reshape(h, img.bytesPerLine())[:, : w * 3].reshape(h, w, 3)
    return float((arr.max(axis=2).astype(int) - arr.min(axis=2)).mean())


# --- pure helpers ------------------------------------------------------------------------------
def test_truncate_to_fifty():
    assert truncate("short") == "short"
    t = truncate(sample.DESCRIPTION)
    assert len(t) == 50 and t.endswith("\u2026") and sample.DESCRIPTION.startswith(t[:-1])


def test_mavlink_line_names_source_and_message():
    line = mavlink_line(Command(vx=0.3, vy=-0.1, vz=0, yaw=0.2, source="reflex", reason="left 20 mm",
                                stamp=1.0))
    assert "reflex" in line and "SET_POSITION_TARGET_LOCAL_NED" in line and "vy-0.10" in line
    assert "MAV_CMD_NAV_LAND" in mavlink_line(Command(vx=0, vy=0, vz=0, yaw=0, source="land"))
    llm = mavlink_line(Command(vx=0.5, vy=0, vz=0, yaw=0, source="llm", llm_ms=312.4, llm_tokens=36))
    assert "(llm 312 ms, 36 tok)" in llm  # the prompt tokens the model computed for it


def test_depth_colours_near_yellow_far_blue():
    rel = np.array([[0.0, 1.0]], np.float32)
    rgb, caption = colourise_depth(Depth(frame_id=1, width=2, height=1, dtype="float32", scale=1.0,
                                         kind="relative", data=rel.tobytes()))
    far, near = rgb[0, 0].astype(int), rgb[0, 1].astype(int)
    assert near[0] > 200 and near[1] > 200 and near[2] < 100  # yellow
    assert far[2] > far[1] and far[0] < 100  # dark blue/purple
    met = np.array([[500, 4000]], np.uint16)  # mm with scale 0.001
    rgb, caption = colourise_depth(Depth(frame_id=1, width=2, height=1, dtype="uint16", scale=0.001,
                                         kind="metric", conversion="tof-fit", data=met.tobytes()))
    assert rgb[0, 0, 1] > rgb[0, 1, 1] and "0.50-4.00 m (tof-fit)" in caption
    assert colourise_depth(Depth(frame_id=1, width=5, height=5, dtype="float32", scale=1.0,
                                 kind="relative", data=b"\0" * 7)) is None


def test_plot_decimation_keeps_spikes():
    from dronesem.gui.widgets import decimate

    ts = np.arange(3000) / 100.0
    vs = np.full(3000, 500.0)
    vs[1234] = 5.0  # one sample at the shield limit
    t, v = decimate(ts, vs, 0.0, 30.0, 300)
    assert len(t) <= 600 and v.min() == 5.0 and v.max() == 500.0
    assert (np.diff(t) >= 0).all()
    t, v = decimate([0.0, 1.0], [1.0, 2.0], 0.0, 30.0, 300)
    assert t.tolist() == [0.0, 1.0] and v.tolist() == [1.0, 2.0]


def test_gui_process_enabled_by_display(monkeypatch, bus_config):
    spec = by_name("gui")
    assert spec.critical is False
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    cfg = dict(bus_config, gui=dict(bus_config["gui"], enabled="auto"))
    assert not spec.enabled(cfg)
    monkeypatch.setenv("DISPLAY", ":0")
    assert spec.enabled(cfg)
    assert not spec.enabled(dict(cfg, gui=dict(cfg["gui"], enabled="off")))
    monkeypatch.delenv("DISPLAY")
    assert spec.enabled(dict(cfg, gui=dict(cfg["gui"], enabled="on")))
    assert by_name("api").enabled(bus_config)


def test_no_display_is_a_one_line_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("QT_QPA_PLATFORM", raising=False)
    why = display_problem()
    assert why and "QT_QPA_PLATFORM=offscreen" in why and "\n" not in why


def test_api_url_from_config(bus_config):
    off = bus_config["bus"]["port_offset"]  # the API's port follows it, as the bus does
    assert api_url(bus_config) == f"http://127.0.0.1:{5000 + off}"
    cfg = dict(bus_config, api=dict(bus_config["api"], host="0.0.0.0", port=5123))
    assert api_url(cfg) == f"http://127.0.0.1:{5123 + off}"


def test_mavlink_tx_is_decoded_by_pymavlink(window):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    sp = enc.set_position_target_local_ned_encode(
        0, 1, 1, mav.MAV_FRAME_BODY_OFFSET_NED, 0b0000010111000111, 0, 0, 0, 0.3, -0.1, 0.0,
        0, 0, 0, 0, 0.2).pack(enc)
    hb = enc.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(enc)
    window.on_batch(prepare_batch({"mavlink_tx": [MavlinkBytes(data=sp + hb, stamp=1.0),
                                                  MavlinkBytes(data=b"not mavlink")]}))
    text = window.mav_log.toPlainText()
    assert "SET_POSITION_TARGET_LOCAL_NED" in text and "vx=0.3" in text and "vy=-0.1" in text
    assert "HEARTBEAT" not in text and "1 heartbeats" in window.log_tabs.tabText(1)


# --- panels from the worker's signal -----------------------------------------------------------
def test_every_panel_updates_from_a_batch(window):
    window.on_batch(sample.batch())
    window.refresh()
    assert window.camera.has_data and window.camera.frame_id == 1200
    assert len(window.camera.detections.objects) == 3
    assert window.depth.has_data and "relative" in window.depth.caption
    assert [o.class_name for o in window.bev.objects] == ["table", "chair", "bed"]
    assert window.bev.fov_deg == pytest.approx(60.0, abs=0.1)  # from the frame's intrinsics
    shown = window.vlm.text().split(": ", 1)[1]
    assert len(shown) == 50 and window.vlm.toolTip() == sample.DESCRIPTION
    assert window.tof.breached() == ["left"]
    assert "BREACH: left" in window.imu.text() and "+9." in window.imu.text()
    assert window.tof_plot.latest("left") < 30
    assert '"output"' in window.llm_text.toPlainText()
    log = window.log.toPlainText().splitlines()
    assert len(log) == 40 and {"llm", "reflex", "fallback", "hover"} <= {l.split()[1] for l in log}
    stages = [window.latency.item(i, 0).text() for i in range(window.latency.rowCount())]
    assert "end to end" in stages and "llm: inference" in stages
    assert window.latency_plot.latest("e2e") is not None
    rows = window.proc_rows
    assert set(rows) == {"camera", "depth", "detector", "vlm", "sensors", "orchestrator", "sim", "api"}
    assert window.procs.item(rows["depth"], 0).text() == "depth (stand-in)"
    assert "simulator depth buffer" in window.procs.item(rows["depth"], 0).toolTip()
    assert window.procs.item(rows["detector"], 0).text() == "detector"
    assert window.procs.item(rows["sim"], 1).text() == "DOWN"
    assert window.procs.item(rows["camera"], 1).text() == "alive"
    window.on_batch({"health": [Health(process="supervisor", pid=1, processes=[
        ProcessState(name="sim", pid=None, alive=False, enabled=False)])]})
    assert window.procs.item(window.proc_rows["sim"], 1).text() == "off"
    assert set(window.restart_buttons) == set(rows)
    assert all(v is None for v in window.stale.values())
    assert "SET_POSITION_TARGET_LOCAL_NED" in window.mav_log.toPlainText()


def test_no_supervisor_is_said(window, bus_config):
    window.started -= 5
    window.refresh()
    title = window.g_procs.title()
    assert "no supervisor heartbeat" in title
    assert str(5570 + bus_config["bus"]["port_offset"]) in title


def test_stale_limits_follow_the_rates(qtbot, bus_config):
    cfg = dict(bus_config, vlm=dict(bus_config["vlm"], rate_hz=0.25),
               orchestrator=dict(bus_config["orchestrator"], decision_hz=0.0))
    win = MainWindow(cfg)
    qtbot.addWidget(win)
    assert win.streams["frames"][2] == cfg["gui"]["stale_s"]  # 30 Hz: the floor applies
    assert win.streams["scene"][2] == 12.0  # three periods of 0.25 Hz
    assert win.streams["commands"][2] == 5.0  # no rate: a fixed limit, no division by zero


def test_a_stopped_stream_is_shown_stale(window, qtbot):
    window.on_batch(sample.batch())
    window.refresh()
    before = colourfulness(window.camera.grab().toImage())
    # Frames stopped 3.2 s ago; sensors keep coming.
    window.last_seen["frames"] = time.monotonic() - 3.2
    window.refresh()
    assert window.stale["frames"] == pytest.approx(3.2, abs=0.15)
    assert window.stale["sensors"] is None
    assert "stale 3." in window.g_camera.title()
    assert window.camera.stale_text.startswith("stale 3.")
    after = colourfulness(window.camera.grab().toImage())
    assert after < before * 0.5, (before, after)  # greyed
    window.last_seen["scene"] = time.monotonic() - 10
    window.refresh()
    assert not window.vlm.isEnabled() and window.stale["scene"] > 9
    # The window keeps working: new frames make it fresh again.
    window.on_batch(prepare_batch({"frames": [Frame(frame_id=5, width=320, height=240,
                                                    jpeg=sample.frame_jpeg())]}))
    window.refresh()
    assert window.stale["frames"] is None and window.g_camera.title() == "Camera"


def test_worker_reads_real_sockets_and_marks_stale(qtbot, bus_config):
    broker = Broker(bus_config)
    pubs = {t: Publisher(t, bus_config) for t in ("frames", "sensors", "commands", "scene", "health")}
    win = MainWindow(bus_config)
    qtbot.addWidget(win)
    worker = BusWorker(bus_config)
    worker.batch.connect(win.on_batch)
    worker.start()
    jpeg = sample.frame_jpeg()
    try:
        def publish(frames=True):
            now = time.time()
            if frames:
                pubs["frames"].send(Frame(frame_id=9, width=320, height=240, jpeg=jpeg, src_stamp=now))
            pubs["sensors"].send(Sensors(tof_mm=Tof(front=1000, back=900, right=800, left=260,
                                                    up=400, down=500),
                                         accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0], src_stamp=now))
            pubs["commands"].send(Command(vx=0.1, vy=0, vz=0, yaw=0, source="llm", raw='{"output":{}}',
                                          e2e_ms=300.0, llm_ms=200.0))
            pubs["scene"].send(Scene(description="x" * 80))
            pubs["health"].send(Health(process="supervisor", pid=1, processes=[
                ProcessState(name="camera", pid=2, alive=True)]))

        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (
            win.camera.has_data and win.tof.has_data and win.log.toPlainText() and win.proc_rows
        ):
            publish()
            qtbot.wait(50)
        assert win.camera.frame_id == 9 and win.tof.breached() == ["left"]
        assert "llm" in win.log.toPlainText() and "camera" in win.proc_rows
        assert win.vlm.toolTip() == "x" * 80
        # Frames stop; the rest goes on: only the camera turns stale, the UI keeps running.
        t_stop = time.monotonic()
        while time.monotonic() - t_stop < 1.6:
            publish(frames=False)
            qtbot.wait(50)
        win.refresh()
        assert win.stale["frames"] is not None and win.stale["frames"] > 1.0
        assert win.stale["sensors"] is None and win.stale["commands"] is None
        assert "stale" in win.g_camera.title()
    finally:
        worker.stop()
        worker.wait(3000)
        for p in pubs.values():
            p.close()
        broker.close()
    assert not worker.isRunning()


# --- buttons call the API ------------------------------------------------------------------------
class RecordingPublisher:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)

    def close(self):
        pass


@pytest.fixture
def api_server(bus_config):
    from werkzeug.serving import make_server

    state = BusState(bus_config)
    state.ingest("health", Health(process="supervisor", pid=1, processes=[
        ProcessState(name="camera", pid=2, alive=True), ProcessState(name="vlm", pid=3, alive=True)]))
    control = ControlSender({}, publisher=RecordingPublisher())
    server = make_server("127.0.0.1", 0, create_app(state, bus_config, control, token=TOKEN),
                         threaded=True)
    th = threading.Thread(target=server.serve_forever, daemon=True)
    th.start()
    yield f"http://127.0.0.1:{server.server_port}", control._pub.sent
    server.shutdown()
    server.server_close()


def test_restart_hover_land_buttons_call_the_api(qtbot, bus_config, api_server):
    url, sent = api_server
    client = ApiClient(url, TOKEN)
    win = MainWindow(bus_config, client)
    qtbot.addWidget(win)
    win.show()
    win.on_batch(sample.batch())
    qtbot.mouseClick(win.restart_buttons["vlm"], Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(sent) == 1 and "accepted" in win.api_status.text(), timeout=5000)
    assert (sent[0].action, sent[0].target, sent[0].origin) == ("restart", "vlm", "api")
    qtbot.mouseClick(win.hover_btn, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(sent) == 2, timeout=5000)
    qtbot.mouseClick(win.land_btn, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(sent) == 3, timeout=5000)
    qtbot.mouseClick(win.resume_btn, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(sent) == 4, timeout=5000)
    assert [m.action for m in sent[1:]] == ["hover", "land", "resume"]
    client.close()


def test_wrong_token_and_unreachable_api_are_reported(qtbot, bus_config, api_server):
    url, sent = api_server
    client = ApiClient(url, "wrong")
    win = MainWindow(bus_config, client)
    qtbot.addWidget(win)
    win.on_batch(sample.batch())
    qtbot.mouseClick(win.restart_buttons["camera"], Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "HTTP 401" in win.api_status.text(), timeout=5000)
    assert "wrong token" in win.api_status.text() and sent == []
    client.close()
    dead = ApiClient("http://127.0.0.1:9", TOKEN, timeout_s=1.0)
    win2 = MainWindow(bus_config, dead)
    qtbot.addWidget(win2)
    win2._post("/api/hover")
    qtbot.waitUntil(lambda: "not reachable" in win2.api_status.text(), timeout=5000)
    dead.close()


# --- the screenshot ------------------------------------------------------------------------------
def test_screenshot_of_the_full_window(tmp_path, qtbot, bus_config):
    out = sample.render(str(tmp_path / "gui.png"), bus_config)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[:2] == (bus_config["gui"]["height"], bus_config["gui"]["width"])
    assert img.std() > 20  # not a blank window
