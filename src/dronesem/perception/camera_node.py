"""The `camera` process: frames from a source, JPEG encoded, on `frames`.

Paper §Camera Server: 30 FPS, JPEG quality 80, over ZeroMQ (port 5556). The
header carries frame_id, size, the capture time as ``src_stamp`` and, when
the source knows them (the simulator), the intrinsics. A failing source is
closed, reported on health and reopened every ``camera.retry_s``.
"""

from __future__ import annotations

import time

import cv2

from ..bus import Publisher
from ..messages import Frame
from ..node import Node
from .sources import Captured, Source, SourceError, fit_size, make_source


class CameraNode(Node):
    name = "camera"

    def __init__(
        self, config: dict, *, source: Source | None = None, frames: Publisher | None = None, **kw
    ):
        self.rate_hz = float(config["camera"]["fps"])
        super().__init__(config, **kw)
        cam = config["camera"]
        self.width, self.height = int(cam["width"]), int(cam["height"])
        self.retry_s = float(cam["retry_s"])
        self.encode_params = [int(cv2.IMWRITE_JPEG_QUALITY), int(cam["jpeg_quality"])]
        self._source = source
        self._frames_pub = frames
        self.source: Source | None = None
        self.is_open = False
        self.next_try = 0.0
        self.frame_id = 0
        self.last_error = ""
        self.failures = 0

    def setup(self) -> None:
        self.frames = self.publisher("frames", self._frames_pub)
        try:
            self.source = self._source or make_source(self.config, self.ctx)
        except SourceError as e:
            # A wrong camera setting: report it and keep retrying (the config
            # does not change, but the health message keeps saying why).
            self.source = None
            self._fail(str(e))
        self._report()

    # --- source state --------------------------------------------------------------------
    def _report(self) -> None:
        self.info["source"] = {
            "kind": self.source.kind if self.source else self.config["camera"]["source"],
            "describe": self.source.describe() if self.source else "",
            "ok": self.is_open and not self.last_error,
            "error": self.last_error,
            "failures": self.failures,
            "frames": self.frame_id,
            "skipped": getattr(self.source, "skipped", 0),  # unreadable recorded frames
        }

    def _fail(self, message: str) -> None:
        self.failures += 1
        self.last_error = message
        self.count_error(
            "source", f"camera source failed: {message}; retrying in {self.retry_s:g} s"
        )
        if self.source is not None and self.is_open:
            try:
                self.source.close()
            except Exception as e:  # noqa: BLE001 - a broken device may fail to close too
                self.log.debug("closing the failed source: %s", e)
        self.is_open = False
        self.next_try = time.monotonic() + self.retry_s
        self._report()
        self.heartbeat(force=True)

    def _ensure_open(self) -> bool:
        if self.is_open:
            return True
        if self.source is None or time.monotonic() < self.next_try:
            return False
        try:
            self.source.open()
        except SourceError as e:
            self._fail(str(e))
            return False
        self.is_open = True
        self.log.info("camera source open: %s", self.source.describe())
        self.last_error = ""
        self._report()
        return True

    # --- loop ---------------------------------------------------------------------------------
    def step(self) -> None:
        if not self._ensure_open():
            return
        assert self.source is not None
        try:
            cap = self.source.read()
        except SourceError as e:
            self._fail(str(e))
            return
        if cap is None:
            return
        self.publish(cap)

    def publish(self, cap: Captured) -> Frame | None:
        cap = fit_size(cap, self.width, self.height)
        ok, buf = cv2.imencode(".jpg", cap.image, self.encode_params)
        if not ok:
            self.count_error("encode", "JPEG encoding failed")
            return None
        h, w = cap.image.shape[:2]
        fid = cap.frame_id if cap.frame_id is not None else self.frame_id
        msg = Frame(
            frame_id=int(fid),
            width=w,
            height=h,
            encoding="jpeg",
            source=self.source.kind if self.source else "",
            intrinsics=cap.intrinsics,
            jpeg=buf.tobytes(),
            src_stamp=cap.stamp,
        )
        self.frames.send(msg)
        self.frame_id += 1
        if self.frame_id % 30 == 0:
            self._report()
        return msg

    def teardown(self) -> None:
        if self.source is not None and self.is_open:
            self.source.close()


def main(config: dict) -> int:
    return CameraNode(config).run()
