"""Camera calibration: K, distortion, pose, and the projection matrix P = K [R | t].

The file format is YAML (``configs/calibration.yaml`` holds the paper's
values); ``dronesem calibrate`` writes it from chessboard images. The paper
left lens distortion uncorrected, and so does the estimator: ``dist`` is kept
for users who undistort upstream.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..config import ConfigError, read_yaml, resolve_path

_KEYS = ("image_size", "K", "dist", "rvec", "tvec", "meta")


def _rodrigues(rvec: np.ndarray) -> np.ndarray:
    """The rotation matrix of a rotation vector (what cv2.Rodrigues returns)."""
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return R


@dataclass
class Calibration:
    K: np.ndarray
    dist: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    image_size: tuple[int, int]  # (width, height) px the calibration was made at
    meta: dict = field(default_factory=dict)  # how it was made: rms error, views, board

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=np.float64).ravel()
        self.rvec = np.asarray(self.rvec, dtype=np.float64).reshape(3)
        self.tvec = np.asarray(self.tvec, dtype=np.float64).reshape(3)
        w, h = self.image_size
        self.image_size = (int(w), int(h))
        self._P: np.ndarray | None = None

    @property
    def R(self) -> np.ndarray:
        if not self.rvec.any():
            return np.eye(3)
        return _rodrigues(self.rvec)

    @property
    def P(self) -> np.ndarray:
        """3x4 projection K [R | t]; computed once (the estimator reads it per frame)."""
        if self._P is None:
            self._P = self.K @ np.hstack([self.R, self.tvec.reshape(3, 1)])
        return self._P

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @classmethod
    def from_intrinsics(
        cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int
    ) -> Calibration:
        """An ideal pinhole camera (no distortion, identity pose): the simulator's camera."""
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(K, np.zeros(5), np.zeros(3), np.zeros(3), (width, height))

    def scaled(self, width: int, height: int) -> Calibration:
        """This camera for frames resized to width x height.

        Pixel centres map as u' = (u + 0.5) s - 0.5 (what cv2.resize does), so
        c' = (c + 0.5) s - 0.5 and f' = f s, per axis. Cropping is not modelled:
        a frame of another aspect ratio is assumed to be a stretch of the full one.
        """
        w0, h0 = self.image_size
        if (width, height) == (w0, h0):
            return self
        if width <= 0 or height <= 0:
            raise ValueError(f"cannot scale a calibration to {width}x{height} px")
        sx, sy = width / w0, height / h0
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Calibration(
            K,
            self.dist.copy(),
            self.rvec.copy(),
            self.tvec.copy(),
            (width, height),
            dict(self.meta),
        )

    # --- file format ---------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        name = str(path)
        data = read_yaml(
            resolve_path(path), "calibration file", shown=name,
            missing="set calibration.file, or write one with `dronesem calibrate IMAGES... --out FILE`",
            expect="a mapping with keys K, image_size",
        )
        unknown = [k for k in data if k not in _KEYS]
        if unknown:
            raise ConfigError(
                f"calibration file {name!r}: unknown key {unknown[0]!r}; "
                f"known keys: {', '.join(_KEYS)}"
            )
        for key in ("K", "image_size"):
            if key not in data:
                raise ConfigError(f"calibration file {name!r}: key {key!r} is missing")
        K = _matrix(
            data["K"],
            (3, 3),
            "K",
            name,
            "a 3x3 list of numbers [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
        )
        if (
            K[0, 0] <= 0
            or K[1, 1] <= 0
            or K[1, 0] != 0
            or K[2, 0] != 0
            or K[2, 1] != 0
            or K[2, 2] != 1
        ):
            raise ConfigError(
                f"calibration file {name!r}: key 'K' must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                "with fx, fy > 0"
            )
        size = _matrix(data["image_size"], (2,), "image_size", name, "[width, height] in px")
        if size[0] <= 0 or size[1] <= 0 or size[0] != int(size[0]) or size[1] != int(size[1]):
            raise ConfigError(
                f"calibration file {name!r}: key 'image_size' must be [width, height] "
                "as positive integers"
            )
        dist = data.get("dist", [0.0] * 5)
        dist = _matrix(
            dist, None, "dist", name, "a list of 4, 5, 8, 12 or 14 numbers (k1 k2 p1 p2 [k3 ...])"
        )
        if dist.size not in (4, 5, 8, 12, 14):
            raise ConfigError(
                f"calibration file {name!r}: key 'dist' must hold 4, 5, 8, 12 or 14 "
                f"numbers (OpenCV's models), got {dist.size}"
            )
        rvec = _matrix(
            data.get("rvec", [0.0] * 3), (3,), "rvec", name, "a rotation vector [rx, ry, rz] in rad"
        )
        tvec = _matrix(
            data.get("tvec", [0.0] * 3), (3,), "tvec", name, "a translation [tx, ty, tz]"
        )
        meta = data.get("meta") or {}
        if not isinstance(meta, dict):
            raise ConfigError(f"calibration file {name!r}: key 'meta' must be a mapping")
        return cls(K, dist, rvec, tvec, (int(size[0]), int(size[1])), meta)

    def save(self, path: str | os.PathLike) -> None:
        def row(a) -> list[float]:
            return [float(v) for v in np.asarray(a).ravel()]

        data = {
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "K": [row(r) for r in self.K],
            "dist": row(self.dist),
            "rvec": row(self.rvec),
            "tvec": row(self.tvec),
        }
        if self.meta:
            data["meta"] = self.meta
        header = (
            "# Camera calibration (dronesem): K in px, dist = OpenCV's k1 k2 p1 p2 k3,\n"
            "# P = K [R | t] with R = Rodrigues(rvec); image_size = [width, height] px.\n"
        )
        text = header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, out)


def _matrix(value, shape, key: str, name: str, want: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            f"calibration file {name!r}: key {key!r} must be {want}, got {value!r}"
        ) from None
    if (
        arr.dtype == object
        or (shape is not None and arr.shape != shape)
        or (shape is None and arr.ndim != 1)
    ):
        raise ConfigError(f"calibration file {name!r}: key {key!r} must be {want}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"calibration file {name!r}: key {key!r} holds a non-finite number")
    if isinstance(value, list) and any(
        isinstance(v, bool) for v in np.asarray(value, dtype=object).ravel()
    ):
        raise ConfigError(f"calibration file {name!r}: key {key!r} must be {want}, got {value!r}")
    return arr


def load_camera(
    config: dict,
    width: int | None = None,
    height: int | None = None,
    intrinsics: list[float] | None = None,
) -> Calibration:
    """The calibration for frames of width x height: the frame's own intrinsics when the
    source knows them (the simulator), else the configured file scaled to the frame size."""
    if intrinsics is not None:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        if width is None or height is None:
            width, height = math.ceil(2 * cx), math.ceil(2 * cy)
        return Calibration.from_intrinsics(fx, fy, cx, cy, width, height)
    cal = Calibration.load(config["calibration"]["file"])
    if width is not None and height is not None:
        return cal.scaled(width, height)
    return cal


def camera_pitch_deg(config: dict) -> float:
    """The camera's downward tilt: the simulator knows its own camera
    (``sim.camera_pitch_deg``); a real drone's is ``camera.pitch_deg``."""
    if config.get("mode") == "sim":
        return float(config["sim"]["camera_pitch_deg"])
    return float(config["camera"]["pitch_deg"])


def camera_offset_fwd_m(config: dict) -> float:
    """How far the camera sits ahead of the drone's centre: the simulator knows
    its own (``sim.camera_offset_fwd_m``); a real drone's is ``camera.offset_fwd_m``."""
    if config.get("mode") == "sim":
        return float(config["sim"]["camera_offset_fwd_m"])
    return float(config["camera"]["offset_fwd_m"])


class FrameCameras:
    """The calibration of each frame size (and the source's own intrinsics, when
    it sends them), loaded once: a frame's camera is asked for many times a second."""

    def __init__(self, config: dict, keep: int = 8):
        self.config, self.keep = config, keep
        self._cams: dict[tuple, Calibration] = {}

    def for_size(self, width: int, height: int, intrinsics: list[float] | None = None) -> Calibration:
        key = (width, height, tuple(intrinsics) if intrinsics else None)
        cal = self._cams.get(key)
        if cal is None:
            cal = load_camera(self.config, width, height, intrinsics)
            if len(self._cams) >= self.keep:
                self._cams.clear()
            self._cams[key] = cal
        return cal

    def __call__(self, frame) -> Calibration:
        """The camera of a messages.Frame or SimFrame."""
        return self.for_size(frame.width, frame.height, frame.intrinsics)
