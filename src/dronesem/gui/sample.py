"""Realistic messages for the window (the screenshot in docs/ and the tests):
one recorded test frame with its detections and 3D boxes, a depth map of the
same scene, 30 s of ToF/IMU samples that end near a wall on the left, a run
of commands from every source, and the heartbeats of a running system.

``python -m dronesem.gui.sample OUT.png`` renders the window offscreen.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from ..messages import (
    Command, Depth, DetectedObject, Detections, Frame, Health, MavlinkBytes, ProcessState, Scene,
    Sensors, Tof,
)

FRAME = Path(__file__).resolve().parents[3] / "tests" / "data" / "frames" / "frame_000.jpg"
W, H = 320, 240
FX = FY = 277.0  # 60 degrees across 320 px, as the simulator renders
CX, CY = 160.0, 120.0

# class, bbox in frame_000.jpg (tests/data/make_frames.py), depth extent w (m), distance m, track
OBJECTS = [
    ("table", [40, 122, 138, 190], 0.7, 2.6, 4),
    ("chair", [170, 102, 223, 185], 0.45, 3.1, 7),
    ("bed", [225, 132, 318, 200], 1.4, 2.9, 2),
]

DESCRIPTION = ("A bedroom with a red table on the left, a blue chair in the middle and a green "
               "bed on the right; the doorway behind the chair leads to the next room.")


def frame_jpeg() -> bytes:
    if FRAME.is_file():
        return FRAME.read_bytes()
    img = np.full((H, W, 3), 150, np.uint8)  # the test data is missing: draw a plain room
    img[100:] = (90, 110, 130)
    for name, (x1, y1, x2, y2), *_ in OBJECTS:
        cv2.rectangle(img, (x1, y1), (x2, y2), (40, 90, 200), -1)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()


def _corners_px(center, dims, yaw) -> list[list[float]]:
    from ..perception.geometry import box_corners

    pts = box_corners(center, dims, yaw)
    return [[float(FX * x / z + CX), float(FY * y / z + CY)] for x, y, z in pts]


def detections(now: float) -> Detections:
    objs = []
    for i, (name, bbox, depth_m, dist, track) in enumerate(OBJECTS):
        u, v = (bbox[0] + bbox[2]) / 2, (bbox[1] + bbox[3]) / 2
        # The box's front face spans the 2D box; its centre lies half its depth behind.
        z = dist + depth_m / 2
        dims = [(bbox[3] - bbox[1]) * dist / FY * 0.8, depth_m, (bbox[2] - bbox[0]) * dist / FX * 0.85]
        center = [z * (u - CX) / FX, z * (v - CY) / FY, z]
        yaw = math.atan2(center[0], center[2])
        objs.append(DetectedObject(
            bbox=[float(b) for b in bbox], score=[0.88, 0.71, 0.84][i], class_id=[60, 56, 59][i],
            class_name=name, track_id=track, center_m=center, dims_m=[round(d, 3) for d in dims],
            yaw_rad=yaw, corners_px=_corners_px(center, dims, yaw), distance_m=dist,
            state=center + [dims[1], dims[0], dims[2], yaw, 0.0, 0.0, 0.0, 0.0],
        ))
    return Detections(frame_id=1200, objects=objs, width=W, height=H, stamp=now - 0.02,
                      src_stamp=now - 0.09)


def depth(now: float) -> Depth:
    """Relative inverse depth (1 = nearest): a far wall, a floor that nears
    the camera, and the three objects in front."""
    yy = np.arange(H, dtype=np.float32)[:, None] * np.ones((1, W), np.float32)
    m = np.where(yy < 100, 0.18, 0.18 + (yy - 100) / (H - 100) * 0.75).astype(np.float32)
    for _name, (x1, y1, x2, y2), _d, _dist, _t in OBJECTS:
        # An object standing on the floor is as near as the floor at its base.
        m[y1 - 8:y2, x1:x2 + 8] = 0.18 + (y2 - 100) / (H - 100) * 0.75 + 0.05
    m += np.random.default_rng(0).normal(0, 0.01, m.shape).astype(np.float32)
    m = (m - m.min()) / (m.max() - m.min())
    return Depth(frame_id=1198, width=W, height=H, dtype="float32", scale=1.0, kind="relative",
                 data=m.astype(np.float32).tobytes(), stamp=now - 0.05, src_stamp=now - 0.31)


def sensors_history(now: float, span_s: float = 30.0, rate_hz: float = 20.0) -> list[Sensors]:
    """Drifting toward a wall on the left: the left clearance crosses the
    shield's reflex limit near the end."""
    out = []
    n = int(span_s * rate_hz)
    for i in range(n):
        t = now - span_s + i / rate_hz
        k = i / n
        wob = math.sin(i / 7.0)
        left = int(900 - 640 * k + 20 * wob)
        out.append(Sensors(
            tof_mm=Tof(front=int(2100 - 700 * k + 40 * wob), back=int(1500 + 300 * k),
                       right=int(1300 + 500 * k - 20 * wob), left=left,
                       up=int(650 + 15 * wob), down=None if i % 97 == 0 else int(820 - 15 * wob)),
            accel_mps2=[0.12 * wob, -0.35 * k, 9.79 + 0.03 * wob],
            gyro_rps=[0.01 * wob, -0.02, 0.05 * k], sender_seq=i, sender_ms=int(i * 50),
            stamp=t, src_stamp=t - 0.004,
        ))
    return out


def commands(now: float) -> list[Command]:
    out = []
    for i in range(40):
        t = now - 20 + i * 0.5
        llm_ms = 420 + 160 * math.sin(i / 3) + (500 if i == 23 else 0)
        src, reason, raw = "llm", "explore toward the doorway", None
        vx, vy, yaw = 0.3, 0.0, 0.1 * math.sin(i / 4)
        if i == 23:
            src, reason, vx, vy, yaw = "fallback", "LLM late (1.5 s): rule policy", 0.2, 0.1, 0.0
        elif i == 34:
            src, reason = "hover", "stale sensors (0.24 s)"
            vx = vy = yaw = 0.0
        elif i >= 37:
            src, reason, vx, vy, yaw = "reflex", "left clearance 28 mm <= 30 mm: move right", 0.0, 0.3, 0.0
        if src == "llm":
            raw = ('{"output": {"vx": %.2f, "vy": %.2f, "vz": 0.00, "yaw": %.2f}}' % (vx, vy, yaw))
        out.append(Command(
            vx=vx, vy=vy, vz=0.0, yaw=yaw, source=src, reason=reason, raw=raw,
            llm_ms=round(llm_ms, 1) if src == "llm" else None,
            e2e_ms=round(llm_ms + 140, 1) if src in ("llm", "fallback") else 6.0,
            stamp=t, src_stamp=t - (llm_ms + 140) / 1000,
        ))
    return out


def mavlink(cmds: list[Command]) -> list[MavlinkBytes]:
    """The packets the vehicle layer sends for ``cmds`` (body-frame velocity,
    MAVLink's z down), plus a GCS heartbeat a second, as real MAVLink 2 bytes."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mav

    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    ignore_pos_acc_yaw = 0b0000_0101_1100_0111  # velocity and yaw rate only
    out, last_hb = [], 0.0
    for c in cmds:
        data = b""
        if c.stamp - last_hb >= 1.0:
            data += enc.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(enc)
            last_hb = c.stamp
        if c.source == "land":
            data += enc.command_long_encode(1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc)
        else:
            data += enc.set_position_target_local_ned_encode(
                0, 1, 1, mav.MAV_FRAME_BODY_OFFSET_NED, ignore_pos_acc_yaw, 0, 0, 0,
                c.vx, c.vy, -c.vz, 0, 0, 0, 0, c.yaw).pack(enc)
        out.append(MavlinkBytes(data=data, stamp=c.stamp))
    return out


def health(now: float) -> list[Health]:
    pid0 = os.getpid()
    table = [
        ("camera", True, 0, None, 612.0, {"frames": 29.7}, {"source": "sim"}),
        ("depth", True, 0, None, 610.0, {"depth": 3.9},
         {"model": {"role": "depth", "path": "models/depth-anything-v2-small", "standin": True,
                    "why": "weights not found; simulator depth buffer"}}),
        ("detector", True, 1, 1, 95.0, {"detections": 9.8},
         {"model": {"role": "detector", "path": "models/yolo11n.pt", "standin": False}}),
        ("vlm", True, 0, None, 611.0, {"scene": 1.0}, {}),
        ("sensors", True, 0, None, 612.0, {"sensors": 100.0, "telemetry": 12.0}, {}),
        ("orchestrator", True, 0, None, 611.0, {"commands": 2.1, "mavlink_tx": 11.0}, {}),
        ("sim", False, 3, -11, 0.0, {}, {}),
        ("api", True, 0, None, 612.0, {}, {"url": "http://127.0.0.1:5000"}),
    ]
    out, states = [], []
    for i, (name, alive, restarts, last_exit, up, rates, info) in enumerate(table):
        pid = pid0 + 10 + i if alive else None
        states.append(ProcessState(name=name, pid=pid, alive=alive, restarts=restarts,
                                   last_exit=last_exit, uptime_s=up, critical=name != "api",
                                   last_heartbeat_age_s=0.4 if alive else None,
                                   reason="exit -11 (SIGSEGV)" if name == "sim" else ""))
        if alive:
            out.append(Health(process=name, pid=pid, rate_hz=rates, info=info, stamp=now))
    out.append(Health(process="supervisor", pid=pid0, processes=states, stamp=now))
    return out


def batch(now: float | None = None) -> dict:
    """Everything above as one batch for ``MainWindow.on_batch``."""
    from .worker import prepare_batch

    now = time.time() if now is None else now
    frame = Frame(frame_id=1200, width=W, height=H, jpeg=frame_jpeg(), stamp=now - 0.01,
                  src_stamp=now - 0.035, intrinsics=[FX, FY, CX, CY])
    scene = Scene(description=DESCRIPTION, frame_id=1190, stamp=now - 0.4, src_stamp=now - 1.3,
                  vlm_ms=850.0)
    cmds = commands(now)
    return prepare_batch({
        "frames": [frame], "detections": [detections(now)], "depth": [depth(now)],
        "scene": [scene], "sensors": sensors_history(now), "commands": cmds,
        "health": health(now), "mavlink_tx": mavlink(cmds),
    })


def render(path: str, config: dict | None = None) -> Path:
    """The window fed with ``batch()``, saved as a PNG."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PyQt6.QtWidgets import QApplication

    from ..config import load_config
    from .window import MainWindow

    config = config or load_config()
    app = QApplication.instance() or QApplication(sys.argv[:1])
    win = MainWindow(config)
    win.show()
    win.on_batch(batch())
    win.refresh()
    app.processEvents()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not win.grab().save(str(out)):
        raise OSError(f"cannot write {out}")
    win.close()
    return out


if __name__ == "__main__":
    print(render(sys.argv[1] if len(sys.argv) > 1 else "gui.png"))
