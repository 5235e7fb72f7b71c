"""The camera sources and the camera process over real sockets."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from dronesem.bus import Broker, Publisher, Subscriber
from dronesem.config import load_config
from dronesem.messages import SimFrame
from dronesem.perception.camera_node import CameraNode
from dronesem.perception.sources import (
    Captured,
    DeviceSource,
    FolderSource,
    SimSource,
    SourceError,
    VideoSource,
    fit_size,
    make_source,
)

FRAMES = Path(__file__).parent / "data" / "frames"


def _with(config: dict, *sets: str) -> dict:
    """The test's config (its port offset kept) with more settings."""
    bus = config["bus"]["port_offset"]
    run = config["run"]["dir"]
    return load_config(overrides=[f"bus.port_offset={bus}", f"run.dir={run}", *sets])


def _start(node, duration_s=10.0):
    th = threading.Thread(target=node.run, kwargs={"duration_s": duration_s}, daemon=True)
    th.start()
    return th


def test_recorded_frames_are_committed():
    files = sorted(FRAMES.glob("*.jpg"))
    assert len(files) == 10
    assert sum(f.stat().st_size for f in files) < 300_000
    img = cv2.imread(str(files[0]))
    assert img.shape == (240, 320, 3)


def test_folder_source_loops_in_name_order():
    src = FolderSource(FRAMES)
    src.open()
    first = [src.read().image for _ in range(10)]
    again = src.read().image
    assert src.loops == 1
    assert np.array_equal(again, first[0])
    assert not np.array_equal(first[0], first[5])  # the boxes move between frames


def test_folder_source_skips_unreadable_files(tmp_path):
    shutil.copy(FRAMES / "frame_000.jpg", tmp_path / "a.jpg")
    (tmp_path / "b.jpg").write_bytes(b"not a jpeg")
    src = FolderSource(tmp_path)
    src.open()
    for _ in range(3):
        assert src.read().image.shape == (240, 320, 3)
    assert src.skipped >= 1


def test_folder_source_errors_name_the_path(tmp_path):
    with pytest.raises(SourceError, match=str(tmp_path / "nope")):
        FolderSource(tmp_path / "nope").open()
    with pytest.raises(SourceError, match="holds no images"):
        FolderSource(tmp_path).open()
    (tmp_path / "x.png").write_bytes(b"garbage")
    src = FolderSource(tmp_path)
    src.open()
    with pytest.raises(SourceError, match="no file can be read"):
        src.read()


def test_video_source_loops(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    assert w.isOpened(), "OpenCV writes MJPG AVI without external codecs"
    for f in sorted(FRAMES.glob("*.jpg"))[:3]:
        w.write(cv2.imread(str(f)))
    w.release()
    src = VideoSource(path)
    src.open()
    shapes = [src.read().image.shape for _ in range(7)]  # past the end: rewinds
    assert shapes == [(240, 320, 3)] * 7
    src.close()
    with pytest.raises(SourceError, match="not found"):
        VideoSource(tmp_path / "missing.mp4").open()


def test_device_source_that_is_not_there():
    with pytest.raises(SourceError, match="camera device 97"):
        DeviceSource(97).open()


def test_make_source_needs_a_path():
    with pytest.raises(SourceError, match="camera.path is empty"):
        make_source(load_config(overrides=["camera.source=folder"]))
    with pytest.raises(SourceError, match="unknown"):
        make_source({"camera": {"source": "webcam"}})


def test_fit_size_scales_intrinsics():
    cap = Captured(np.zeros((480, 640, 3), np.uint8), 1.0, 7, [500.0, 510.0, 320.0, 240.0])
    out = fit_size(cap, 320, 240)
    assert out.image.shape == (240, 320, 3)
    assert out.intrinsics == [250.0, 255.0, 160.0, 120.0]
    assert out.frame_id == 7 and out.stamp == 1.0
    assert fit_size(cap, 0, 0) is cap


def test_camera_process_publishes_jpeg_frames_from_the_folder(bus_config):
    cfg = _with(bus_config, "camera.source=folder", f"camera.path={FRAMES}", "camera.fps=30.0")
    sub = Subscriber("frames", cfg)
    node = CameraNode(cfg)
    th = _start(node, 5.0)
    got = []
    deadline = time.monotonic() + 8
    while len(got) < 14 and time.monotonic() < deadline:
        m = sub.recv(500)
        if m is not None:
            got.append(m)
    node.stop()
    th.join(5)
    sub.close()
    assert len(got) >= 14
    ids = [m.frame_id for m in got]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    m = got[0]
    assert (m.width, m.height, m.encoding, m.source) == (320, 240, "jpeg", "folder")
    assert m.intrinsics is None
    assert abs(m.src_stamp - time.time()) < 30 and m.stamp >= m.src_stamp
    img = cv2.imdecode(np.frombuffer(m.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (240, 320, 3)
    # The folder has 10 frames: frame 10 is frame 0 again (JPEG q80 twice: close, not equal).
    by_id = {g.frame_id: g for g in got}
    a, b = (
        cv2.imdecode(np.frombuffer(by_id[i].jpeg, np.uint8), cv2.IMREAD_COLOR).astype(int)
        for i in (ids[0], ids[0] + 10)
    )
    assert np.abs(a - b).mean() < 3


def test_camera_resizes_to_the_configured_size(bus_config):
    cfg = _with(
        bus_config,
        "camera.source=folder",
        f"camera.path={FRAMES}",
        "camera.width=160",
        "camera.height=120",
        "camera.jpeg_quality=50",
    )
    sub = Subscriber("frames", cfg)
    node = CameraNode(cfg)
    th = _start(node, 3.0)
    m = sub.recv(4000)
    node.stop()
    th.join(5)
    sub.close()
    assert m is not None and (m.width, m.height) == (160, 120)
    assert cv2.imdecode(np.frombuffer(m.jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (120, 160, 3)


def test_failing_source_is_retried_and_reported_on_health(bus_config, tmp_path):
    folder = tmp_path / "later"
    cfg = _with(bus_config, "camera.source=folder", f"camera.path={folder}", "camera.retry_s=0.1")
    broker = Broker(cfg)
    health = Subscriber("health", cfg)
    frames = Subscriber("frames", cfg)
    node = CameraNode(cfg)
    th = _start(node, 15.0)
    try:
        bad = None
        deadline = time.monotonic() + 6
        while time.monotonic() < deadline:
            h = health.recv(500)
            if h is not None and h.process == "camera" and h.errors.get("source", 0) >= 3:
                bad = h
                break
        assert bad is not None, "the failing source is reported on health, with retries counted"
        assert bad.alive and bad.info["source"]["ok"] is False
        assert str(folder) in bad.info["source"]["error"]
        assert th.is_alive(), "a failing source is no crash"
        # Plug the "camera" in: the next retry opens it and frames flow.
        shutil.copytree(FRAMES, folder)
        m = frames.recv(5000)
        assert m is not None and m.width == 320
        good = None
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            h = health.recv(500)
            if h is not None and h.process == "camera" and h.info["source"]["ok"]:
                good = h
                break
        assert good is not None and good.info["source"]["error"] == ""
    finally:
        node.stop()
        th.join(5)
        for s in (health, frames):
            s.close()
        broker.close()


def test_sim_source_keeps_frame_id_and_intrinsics(bus_config):
    cfg = _with(bus_config, "camera.source=sim", "camera.width=320", "camera.height=240")
    pub = Publisher("sim_camera", cfg)
    sub = Subscriber("frames", cfg)
    node = CameraNode(cfg)
    th = _start(node, 6.0)
    try:
        rgb = np.zeros((480, 640, 3), np.uint8)
        rgb[:, :320] = (255, 0, 0)  # left half red in RGB
        got = None
        for k in range(60):
            pub.send(
                SimFrame(
                    frame_id=1000 + k,
                    width=640,
                    height=480,
                    intrinsics=[400.0, 400.0, 320.0, 240.0],
                    rgb=rgb.tobytes(),
                    src_stamp=123.5 + k,
                )
            )
            got = sub.recv(100)
            if got is not None:
                break
        assert got is not None
        assert 1000 <= got.frame_id < 1060 and got.source == "sim"
        assert got.src_stamp == 123.5 + (got.frame_id - 1000)
        assert (got.width, got.height) == (320, 240)
        assert got.intrinsics == [200.0, 200.0, 160.0, 120.0]
        img = cv2.imdecode(np.frombuffer(got.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert img[120, 40, 2] > 200 and img[120, 40, 0] < 50  # red stays red (BGR)
        assert img[120, 280].max() < 50
    finally:
        node.stop()
        th.join(5)
        pub.close()
        sub.close()


def test_sim_source_reports_a_stopped_simulator(bus_config):
    cfg = _with(bus_config)
    pub = Publisher("sim_camera", cfg)
    src = SimSource(cfg, stale_s=0.3)
    src.open()
    rgb = np.zeros((4, 4, 3), np.uint8).tobytes()
    got = None
    for _ in range(50):
        pub.send(SimFrame(frame_id=1, width=4, height=4, intrinsics=[1, 1, 2, 2], rgb=rgb))
        got = src.read(timeout_ms=50)
        if got is not None:
            break
    assert got is not None and got.frame_id == 1
    time.sleep(0.4)
    with pytest.raises(SourceError, match="no frame from the simulator"):
        src.read()
    pub.send(SimFrame(frame_id=2, width=4, height=5, intrinsics=[1, 1, 2, 2], rgb=rgb))
    with pytest.raises(SourceError, match="expected 60"):
        src.read(timeout_ms=1000)
    src.close()
    pub.close()


def test_dronesem_run_camera_as_its_own_process(bus_config):
    """The process as `dronesem run camera` starts it: its own OS process, SIGINT stops it."""
    import os
    import signal
    import subprocess
    import sys

    sets = [
        f"bus.port_offset={bus_config['bus']['port_offset']}",
        f"run.dir={bus_config['run']['dir']}",
        "camera.source=folder",
        f"camera.path={FRAMES}",
    ]
    sub = Subscriber("frames", bus_config)
    cmd = [sys.executable, "-m", "dronesem.cli", "run", "camera"]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ)
    )
    try:
        m = sub.recv(15000)
        assert m is not None, "frames from the camera process"
        assert m.width == 320 and m.source == "folder"
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
        sub.close()
    assert proc.returncode == 0, out.decode(errors="replace")[-2000:]
