"""The gui process for real: its own OS process (offscreen), heartbeats on the
bus while it shows what it receives, and a clean exit on SIGINT."""

import os
import signal
import subprocess
import sys
import time

import yaml

from dronesem.bus import Broker, Publisher, Subscriber
from dronesem.cli import build_parser
from dronesem.messages import Frame
from dronesem.gui import sample


def test_cli_has_gui_command():
    args = build_parser().parse_args(["gui", "--set", "gui.stale_s=2.0"])
    assert args.overrides == ["gui.stale_s=2.0"] and callable(args.func)


def test_gui_process_heartbeats_and_stops_on_sigint(bus_config, tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(bus_config))
    broker = Broker(bus_config)
    health = Subscriber("health", bus_config)
    frames = Publisher("frames", bus_config)
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    proc = subprocess.Popen([sys.executable, "-m", "dronesem.runner", "gui", str(path)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    jpeg = sample.frame_jpeg()
    try:
        beats = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None:
            frames.send(Frame(frame_id=1, width=320, height=240, jpeg=jpeg))
            h = health.recv(timeout_ms=100)
            if h is not None and h.process == "gui":
                beats.append(h)
                if h.info.get("batches", 0) > 0 and len(beats) >= 2:
                    break
        assert proc.poll() is None, proc.stdout.read()
        assert beats and beats[-1].pid == proc.pid and beats[-1].info["batches"] > 0
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        frames.close()
        health.close()
        broker.close()


def test_gui_screenshot_of_live_data(bus_config, tmp_path):
    """`dronesem gui --screenshot` saves the window after collecting live data, then exits."""
    broker = Broker(bus_config)
    frames = Publisher("frames", bus_config)
    out = tmp_path / "live.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    offset = bus_config["bus"]["port_offset"]
    proc = subprocess.Popen([sys.executable, "-m", "dronesem.cli", "gui", "--set", f"bus.port_offset={offset}",
                             "--screenshot", str(out), "--after", "2"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    jpeg = sample.frame_jpeg()
    try:
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline:
            frames.send(Frame(frame_id=77, width=320, height=240, jpeg=jpeg))
            time.sleep(0.05)
        output = proc.stdout.read()
        assert proc.wait(5) == 0, output
        assert "screenshot saved" in output
        import cv2

        img = cv2.imread(str(out))
        assert img is not None and img.shape[1] == bus_config["gui"]["width"]
        camera = img[60:450, 20:580]  # the camera panel: the frame, not "waiting for frames"
        assert camera.std() > 25, camera.std()
    finally:
        if proc.poll() is None:
            proc.kill()
        frames.close()
        broker.close()
