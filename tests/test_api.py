"""The status API through Flask's test client, over a BusState fed with real
messages, and a Control publisher on a real broker socket."""

import time

import cv2
import numpy as np
import pytest

from dronesem.api.app import (
    ApiConfigError, ControlSender, check_bind, create_app, parse_nvidia_smi,
)
from dronesem.api.state import BusState, LatencyTracker, to_jsonable
from dronesem.stats import percentile
from dronesem.bus import Broker, Subscriber
from dronesem.messages import (
    Command, Depth, DetectedObject, Detections, Frame, Health, ProcessState, Sensors, Tof,
)

TOKEN = "s3cret-token"


class RecordingPublisher:
    """Stands in for the control socket where a test only checks what was sent."""

    def __init__(self):
        self.sent = []

    def send(self, msg):
        msg.seq = len(self.sent)
        self.sent.append(msg)

    def close(self):
        pass


@pytest.fixture
def state(bus_config):
    return BusState(bus_config)


@pytest.fixture
def control():
    return ControlSender({}, publisher=RecordingPublisher())


@pytest.fixture
def client(state, bus_config, control):
    app = create_app(state, bus_config, control, token=TOKEN)
    return app.test_client()


def _jpeg(w=320, h=240):
    img = np.full((h, w, 3), 90, np.uint8)
    cv2.rectangle(img, (40, 60), (120, 200), (0, 200, 0), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


def feed_system(state, now=None):
    now = time.time() if now is None else now
    state.ingest("frames", Frame(frame_id=7, width=320, height=240, jpeg=_jpeg(),
                                 stamp=now - 0.01, src_stamp=now - 0.03), now)
    state.ingest("depth", Depth(frame_id=7, width=4, height=2, dtype="float32", scale=1.0,
                                kind="relative", data=np.zeros(8, np.float32).tobytes(),
                                stamp=now, src_stamp=now - 0.2), now)
    obj = DetectedObject(bbox=[40, 60, 120, 200], score=0.88, class_name="chair", class_id=56,
                         track_id=3, center_m=[0.2, 0.1, 2.0], dims_m=[0.9, 0.5, 0.5])
    state.ingest("detections", Detections(frame_id=7, objects=[obj], stamp=now,
                                          src_stamp=now - 0.05), now)
    state.ingest("sensors", Sensors(tof_mm=Tof(front=1200, back=800, left=600, right=None,
                                               up=400, down=900),
                                    accel_mps2=[0.0, 0.1, 9.8], gyro_rps=[0, 0, 0.01],
                                    stamp=now, src_stamp=now - 0.004), now)
    for i, ms in enumerate([100.0, 200.0, 300.0, 400.0, 1000.0]):
        state.ingest("commands", Command(vx=0.2, vy=0, vz=0, yaw=0.1, source="llm",
                                         e2e_ms=ms, llm_ms=ms - 50, stamp=now,
                                         src_stamp=now - ms / 1000), now)
    state.ingest("health", Health(process="camera", pid=4321, rate_hz={"frames": 29.8},
                                  info={"source": "sim"}), now)
    state.ingest("health", Health(process="detector", pid=4322, rate_hz={"detections": 9.5},
                                  info={"model": {"role": "detector", "path": "models/yolo11n.pt",
                                                  "standin": True, "why": "no weights"}}), now)
    state.ingest("health", Health(
        process="supervisor", pid=4000,
        processes=[
            ProcessState(name="camera", pid=4321, alive=True, uptime_s=12.5, critical=True),
            ProcessState(name="detector", pid=4322, alive=True, restarts=2, last_exit=1,
                         uptime_s=3.0, reason="exit 1"),
            ProcessState(name="vlm", pid=None, alive=False, restarts=5, last_exit=-9),
        ]), now)


# --- helpers -------------------------------------------------------------------------------
def test_percentile_and_tracker_window():
    assert percentile([1.0, 2.0, 3.0, 4.0], 50) == 2.5
    assert percentile([5.0], 95) == 5.0
    assert percentile([4.0, 1.0, 3.0, 2.0], 95) == pytest.approx(3.85)  # unsorted in, numpy's p95
    assert percentile([], 50) is None
    lt = LatencyTracker(max_samples=3, window_s=10.0)
    for i, v in enumerate([1000.0, 10.0, 20.0, 30.0]):  # the first falls out (maxlen 3)
        lt.add("x", v, now=100.0 + i)
    s = lt.summary(now=104.0)["x"]
    assert s["n"] == 3 and s["median_ms"] == 20.0 and s["last_ms"] == 30.0
    assert lt.summary(now=200.0) == {}  # all older than the window


def test_to_jsonable_summarises_bytes_and_nan():
    f = Frame(frame_id=1, width=2, height=2, jpeg=b"abcd", src_stamp=float("nan"))
    j = to_jsonable(f)
    assert j["jpeg"] == {"bytes": 4} and j["src_stamp"] is None and j["frame_id"] == 1


# --- read routes ---------------------------------------------------------------------------
def test_status_merges_supervisor_table_and_heartbeats(client, state):
    feed_system(state)
    r = client.get("/api/status")
    assert r.status_code == 200
    body = r.get_json()
    procs = {p["name"]: p for p in body["processes"]}
    assert set(procs) >= {"camera", "detector", "vlm", "supervisor"}
    assert procs["camera"]["pid"] == 4321 and procs["camera"]["alive"] is True
    assert procs["camera"]["rate_hz"] == {"frames": 29.8}
    assert procs["camera"]["uptime_s"] == 12.5
    assert procs["detector"]["restarts"] == 2 and procs["detector"]["last_exit"] == 1
    assert procs["vlm"]["alive"] is False and procs["vlm"]["last_exit"] == -9
    assert body["topics"]["frames"]["count"] == 1
    assert body["supervisor_age_s"] is not None


def test_status_without_supervisor_uses_heartbeat_age(client, state):
    now = time.time()
    state.ingest("health", Health(process="sensors", pid=11), now - 10)
    state.ingest("health", Health(process="camera", pid=12), now)
    procs = {p["name"]: p for p in client.get("/api/status").get_json()["processes"]}
    assert procs["sensors"]["alive"] is False and procs["sensors"]["source"] == "heartbeat"
    assert procs["camera"]["alive"] is True


def test_topic_latest_every_topic_and_errors(client, state):
    feed_system(state)
    r = client.get("/api/topics/frames/latest")
    assert r.status_code == 200
    body = r.get_json()
    assert body["type"] == "Frame" and body["message"]["frame_id"] == 7
    assert body["message"]["jpeg"]["bytes"] > 100  # summarised, not inlined
    d = client.get("/api/topics/depth/latest").get_json()
    assert d["message"]["data"] == {"bytes": 32}
    s = client.get("/api/topics/sensors/latest").get_json()["message"]
    assert s["tof_mm"]["right"] is None and s["tof_mm"]["front"] == 1200
    det = client.get("/api/topics/detections/latest").get_json()["message"]
    assert det["objects"][0]["class_name"] == "chair"
    r = client.get("/api/topics/nonsense/latest")
    assert r.status_code == 404 and "unknown topic" in r.get_json()["error"]
    assert "frames" in r.get_json()["known"]
    r = client.get("/api/topics/telemetry/latest")  # known topic, nothing received yet
    assert r.status_code == 404 and "no message" in r.get_json()["error"]


def test_frame_jpeg(client, state):
    r = client.get("/api/frame.jpg")
    assert r.status_code == 404 and r.is_json
    feed_system(state)
    r = client.get("/api/frame.jpg")
    assert r.status_code == 200 and r.mimetype == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(r.data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (240, 320, 3)
    assert r.headers["X-Frame-Id"] == "7"


def test_latency_median_and_p95(client, state):
    feed_system(state)
    stages = client.get("/api/latency").get_json()["stages"]
    assert stages["commands.e2e"]["median_ms"] == 300.0
    assert stages["commands.e2e"]["p95_ms"] == pytest.approx(880.0)
    assert stages["commands.llm"]["median_ms"] == 250.0
    assert stages["commands.e2e.llm"]["n"] == 5  # per source as well
    now = time.time()
    state.ingest("commands", Command(vx=0, vy=0, vz=0, yaw=0, source="reflex", e2e_ms=2.0, stamp=now,
                                     src_stamp=now - 0.002), now)
    stages = client.get("/api/latency").get_json()["stages"]
    assert stages["commands.e2e.reflex"]["median_ms"] == 2.0 and stages["commands.e2e.llm"]["median_ms"] == 300.0
    assert stages["commands.e2e"]["n"] == 6
    assert stages["frames"]["median_ms"] == pytest.approx(20.0, abs=0.01)
    assert stages["depth"]["median_ms"] == pytest.approx(200.0, abs=0.01)
    assert stages["sensors"]["n"] == 1


def test_system_reports_this_process(client, state):
    import os

    feed_system(state)
    body = client.get("/api/system").get_json()
    assert body["cpu_count"] >= 1 and 0 < body["memory"]["total_mb"]
    assert isinstance(body["gpu"], list)
    procs = {p["name"]: p for p in body["processes"]}
    assert procs["api"]["pid"] == os.getpid() and procs["api"]["rss_mb"] > 0
    assert procs["camera"]["pid"] == 4321  # from health; likely no such process here
    assert "rss_mb" in procs["camera"] or "error" in procs["camera"]


def test_system_lists_only_running_processes(state):
    now = time.time()
    state.ingest("health", Health(process="gone", pid=999999), now - 30)
    state.ingest("health", Health(process="here", pid=1234), now)
    state.ingest("health", Health(process="supervisor", pid=1, processes=[
        ProcessState(name="dead", pid=None, alive=False), ProcessState(name="here", pid=1234, alive=True)]), now)
    assert state.pids(now) == {"here": 1234, "supervisor": 1}


def test_system_gpu_per_process(state, bus_config, control, monkeypatch):
    import os

    import dronesem.api.app as app_mod

    me = os.getpid()
    monkeypatch.setattr(app_mod, "gpu_usage", lambda probe: app_mod.parse_nvidia_smi(
        "0, NVIDIA H100, 50, 2048, 81559, GPU-1\n", f"GPU-1, {me}, 1500\n"))
    body = create_app(state, bus_config, control, token=TOKEN).test_client().get("/api/system").get_json()
    assert body["gpu"][0]["name"] == "NVIDIA H100"
    (api,) = [p for p in body["processes"] if p["name"] == "api"]
    assert api["gpu_memory_mb"] == 1500.0


def test_nvidia_smi_parsing():
    gpus = "0, NVIDIA H100 80GB HBM3, 37, 1024, 81559, GPU-abc\n"
    apps = "GPU-abc, 4242, 900\n"
    (g,) = parse_nvidia_smi(gpus, apps)
    assert g["name"] == "NVIDIA H100 80GB HBM3" and g["utilization_percent"] == 37.0
    assert g["memory_total_mb"] == 81559.0 and g["processes"] == [{"pid": 4242, "memory_used_mb": 900.0}]
    (g,) = parse_nvidia_smi("0, Tesla, [N/A], 5, 10, GPU-x\n")
    assert g["utilization_percent"] is None


def test_models_merges_registry_and_health(client, state):
    feed_system(state)
    body = client.get("/api/models").get_json()
    roles = {r["role"]: r for r in body["roles"]}
    assert "detector" in roles
    det = roles["detector"]
    assert det["reported_by"][0]["process"] == "detector" and det["running_standin"] is True
    if body["source"] == "registry":
        assert {"llm", "depth", "vlm"} <= set(roles)
        assert "present" in roles["depth"]


def test_models_survives_a_registry_failure(client, state, monkeypatch):
    import dronesem.models as registry

    feed_system(state)
    monkeypatch.setattr(registry, "statuses", lambda config: 1 / 0)
    body = client.get("/api/models").get_json()
    assert body["source"] == "health" and "ZeroDivisionError" in body["error"]
    assert {r["role"] for r in body["roles"]} == {"detector"}


# --- mutating routes -------------------------------------------------------------------------
@pytest.mark.parametrize("path", ["/api/hover", "/api/land", "/api/resume",
                                  "/api/processes/camera/restart"])
def test_token_rules(client, state, control, path):
    feed_system(state)
    for headers in ({}, {"Authorization": "Bearer nope"}, {"Authorization": f"Basic {TOKEN}"},
                    {"Authorization": "Bearer"}):
        r = client.post(path, headers=headers)
        assert r.status_code == 401, headers
        assert r.is_json and r.get_json()["error"]
        assert r.headers["WWW-Authenticate"].startswith("Bearer")
    assert control._pub.sent == []  # nothing reached the bus
    r = client.post(path, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 202 and r.get_json()["ok"] is True
    (msg,) = control._pub.sent
    assert msg.origin == "api"
    if path.endswith("restart"):
        assert (msg.action, msg.target) == ("restart", "camera")
    else:
        assert msg.action == path.rsplit("/", 1)[1]


def test_restart_unknown_process_is_404(client, state, control):
    feed_system(state)
    r = client.post("/api/processes/nosuch/restart", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 404 and "unknown process" in r.get_json()["error"]
    assert "camera" in r.get_json()["known"]
    assert control._pub.sent == []


def test_empty_token_closes_mutating_routes(state, bus_config, control):
    c = create_app(state, bus_config, control, token="").test_client()
    r = c.post("/api/hover", headers={"Authorization": "Bearer "})
    assert r.status_code == 401 and "api.token is empty" in r.get_json()["error"]


def test_every_error_is_json(client):
    r = client.get("/nowhere")
    assert r.status_code == 404 and r.is_json and r.get_json()["status"] == 404
    r = client.get("/api/hover")  # wrong method
    assert r.status_code == 405 and r.is_json and "POST" in r.headers["Allow"]
    r = client.post("/api/status")
    assert r.status_code == 405 and r.is_json


def test_internal_error_is_json(state, bus_config, control, monkeypatch):
    app = create_app(state, bus_config, control, token=TOKEN)
    monkeypatch.setattr(state, "latency_summary", lambda now=None: 1 / 0)
    r = app.test_client().get("/api/latency")
    assert r.status_code == 500 and "ZeroDivisionError" in r.get_json()["error"]


def test_bind_rules(bus_config):
    check_bind(bus_config)  # loopback, no token: fine
    cfg = {"api": dict(bus_config["api"], host="0.0.0.0", token="")}
    with pytest.raises(ApiConfigError, match="api.token"):
        check_bind(cfg)
    cfg["api"]["token"] = "x"
    check_bind(cfg)
    check_bind({"api": dict(bus_config["api"], host="::1", token="")})


def test_control_reaches_the_bus(bus_config, state):
    """A mutating route publishes a real Control message through a broker."""
    broker = Broker(bus_config)
    sub = Subscriber("control", bus_config)
    sender = ControlSender(bus_config)
    try:
        client = create_app(state, bus_config, sender, token=TOKEN).test_client()
        got = None
        deadline = time.monotonic() + 5
        while got is None and time.monotonic() < deadline:  # the first sends may beat the connect
            r = client.post("/api/land", headers={"Authorization": f"Bearer {TOKEN}"})
            assert r.status_code == 202
            got = sub.recv(timeout_ms=200)
        assert got is not None and got.action == "land" and got.origin == "api"
    finally:
        sender.close()
        sub.close()
        broker.close()


def test_system_cpu_is_measured_not_a_first_call_zero(state, bus_config, control):
    """A busy process reads busy and an idle one idle on the very first request, and
    again on a request right after it (a short gap between requests is no window)."""
    import subprocess
    import sys

    from dronesem.api.app import SystemSampler

    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    sampler = SystemSampler("off", interval_s=0.3)
    try:
        time.sleep(0.3)  # let both start
        now = time.time()
        state.ingest("health", Health(process="busy", pid=busy.pid), now)
        state.ingest("health", Health(process="idle", pid=idle.pid), now)
        client = create_app(state, bus_config, control, token=TOKEN, system=sampler).test_client()
        for _ in range(2):
            procs = {p["name"]: p for p in client.get("/api/system").get_json()["processes"]}
            # Busy however loaded the machine (seen: 7.7 % of a core at load 15 on 2 cores).
            assert procs["busy"]["cpu_percent"] > 2.0, procs["busy"]
            assert procs["idle"]["cpu_percent"] < 1.0, procs["idle"]
        time.sleep(0.7)  # the background sampler's figures, over full intervals
        body = client.get("/api/system").get_json()
        procs = {p["name"]: p for p in body["processes"]}
        assert procs["busy"]["cpu_percent"] > 2.0 and procs["idle"]["cpu_percent"] < 1.0
        assert body["cpu_percent"] is not None and body["cpu_interval_s"] == 0.3
    finally:
        sampler.close()
        for p in (busy, idle):
            p.kill()
            p.wait()
