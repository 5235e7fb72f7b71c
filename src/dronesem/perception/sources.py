"""Camera sources behind one small interface (paper §Camera Server).

A source is opened, read frame by frame, and closed. ``open`` and ``read``
raise ``SourceError`` with a one-line reason when the device or file fails;
the camera process closes the source, reports the error on health and opens
it again after ``camera.retry_s`` (never a crash loop). ``read`` returns None
when no new frame is there yet (the simulator has not rendered one).

Backends: ``device`` (OpenCV device index), ``video`` (a video file, looping),
``folder`` (recorded frames, sorted by name, looping), ``sim`` (the
simulator's ``sim_camera`` topic, which also carries intrinsics and the frame
id that ground-truth stand-ins match on).
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import cv2
import numpy as np

from ..config import resolve_path

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


class SourceError(RuntimeError):
    """The source cannot deliver frames; the message says why and what to check."""


@dataclass
class Captured:
    image: np.ndarray  # H x W x 3 uint8, BGR (OpenCV order)
    stamp: float  # capture time, s since epoch
    frame_id: int | None = None  # the source's own frame id (the simulator's)
    intrinsics: list[float] | None = None  # [fx, fy, cx, cy] px of ``image``


class Source(abc.ABC):
    kind = "source"

    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def read(self) -> Captured | None: ...

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return self.kind

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _CaptureSource(Source):
    """Shared by device and video: an OpenCV VideoCapture."""

    def __init__(self) -> None:
        self.cap: cv2.VideoCapture | None = None

    def _read_cap(self) -> np.ndarray | None:
        assert self.cap is not None
        ok, img = self.cap.read()
        return img if ok and img is not None and img.size else None

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class DeviceSource(_CaptureSource):
    kind = "device"

    def __init__(self, index: int, width: int = 0, height: int = 0, fps: float = 0.0):
        super().__init__()
        self.index = index
        self.width, self.height, self.fps = width, height, fps

    def describe(self) -> str:
        return f"device {self.index}"

    def open(self) -> None:
        self.close()
        cap = cv2.VideoCapture(self.index)
        if not cap.isOpened():
            cap.release()
            raise SourceError(
                f"camera device {self.index} cannot be opened; is it plugged in and not used by "
                "another program? (camera.device)"
            )
        if self.width and self.height:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        # Keep the driver's queue short so a frame is the newest, not a stale one.
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.cap = cap

    def read(self) -> Captured | None:
        if self.cap is None:
            raise SourceError(f"camera device {self.index} is not open")
        img = self._read_cap()
        stamp = time.time()
        if img is None:
            raise SourceError(f"camera device {self.index} returned no frame (unplugged?)")
        return Captured(img, stamp)


class VideoSource(_CaptureSource):
    kind = "video"

    def __init__(self, path: str | Path, loop: bool = True):
        super().__init__()
        self.path = Path(path)
        self.loop = loop

    def describe(self) -> str:
        return f"video {self.path}"

    def open(self) -> None:
        self.close()
        if not self.path.is_file():
            raise SourceError(f"video file {self.path} not found (camera.path)")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"video file {self.path} cannot be decoded by OpenCV")
        self.cap = cap

    def read(self) -> Captured | None:
        if self.cap is None:
            raise SourceError(f"video file {self.path} is not open")
        img = self._read_cap()
        if img is None and self.loop:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            img = self._read_cap()
        if img is None:
            raise SourceError(f"video file {self.path} has no more readable frames")
        return Captured(img, time.time())


class FolderSource(Source):
    """Recorded frames in a folder, in name order, looping forever. An
    unreadable file is skipped (and counted); a folder with none readable fails."""

    kind = "folder"

    def __init__(self, path: str | Path, loop: bool = True):
        self.path = Path(path)
        self.loop = loop
        self.files: list[Path] = []
        self.index = 0
        self.loops = 0
        self.skipped = 0

    def describe(self) -> str:
        return f"folder {self.path}"

    def open(self) -> None:
        if not self.path.is_dir():
            raise SourceError(f"frames folder {self.path} not found (camera.path)")
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(
                f"frames folder {self.path} holds no images ({', '.join(IMAGE_SUFFIXES)})"
            )
        self.index = 0

    def read(self) -> Captured | None:
        if not self.files:
            raise SourceError(f"frames folder {self.path} is not open")
        for _ in range(len(self.files)):
            if self.index >= len(self.files):
                if not self.loop:
                    raise SourceError(f"frames folder {self.path}: end of recording")
                self.index = 0
                self.loops += 1
            f = self.files[self.index]
            self.index += 1
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is not None and img.size:
                return Captured(img, time.time())
            self.skipped += 1
        raise SourceError(f"frames folder {self.path}: no file can be read as an image")


class SimSource(Source):
    """The simulator's rendered view from ``sim_camera``. No message within
    ``stale_s`` after one was seen counts as a failure (the simulator stopped)."""

    kind = "sim"

    def __init__(self, config: dict, ctx=None, stale_s: float = 5.0, subscriber=None):
        self.config = config
        self.ctx = ctx
        self.stale_s = stale_s
        self.sub = subscriber
        self._injected = subscriber is not None
        self.last_frame_wall: float | None = None
        self.opened_wall = 0.0

    def describe(self) -> str:
        return "sim (sim_camera)"

    def open(self) -> None:
        if self.sub is None:
            from ..bus import Subscriber

            self.sub = Subscriber("sim_camera", self.config, self.ctx)
        self.opened_wall = time.monotonic()

    def read(self, timeout_ms: int = 0) -> Captured | None:
        if self.sub is None:
            raise SourceError("sim camera is not open")
        msg = self.sub.recv_latest(timeout_ms)
        now = time.monotonic()
        if msg is None:
            since = now - (self.last_frame_wall or self.opened_wall)
            if self.last_frame_wall is not None and since > self.stale_s:
                self.last_frame_wall = None
                raise SourceError(
                    f"no frame from the simulator for {since:.1f} s (is the sim process running?)"
                )
            return None
        self.last_frame_wall = now
        n = msg.width * msg.height * 3
        if len(msg.rgb) != n:
            raise SourceError(
                f"sim frame {msg.frame_id}: rgb has {len(msg.rgb)} bytes, expected {n} "
                f"for {msg.width}x{msg.height}x3"
            )
        rgb = np.frombuffer(msg.rgb, np.uint8).reshape(msg.height, msg.width, 3)
        stamp = msg.src_stamp or msg.stamp or time.time()
        return Captured(
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
            stamp,
            frame_id=msg.frame_id,
            intrinsics=[float(v) for v in msg.intrinsics] if msg.intrinsics else None,
        )

    def close(self) -> None:
        if self.sub is not None and not self._injected:
            self.sub.close()
            self.sub = None


def make_source(config: dict, ctx=None) -> Source:
    """The source named by ``camera.source``."""
    cam = config["camera"]
    kind = cam["source"]
    if kind == "device":
        return DeviceSource(int(cam["device"]), cam["width"], cam["height"], cam["fps"])
    if kind in ("video", "folder"):
        if not cam["path"]:
            raise SourceError(
                f"camera.source is {kind!r} but camera.path is empty; set it to a "
                f"{'video file' if kind == 'video' else 'folder of frames'}"
            )
        path = resolve_path(cam["path"])
        return VideoSource(path) if kind == "video" else FolderSource(path)
    if kind == "sim":
        return SimSource(config, ctx)
    raise SourceError(f"camera.source {kind!r} is unknown; use sim, device, video or folder")


def fit_size(cap: Captured, width: int, height: int) -> Captured:
    """Resize to width x height (0 keeps the source's size), scaling the
    intrinsics with the image so they stay valid."""
    h, w = cap.image.shape[:2]
    if not width or not height or (w == width and h == height):
        return cap
    sx, sy = width / w, height / h
    img = cv2.resize(
        cap.image, (width, height), interpolation=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR
    )
    k = None
    if cap.intrinsics:
        fx, fy, cx, cy = cap.intrinsics
        k = [fx * sx, fy * sy, cx * sx, cy * sy]
    return Captured(img, cap.stamp, cap.frame_id, k)
