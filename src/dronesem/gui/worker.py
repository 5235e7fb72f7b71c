"""The bus reader of the GUI: a QThread that owns the sockets.

The UI thread never touches a socket. The worker collects what arrives,
decodes the JPEG and colourises the depth map (the expensive parts), and
emits at most one batch per ``interval_s`` through a queued signal. Large
streams keep only their newest message; the others keep every message so
the plots see every sensor sample.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

import cv2
import numpy as np
from PyQt6.QtCore import QThread, pyqtSignal

from ..blobs import decode_jpeg, depth_map
from ..bus import SubMaster
from ..topics import TOPICS

log = logging.getLogger("dronesem.gui")

GUI_TOPICS = ("frames", "detections", "depth", "scene", "sensors", "commands", "health", "mavlink_tx")

_mav = None


def decode_mavlink(msgs) -> list[tuple[float, str, dict]]:
    """The MAVLink packets inside MavlinkBytes messages, decoded by pymavlink:
    (stamp, message name, fields). Bytes that do not parse are skipped."""
    global _mav
    if _mav is None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import ardupilotmega

        _mav = ardupilotmega
    out = []
    for m in msgs:
        parser = _mav.MAVLink(None)
        parser.robust_parsing = True
        try:
            packets = parser.parse_buffer(bytes(m.data)) or []
        except _mav.MAVError:
            continue
        for pkt in packets:
            if pkt.get_type() == "BAD_DATA":
                continue
            fields = {k: v for k, v in pkt.to_dict().items() if k != "mavpackettype"}
            out.append((m.stamp, pkt.get_type(), fields))
    return out


def decode_frame(msg) -> np.ndarray | None:
    """A Frame's JPEG as an RGB array, or None when it does not decode."""
    try:
        bgr = decode_jpeg(msg)
    except ValueError:
        return None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def colourise_depth(msg, max_m: float = 5.0) -> tuple[np.ndarray, str] | None:
    """A Depth map as an RGB image, near = yellow, far = blue (the paper's
    viridis look), and a one-line caption. None when the bytes do not fit."""
    try:
        arr = depth_map(msg)  # metres for kind "metric" (scale applied), else the relative map
    except ValueError:
        return None
    finite = np.isfinite(arr)
    if msg.kind == "metric":
        metres = arr
        near = 1.0 - np.clip(metres / max_m, 0.0, 1.0)
        valid = metres[finite & (metres > 0)]
        caption = (f"{valid.min():.2f}-{valid.max():.2f} m ({msg.conversion or 'metric'})"
                   if valid.size else "metric, no valid pixels")
    else:
        lo, hi = (float(arr[finite].min()), float(arr[finite].max())) if finite.any() else (0.0, 1.0)
        near = (arr - lo) / (hi - lo) if hi > lo else np.zeros_like(arr)
        caption = "relative (1 = nearest)"
    near = np.where(finite, near, 0.0)
    grey = (np.clip(near, 0.0, 1.0) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS)
    if msg.standin:
        caption += " stand-in"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), caption


def prepare_batch(pending: dict[str, list[Any]]) -> dict[str, Any]:
    """What the window's ``on_batch`` takes: {topic: [messages]} plus the
    decoded images under "_frame" (RGB) and "_depth" ((RGB, caption))."""
    out: dict[str, Any] = {}
    for t, msgs in pending.items():
        if not msgs:
            continue
        out[t] = msgs[-1:] if TOPICS[t].large else list(msgs)
    if "frames" in out:
        rgb = decode_frame(out["frames"][-1])
        if rgb is not None:
            out["_frame"] = rgb
    if "depth" in out:
        d = colourise_depth(out["depth"][-1])
        if d is not None:
            out["_depth"] = d
    if "mavlink_tx" in out:
        out["_mavlink"] = decode_mavlink(out["mavlink_tx"])
    return out


class BusWorker(QThread):
    batch = pyqtSignal(object)
    failed = pyqtSignal(str)

    def __init__(self, config: dict, topics=GUI_TOPICS, interval_s: float = 0.04, parent=None):
        super().__init__(parent)
        self.config = config
        self.topics = tuple(topics)
        self.interval_s = interval_s
        self._running = True
        self.batches = 0

    def stop(self) -> None:
        self._running = False

    def run(self) -> None:
        try:
            sm = SubMaster(self.topics, self.config)
        except Exception as e:  # a bad host in the config: tell the window, do not die silently
            self.failed.emit(f"cannot subscribe to the bus: {e}")
            return
        pending: dict[str, list[Any]] = {}
        last = 0.0
        try:
            while self._running:
                sm.update(20)
                for t in self.topics:
                    if sm.updated[t]:
                        pending.setdefault(t, []).extend(sm.msgs[t])
                now = time.monotonic()
                if pending and now - last >= self.interval_s:
                    try:
                        self.batch.emit(prepare_batch(pending))
                        self.batches += 1
                    except Exception as e:  # one bad message must not stop the stream
                        log.warning("dropped a GUI batch: %s", e)
                    pending = {}
                    last = now
        finally:
            sm.close()
