"""Relative depth to metres, in one place (docs/architecture.md §6), and the paper's region depth.

Depth Anything V2 outputs relative inverse depth: disparity up to an unknown
scale **and shift**, ``d = a / z + b`` (larger = nearer). Two consequences:

- the paper's min-max normalisation (``normalise``: 1 = nearest, 0 = farthest)
  is for display only: it shifts the disparity by its minimum, so
  ``metres = scale / normalised`` bends every depth away from the one point it
  was fitted at (in a 0.5-4 m scene with the ToF beam on 2 m, 1 m came out as
  0.67 m and 3 m as 6 m);
- one ToF reading fixes one unknown, so scale and shift are fitted together,
  in disparity space, over a window of recent frames (``TofFit``): each frame
  adds the pair (disparity where the front ToF's beam falls, 1 / the ToF
  depth); a robust line through the pairs (RANSAC over pairs, then weighted
  least squares on the inliers) gives ``1 / z = s d + t``. Residuals are
  relative (an error of 8 % in depth weighs the same at 0.5 m and at 4 m).
  While the pairs do not spread enough to separate scale from shift (hovering
  in front of one wall) the shift is held at its previous value and the scale
  alone is fitted, so the fit degrades gracefully, never to nonsense.

The ToF beam in the image (``tof_beam_box``) is centred on the direction the
beam points, which for a camera pitched down by ``pitch_deg`` is above the
principal point; the ToF depth is converted to the camera's depth along its
optical axis (``tof_camera_z``: the sensor sits behind and below the camera).
The sensor reports the nearest surface in its cone, so the beam's disparity is
a high percentile (the near end) of the map inside the beam box.

``tof-local`` is for a metric network: its own metres, rescaled by the front
ToF where they are about as far as the beam's surface (``tof_local``). A
network's error is not one scale for the whole map: it reads near surfaces
too far and far ones too near, so a whole-map rescale to the beam (tof-fit
with a window of 1) moved far walls as much as the beam's and made the map
worse. The ratio of the ToF to the map's own reading at the beam is applied in
full at the beam's depth and fades, in log depth, to none at ``span`` times
nearer or farther; the surfaces the frame is about to meet, the beam's and
those beside it, are the ones it corrects.

Other conversions: ``affine`` (a configured map on the normalised map,
``metres = scale (1 - n) + offset``, for a camera calibrated against a ruler,
and the fallback with no ToF fit), ``model`` (a metric Depth Anything, whose
head, ``depth_estimation_type: metric``, gives metres itself: used as it is)
and ``from_ground_truth`` (the simulator's depth buffer, already metric).
``MetricDepth.conversion`` says which was used; it goes into the depth message.

``Converter`` is the one place that picks among them for a model's raw output;
the depth process and ``dronesem eval perception`` both convert through it. A
metric model's metres enter the ToF fit as their inverse (a disparity whose
scale is 1 and shift 0 when the network is right), and without a fit its own
metres are the fallback, not the affine map.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

METHODS = ("point", "median", "mean", "min")
CONVERSIONS = ("auto", "tof-fit", "tof-local", "affine", "model")  # auto: tof-local for a metric head, else tof-fit
TOF_LOCAL_RATIO = (0.5, 2.0)  # tof-local: a ToF to map ratio beyond these is a beam on something else


@dataclass
class MetricDepth:
    metres: np.ndarray  # float32 (H, W)
    kind: str = "metric"
    conversion: str = "tof-fit"  # "tof-fit" | "affine" | "model" | "ground-truth"
    scale: float = 1.0  # tof-fit: s of 1/z = s d + t; affine: metres per unit of (1 - n)
    offset: float = 0.0  # tof-fit: t (1/m); affine: metres at n = 1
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
    K: np.ndarray,
    width: int,
    height: int,
    fov_deg: float = 27.0,
    pitch_deg: float = 0.0,
    vfov_deg: float | None = None,
) -> tuple[float, float, float, float]:
    """Where a forward ToF beam of full angle fov_deg (across) and vfov_deg (up-down;
    fov_deg when None, a cone) falls in the image: a box around the beam's direction,
    which is ``pitch_deg`` above the optical axis for a camera tilted down by that
    much (the sensor's offset from the camera is neglected: at 0.3 m and beyond it
    is a few pixels). 27 degrees is the VL53L1X's field of view."""
    t = math.tan(math.radians(fov_deg) / 2)
    tv = math.tan(math.radians(fov_deg if vfov_deg is None else vfov_deg) / 2)
    hx, hy = K[0, 0] * t, K[1, 1] * tv
    cx = K[0, 2]
    cy = K[1, 2] - K[1, 1] * math.tan(math.radians(pitch_deg))
    return (
        max(cx - hx, 0.0),
        max(cy - hy, 0.0),
        min(cx + hx, float(width)),
        min(cy + hy, float(height)),
    )


def tof_camera_z(
    tof_m: float, offset_fwd_m: float = 0.0, offset_up_m: float = 0.0, pitch_deg: float = 0.0
) -> float:
    """The depth along the camera's optical axis of the point a forward ToF reads
    ``tof_m`` away: the ToF ray is horizontal from the sensor; the camera sits
    ``offset_fwd_m`` ahead of and ``offset_up_m`` above it, tilted down by pitch_deg."""
    p = math.radians(pitch_deg)
    return (float(tof_m) - offset_fwd_m) * math.cos(p) + offset_up_m * math.sin(p)


def beam_disparity(raw: np.ndarray, box: Sequence[float], percentile: float = 90.0) -> float | None:
    """The near end (``percentile`` of the disparity, larger = nearer) of the map
    inside the beam box: what a sensor that reports the nearest surface in its cone
    sees. None when the box holds no finite pixel."""
    H, W = raw.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    xa, ya = max(math.floor(x1), 0), max(math.floor(y1), 0)
    xb, yb = min(math.ceil(x2), W), min(math.ceil(y2), H)
    if xb <= xa or yb <= ya:
        return None
    R = np.asarray(raw[ya:yb, xa:xb], dtype=np.float64)
    R = R[np.isfinite(R)]
    if R.size == 0:
        return None
    return float(np.percentile(R, percentile))


def fit_scale_shift(
    d: Sequence[float],
    inv_z: Sequence[float],
    prior_shift: float = 0.0,
    min_spread: float = 0.15,
    tol: float = 0.08,
) -> tuple[float, float, np.ndarray] | None:
    """A robust ``1 / z = s d + t`` through (disparity, inverse depth) pairs.

    RANSAC over every pair of points (and every point with the prior shift) picks
    the line with the most pairs within ``tol`` relative error; least squares on
    those inliers then minimises the relative residuals ``(s d + t - 1/z) / (1/z)``.
    When the inliers' depths spread by less than ``min_spread`` (max/min - 1) they
    cannot separate scale from shift: the shift is held at ``prior_shift`` and the
    scale alone is fitted. Returns (s, t, inlier mask), or None with no pair or no
    line of positive scale."""
    d = np.asarray(d, dtype=np.float64)
    y = np.asarray(inv_z, dtype=np.float64)
    ok = np.isfinite(d) & np.isfinite(y) & (y > 0)
    d, y = d[ok], y[ok]
    n = len(d)
    if n == 0:
        return None
    cands: list[tuple[float, float]] = []
    for i in range(n):
        if abs(d[i]) > 1e-12:
            cands.append(((y[i] - prior_shift) / d[i], prior_shift))
        for j in range(i + 1, n):
            dd = d[j] - d[i]
            if abs(dd) > 1e-9 * max(abs(d[i]), abs(d[j]), 1e-12):
                s_ = (y[j] - y[i]) / dd
                cands.append((s_, y[i] - s_ * d[i]))
    best, best_key = None, None
    for s_, t_ in cands:
        if not s_ > 0:
            continue
        rel = np.abs(s_ * d + t_ - y) / y
        inl = rel < tol
        key = (int(inl.sum()), -float(np.minimum(rel, tol).sum()))
        if best_key is None or key > best_key:
            best, best_key = inl, key
    if best is None:
        return None
    di, yi = d[best], y[best]
    w = 1.0 / yi  # relative residuals
    spread = float(yi.max() / yi.min() - 1.0)
    if spread >= min_spread and np.ptp(di) > 0:
        A = np.stack([di * w, w], axis=1)
        (s_, t_), *_ = np.linalg.lstsq(A, yi * w, rcond=None)
    else:
        t_ = prior_shift
        a = di * w
        s_ = float(a @ ((yi - t_) * w) / (a @ a)) if a @ a > 0 else 0.0
    if not s_ > 0:
        return None
    mask = np.zeros(len(ok), dtype=bool)
    mask[np.flatnonzero(ok)[best]] = True
    return float(s_), float(t_), mask


def disparity_to_metres(
    raw: np.ndarray, scale: float, shift: float, min_m: float = 0.05, max_m: float = 20.0
) -> np.ndarray:
    """metres = 1 / (scale d + shift), clipped to [min_m, max_m]; a non-positive
    inverse depth (beyond infinity) is max_m."""
    inv = np.asarray(raw, dtype=np.float32) * np.float32(scale) + np.float32(shift)
    with np.errstate(divide="ignore", invalid="ignore"):
        metres = np.where(inv > 0, np.float32(1.0) / inv, np.float32(max_m))
    metres = np.nan_to_num(metres, nan=max_m, posinf=max_m, neginf=max_m)
    return np.clip(metres, min_m, max_m).astype(np.float32, copy=False)


class TofFit:
    """Scale and shift of the relative disparity, fitted to the front ToF over the
    last ``window`` frames (at most ``max_age_s`` old), robustly (``fit_scale_shift``).

    Per frame: ``add(raw, box, tof_z, t)`` with the model's raw map, the beam box
    and the ToF's depth along the camera axis (``tof_camera_z``; None when there is
    no reading), then ``convert(raw, t)``: a MetricDepth, or None while there is no
    fit yet (the caller falls back to the affine map). The previous fit's shift is
    the prior of the next one."""

    def __init__(
        self,
        window: int = 12,
        max_age_s: float = 5.0,
        percentile: float = 90.0,
        tol: float = 0.08,
        min_spread: float = 0.15,
        min_m: float = 0.05,
        max_m: float = 20.0,
    ):
        self.window, self.max_age_s, self.percentile = int(window), float(max_age_s), float(percentile)
        self.tol, self.min_spread, self.min_m, self.max_m = tol, min_spread, min_m, max_m
        self.pairs: list[tuple[float, float, float]] = []  # (t, disparity, 1/z)
        self.scale: float | None = None
        self.shift = 0.0
        self.inliers = 0
        self.fit_t: float | None = None

    def add(self, raw: np.ndarray, box: Sequence[float], tof_z: float | None, t: float) -> bool:
        """Add this frame's pair when there is a valid reading; refit. True when added."""
        self.pairs = [p for p in self.pairs if t - p[0] <= self.max_age_s]
        if tof_z is None or not math.isfinite(tof_z) or tof_z <= 0:
            return False
        dv = beam_disparity(raw, box, self.percentile)
        if dv is None:
            return False
        self.pairs.append((float(t), dv, 1.0 / float(tof_z)))
        self.pairs = self.pairs[-self.window:]
        fit = fit_scale_shift([p[1] for p in self.pairs], [p[2] for p in self.pairs],
                              prior_shift=self.shift, min_spread=self.min_spread, tol=self.tol)
        if fit is not None:
            self.scale, self.shift, mask = fit
            self.inliers = int(mask.sum())
            self.fit_t = float(t)
        return True

    def valid(self, t: float) -> bool:
        return self.scale is not None and self.fit_t is not None and t - self.fit_t <= self.max_age_s

    def convert(self, raw: np.ndarray, t: float) -> MetricDepth | None:
        if not self.valid(t):
            return None
        metres = disparity_to_metres(raw, self.scale, self.shift, self.min_m, self.max_m)
        return MetricDepth(metres, "metric", "tof-fit", float(self.scale), float(self.shift))

    def reset(self) -> None:
        self.pairs.clear()
        self.scale, self.shift, self.inliers, self.fit_t = None, 0.0, 0, None


def tof_local(metres: np.ndarray, box: Sequence[float] | None, tof_z: float | None, span: float,
              percentile: float = 90.0) -> MetricDepth:
    """A metric map rescaled by the front ToF near the beam's depth (the module's
    ``tof-local``): ratio ``r`` = ToF depth / the map's near end in the beam box,
    clipped to ``TOF_LOCAL_RATIO``, applied as ``r ** w`` with ``w`` 1 at the beam's
    depth falling linearly in log depth to 0 at ``span`` (> 1) times nearer or
    farther. ``MetricDepth.scale`` is ``r``. Without a reading or a beam in the map
    it is the network's own map (conversion ``model``), and ``note`` says why."""
    if span <= 1.0:
        raise ValueError(f"depth.tof_local_span {span}: must be above 1 (2.5 by default)")
    m = np.asarray(metres, dtype=np.float32)
    reading = tof_z is not None and math.isfinite(tof_z) and tof_z > 0
    # the nearest surface in the beam, as the sensor reports
    near = beam_disparity(-m, box, percentile) if reading and box is not None else None
    if near is None or -near <= 0:
        note = "no valid front ToF reading" if not reading else "no beam in the image"
        return MetricDepth(m, "metric", "model", 1.0, 0.0, note)
    beam_m = -near
    r = float(min(max(tof_z / beam_m, TOF_LOCAL_RATIO[0]), TOF_LOCAL_RATIO[1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.clip(1.0 - np.abs(np.log(np.maximum(m, 1e-3) / beam_m)) / math.log(span), 0.0, 1.0)
    out = (m * np.exp(w * math.log(r))).astype(np.float32, copy=False)
    return MetricDepth(out, "metric", "tof-local", r, 0.0)


def affine(normalised: np.ndarray, scale: float, offset: float) -> MetricDepth:
    """metres = scale (1 - n) + offset: n = 1 (nearest) is offset metres away."""
    n = np.asarray(normalised, dtype=np.float32)
    metres = (np.float32(1.0) - n) * np.float32(scale) + np.float32(offset)
    return MetricDepth(
        metres.astype(np.float32, copy=False), "metric", "affine", float(scale), float(offset)
    )


def from_model(metres: np.ndarray, min_m: float = 0.05, max_m: float = 20.0) -> MetricDepth:
    """A metric model's own metres, clipped to [min_m, max_m] (non-finite: max_m)."""
    m = np.nan_to_num(np.asarray(metres, dtype=np.float32), nan=max_m, posinf=max_m, neginf=max_m)
    return MetricDepth(np.clip(m, min_m, max_m).astype(np.float32, copy=False), "metric", "model", 1.0, 0.0)


class Converter:
    """A depth network's raw output to metres, as the config's ``depth`` section says.

    ``metric`` is True for a model with a metric head (its raw output is metres),
    False for a relative one (disparity up to scale and shift), None until the
    model is loaded (``set_metric``). ``convert`` takes
    the raw map, the ToF beam box in it, the ToF depth along the camera axis
    (None without a reading) and the frame's time; ``disp``, when the caller has
    it already, is ``disparity(raw)``."""

    def __init__(self, dcfg: dict, metric: bool | None = None):
        if dcfg["conversion"] not in CONVERSIONS:
            raise ValueError(f"depth.conversion {dcfg['conversion']!r}: use one of {', '.join(CONVERSIONS)}")
        self.configured = str(dcfg["conversion"])
        self.conversion = "tof-fit" if self.configured == "auto" else self.configured
        self.local_span = float(dcfg["tof_local_span"])
        if self.local_span <= 1.0:
            raise ValueError(f"depth.tof_local_span {self.local_span}: must be above 1 (2.5 by default)")
        self.affine_scale, self.affine_offset = float(dcfg["affine_scale"]), float(dcfg["affine_offset"])
        self.fit = TofFit(int(dcfg["tof_window"]), float(dcfg["tof_window_s"]), float(dcfg["tof_percentile"]))
        self.metric = False
        if metric is not None:
            self.set_metric(metric)

    def set_metric(self, metric: bool) -> None:
        if self.configured == "auto":
            self.conversion = "tof-local" if metric else "tof-fit"
        if self.conversion in ("model", "tof-local") and not metric:
            raise ValueError(f"depth.conversion {self.conversion} needs a metric depth model (depth_estimation_type: "
                             "metric in its config.json); use tof-fit or affine for a relative one")
        self.metric = bool(metric)
        self.fit.reset()

    def disparity(self, raw: np.ndarray) -> np.ndarray:
        """What the fit and the display work on: larger = nearer."""
        if not self.metric:
            return raw
        with np.errstate(divide="ignore"):
            return np.float32(1.0) / np.maximum(np.asarray(raw, dtype=np.float32), np.float32(1e-3))

    def convert(self, raw: np.ndarray, box: Sequence[float] | None, tof_z: float | None, t: float,
                disp: np.ndarray | None = None) -> MetricDepth:
        if self.conversion == "model":
            return from_model(raw, self.fit.min_m, self.fit.max_m)
        if self.conversion == "tof-local":
            return tof_local(from_model(raw, self.fit.min_m, self.fit.max_m).metres, box, tof_z,
                             self.local_span, self.fit.percentile)
        disp = self.disparity(raw) if disp is None else disp
        if self.conversion == "affine":
            return affine(normalise(disp), self.affine_scale, self.affine_offset)
        if box is not None:
            self.fit.add(disp, box, tof_z, t)
        md = self.fit.convert(disp, t)
        if md is None:
            md = (from_model(raw, self.fit.min_m, self.fit.max_m) if self.metric
                  else affine(normalise(disp), self.affine_scale, self.affine_offset))
            md.note = "no valid front ToF reading" if tof_z is None else "the ToF pairs fit no positive scale"
        return md


def from_ground_truth(metres: np.ndarray) -> MetricDepth:
    """A map already in metres (the simulator's depth buffer)."""
    return MetricDepth(np.asarray(metres, dtype=np.float32), "metric", "ground-truth", 1.0, 0.0)
