"""Relative depth to metres, in one place (docs/architecture.md §6), and the paper's region depth.

Depth Anything V2 outputs relative inverse depth (larger = nearer). The paper
min-max normalises it to [0, 1] (``normalise``: 1 = nearest, 0 = farthest).
Metres come from one of:

- ``tof_fit`` (default): a scale fitted per frame to the front ToF reading
  where its beam falls in the image. The normalised map is treated as inverse
  depth up to that scale, ``metres = scale / n``, with
  ``scale = tof_front_m * n_beam`` (n_beam the median normalised value inside
  the beam), so the map agrees with the ToF exactly at the beam. One reading
  fixes one unknown; min-max normalisation puts n = 0 at the farthest pixel, so
  metres are clipped to [min_m, max_m] there.
- ``affine``: a configured linear map ``metres = scale (1 - n) + offset``
  (``depth.affine_scale``, ``depth.affine_offset``), for a camera whose map was
  calibrated against a ruler.
- ``from_ground_truth``: a metric map that needs no conversion (the simulator).

``MetricDepth.conversion`` says which was used; it goes into the depth message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

METHODS = ("point", "median", "mean", "min")


class DepthFitError(ValueError):
    """The ToF reading cannot fix the scale of this frame (no reading, or the beam
    falls on the farthest part of the map)."""


@dataclass
class MetricDepth:
    metres: np.ndarray  # float32 (H, W)
    kind: str = "metric"
    conversion: str = "tof-fit"  # "tof-fit" | "affine" | "ground-truth"
    scale: float = 1.0
    offset: float = 0.0
    note: str = ""  # why a fallback was taken, when one was


def normalise(raw: np.ndarray) -> np.ndarray:
    """Z_norm = (Z - Z_min) / (Z_max - Z_min), float32 in [0, 1] (1 = nearest for
    inverse depth). A flat map has no range: all zeros. Non-finite pixels are
    left out of Z_min, Z_max and become 0."""
    z = np.asarray(raw, dtype=np.float32)
    finite = np.isfinite(z)
    all_finite = bool(finite.all())
    vals = z if all_finite else z[finite]
    if vals.size == 0:
        return np.zeros(z.shape, dtype=np.float32)
    lo, hi = float(vals.min()), float(vals.max())
    if not hi > lo:
        return np.zeros(z.shape, dtype=np.float32)
    out = (z - np.float32(lo)) * np.float32(1.0 / (hi - lo))
    if not all_finite:
        out[~finite] = 0.0
    return np.clip(out, 0.0, 1.0, out=out)


def scale_bbox(
    bbox: Sequence[float], from_size: tuple[int, int], to_size: tuple[int, int]
) -> tuple[float, float, float, float]:
    """A box in a frame of from_size (w, h) px, in a map of to_size (w, h) px."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    x1, y1, x2, y2 = bbox
    return (x1 * sx, y1 * sy, x2 * sx, y2 * sy)


def point_value(depth: np.ndarray, u: float, v: float) -> float:
    """Z_point(x, y): the map at pixel (floor u, floor v), 0 outside the image."""
    H, W = depth.shape[:2]
    x, y = math.floor(u), math.floor(v)
    if 0 <= y < H and 0 <= x < W:
        val = float(depth[y, x])
        return val if math.isfinite(val) else 0.0
    return 0.0


def region_value(
    depth: np.ndarray,
    bbox: Sequence[float],
    method: str = "median",
    frame_size: tuple[int, int] | None = None,
) -> float:
    """Z_region(b): the median (default), mean or min of the map inside the box,
    or the point value at its centre (method "point").

    bbox is [x1, y1, x2, y2] px in the map, or in a frame of frame_size (w, h)
    when given. The region R is every pixel the box touches (floor x1 .. ceil x2),
    clipped to the map. Non-finite pixels are not part of R. A box with no pixel
    in the map, or with none finite, gives the point value (0 outside, as the
    paper's Z_point). Apply it to a metric map: there "min" is the nearest surface.
    """
    if method not in METHODS:
        raise ValueError(f"depth region method {method!r} is not one of {', '.join(METHODS)}")
    if frame_size is not None:
        bbox = scale_bbox(bbox, frame_size, (depth.shape[1], depth.shape[0]))
    x1, y1, x2, y2 = (float(v) for v in bbox)
    if method == "point":
        return point_value(depth, (x1 + x2) / 2, (y1 + y2) / 2)
    H, W = depth.shape[:2]
    xa, ya = max(math.floor(x1), 0), max(math.floor(y1), 0)
    xb, yb = min(math.ceil(x2), W), min(math.ceil(y2), H)
    if xb <= xa or yb <= ya:
        return point_value(depth, (x1 + x2) / 2, (y1 + y2) / 2)
    R = depth[ya:yb, xa:xb]
    if not np.isfinite(R).all():
        R = R[np.isfinite(R)]
        if R.size == 0:
            return point_value(depth, (x1 + x2) / 2, (y1 + y2) / 2)
    if method == "median":
        return float(np.median(R))
    if method == "mean":
        return float(np.mean(R, dtype=np.float64))
    return float(np.min(R))


def tof_beam_box(
    K: np.ndarray, width: int, height: int, fov_deg: float = 27.0
) -> tuple[float, float, float, float]:
    """Where a forward ToF beam of full angle fov_deg falls in the image: a box around
    the principal point (the sensor's offset from the camera is neglected; at 0.3 m
    and beyond it is a few pixels). 27 degrees is the VL53L1X's field of view."""
    t = math.tan(math.radians(fov_deg) / 2)
    hx, hy = K[0, 0] * t, K[1, 1] * t
    cx, cy = K[0, 2], K[1, 2]
    return (
        max(cx - hx, 0.0),
        max(cy - hy, 0.0),
        min(cx + hx, float(width)),
        min(cy + hy, float(height)),
    )


def tof_fit(
    normalised: np.ndarray,
    tof_front_m: float | None,
    beam_box: Sequence[float],
    *,
    min_m: float = 0.05,
    max_m: float = 20.0,
    fallback: tuple[float, float] | None = None,
) -> MetricDepth:
    """metres = scale / n with scale fitted so that the map equals the front ToF
    reading (m) at the median of the beam region; clipped to [min_m, max_m].

    When the reading is missing or the beam falls where n is ~0, the frame cannot
    be fitted: with ``fallback=(scale, offset)`` the affine map is used (and said
    so in ``conversion`` and ``note``), else DepthFitError is raised."""
    n = np.asarray(normalised, dtype=np.float32)
    why = ""
    if tof_front_m is None or not math.isfinite(tof_front_m) or tof_front_m <= 0:
        why = "no valid front ToF reading"
    else:
        n_beam = region_value(n, beam_box, "median")
        if not n_beam > 1e-3:
            why = f"the ToF beam falls on the farthest part of the map (n = {n_beam:.4f})"
    if why:
        if fallback is None:
            raise DepthFitError(f"cannot fit depth scale: {why}")
        out = affine(n, *fallback)
        out.note = why
        return out
    scale = float(tof_front_m) * n_beam
    with np.errstate(divide="ignore"):
        metres = np.float32(scale) / n
    np.clip(metres, min_m, max_m, out=metres)
    return MetricDepth(metres.astype(np.float32, copy=False), "metric", "tof-fit", scale, 0.0)


def affine(normalised: np.ndarray, scale: float, offset: float) -> MetricDepth:
    """metres = scale (1 - n) + offset: n = 1 (nearest) is offset metres away."""
    n = np.asarray(normalised, dtype=np.float32)
    metres = (np.float32(1.0) - n) * np.float32(scale) + np.float32(offset)
    return MetricDepth(
        metres.astype(np.float32, copy=False), "metric", "affine", float(scale), float(offset)
    )


def from_ground_truth(metres: np.ndarray) -> MetricDepth:
    """A map already in metres (the simulator's depth buffer)."""
    return MetricDepth(np.asarray(metres, dtype=np.float32), "metric", "ground-truth", 1.0, 0.0)
