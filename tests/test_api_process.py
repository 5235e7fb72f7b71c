"""The api process for real: its own OS process, real ZeroMQ sockets, real HTTP."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest
import yaml

from dronesem.bus import Broker, Publisher, Subscriber
from dronesem.messages import Command, Frame, Health, ProcessState

TOKEN = "process-test-token"


def _http(method, url, token=None, timeout=5):
    req = urllib.request.Request(url, method=method, data=b"" if method == "POST" else None)
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read()


@pytest.fixture
def api_process(bus_config, tmp_path):
    cfg = dict(bus_config)
    cfg["api"] = dict(cfg["api"], port=0, token=TOKEN, exclude_topics=["sim_camera"])
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    broker = Broker(cfg)
    health = Subscriber("health", cfg)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "dronesem.runner", "api", str(path)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url = None
    try:
        deadline = time.monotonic() + 30
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            h = health.recv(timeout_ms=500)
            if h is not None and h.process == "api" and h.info.get("url"):
                url = h.info["url"]
        assert url, f"api never reported its url; output: {proc.stdout.read() if proc.poll() is not None else ''}"
        yield cfg, url, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        health.close()
        broker.close()


def test_running_api_serves_the_bus(api_process):
    cfg, url, proc = api_process
    frames = Publisher("frames", cfg)
    commands = Publisher("commands", cfg)
    health = Publisher("health", cfg)
    control = Subscriber("control", cfg)
    img = np.zeros((240, 320, 3), np.uint8)
    cv2.circle(img, (160, 120), 50, (0, 0, 255), -1)
    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
    try:
        status = None
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            now = time.time()
            frames.send(Frame(frame_id=42, width=320, height=240, jpeg=jpeg, src_stamp=now - 0.02))
            commands.send(Command(vx=0.1, vy=0, vz=0, yaw=0, source="llm", e2e_ms=250.0,
                                  llm_ms=180.0, src_stamp=now - 0.25))
            health.send(Health(process="supervisor", pid=os.getpid(), processes=[
                ProcessState(name="camera", pid=os.getpid(), alive=True, uptime_s=4.0),
                ProcessState(name="api", pid=proc.pid, alive=True, uptime_s=4.0)]))
            time.sleep(0.1)
            code, _, body = _http("GET", f"{url}/api/status")
            assert code == 200
            status = json.loads(body)
            names = {p["name"] for p in status["processes"]}
            if {"camera", "api"} <= names and status["topics"]["frames"]["count"] > 0 \
                    and status["topics"]["commands"]["count"] > 0:
                break
        procs = {p["name"]: p for p in status["processes"]}
        assert procs["camera"]["alive"] and procs["api"]["pid"] == proc.pid
        assert procs["api"]["info"]["url"] == url

        code, headers, body = _http("GET", f"{url}/api/frame.jpg")
        assert code == 200 and headers["Content-Type"] == "image/jpeg"
        assert cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape == (240, 320, 3)

        code, _, body = _http("GET", f"{url}/api/topics/commands/latest")
        assert code == 200 and json.loads(body)["message"]["source"] == "llm"
        code, _, body = _http("GET", f"{url}/api/latency")
        assert json.loads(body)["stages"]["commands.e2e"]["median_ms"] == 250.0
        code, _, body = _http("GET", f"{url}/api/system")
        sysinfo = json.loads(body)
        assert code == 200
        assert {p["name"] for p in sysinfo["processes"]} >= {"api", "camera"}
        code, _, body = _http("GET", f"{url}/api/models")
        assert code == 200 and "roles" in json.loads(body)

        code, _, body = _http("POST", f"{url}/api/processes/camera/restart")
        assert code == 401 and "token" in json.loads(body)["error"]
        code, _, body = _http("POST", f"{url}/api/processes/ghost/restart", token=TOKEN)
        assert code == 404
        code, _, body = _http("POST", f"{url}/api/processes/camera/restart", token=TOKEN)
        assert code == 202
        got = control.recv(timeout_ms=3000)
        assert got is not None and (got.action, got.target, got.origin) == ("restart", "camera", "api")
        code, _, body = _http("GET", f"{url}/api/topics/bogus/latest")
        assert code == 404 and json.loads(body)["status"] == 404
    finally:
        for s in (frames, commands, health, control):
            s.close()
    proc.send_signal(signal.SIGINT)
    assert proc.wait(10) == 0


def test_api_refuses_open_bind_without_token(bus_config, tmp_path):
    cfg = dict(bus_config)
    cfg["api"] = dict(cfg["api"], host="0.0.0.0", token="", port=0)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    r = subprocess.run([sys.executable, "-c",
                        "import sys, yaml; from dronesem.api.node import main; "
                        f"sys.exit(main(yaml.safe_load(open({str(path)!r}))))"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "api.token" in lines[0] and "0.0.0.0" in lines[0]
