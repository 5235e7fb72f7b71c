"""The drone's corridor ahead, in the metric depth map (docs/architecture.md §8).

The front ToF reports the nearest surface in a 25–27° cone: 0.3 m ahead that cone
is 14 cm across, less than half the frame's 32 cm. A door jamb or the end of a
wall a little to one side of the heading lies in none of the six beams until the
frame meets it (most collisions in the simulator's flights: the drone flying
straight on, every beam clear). The camera sees 75° across, so the depth map
holds what the beams miss.

:func:`nearest` is the distance to what the frame would meet flying straight on,
and its side: the map's points inside a box as wide and as tall as
``shield.corridor_width_mm`` and ``shield.corridor_height_mm`` around the camera's
axis (level: the camera's downward tilt taken out), the nearest few of them. The
depth process publishes it with each metric map (``Depth.ahead_mm``,
``ahead_right_mm``); the shield slows a decision's forward speed by it as by the
front ToF, and the rule policy slides away from a jamb it shows.
"""

from __future__ import annotations

import math

import numpy as np


def level_points(metres: np.ndarray, fx: float, fy: float, cx: float, cy: float, pitch_deg: float,
                 stride: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, down) in m of the map's valid points, level from the camera
    (its downward tilt taken out); every ``stride``-th pixel each way."""
    z = np.asarray(metres[::stride, ::stride], dtype=np.float32)
    v = (np.arange(0, metres.shape[0], stride, dtype=np.float32)[:, None] - cy) / fy
    u = (np.arange(0, metres.shape[1], stride, dtype=np.float32)[None, :] - cx) / fx
    p = math.radians(pitch_deg)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
        zv = z[valid]
        uv = np.broadcast_to(u, z.shape)[valid]
        vv = np.broadcast_to(v, z.shape)[valid]
        return zv * (math.cos(p) - vv * math.sin(p)), uv * zv, zv * (math.sin(p) + vv * math.cos(p))


def level_point(x: float, y: float, z: float, pitch_rad: float) -> tuple[float, float, float]:
    """(forward, right, down) in m of one camera-frame point (x right, y down, z
    ahead), level from a camera tilted down by ``pitch_rad``: the scalar of
    :func:`level_points`, for a detection's 3D box centre."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return z * c - y * s, x, z * s + y * c


def nearest_in(points: tuple[np.ndarray, np.ndarray, np.ndarray], width_m: float, height_m: float,
               bearing_deg: float = 0.0, share: float = 0.02,
               min_points: int = 6) -> tuple[float, float] | None:
    """(along, across) in m of the nearest surface in a corridor of ``width_m`` ×
    ``height_m`` from the camera along ``bearing_deg`` (level, + right), of
    :func:`level_points`. The nearest ``share`` of the corridor's points (at least
    ``min_points``) decides, so one stray pixel does not stop the drone and a thin
    jamb still does. None when too few points lie inside (very near, the
    corridor's edges leave the view)."""
    if width_m <= 0 or height_m <= 0:
        return None
    forward, right, down = points
    b = math.radians(bearing_deg)
    along = forward * math.cos(b) + right * math.sin(b)
    across = right * math.cos(b) - forward * math.sin(b)
    inside = (np.abs(across) <= width_m / 2) & (np.abs(down) <= height_m / 2) & (along > 0)
    ahead, side = along[inside], across[inside]
    if ahead.size < min_points:
        return None
    k = max(min_points, int(math.ceil(share * ahead.size)))
    near = np.argpartition(ahead, k - 1)[:k]
    return float(ahead[near].max()), float(np.median(side[near]))


def nearest(metres: np.ndarray, fx: float, fy: float, cx: float, cy: float, pitch_deg: float,
            width_m: float, height_m: float, share: float = 0.02, min_points: int = 6,
            stride: int = 2) -> tuple[float, float] | None:
    """(forward, right) in m of the nearest surface in the corridor ahead: forward
    level from the camera, right the median across of those nearest points, signed
    (+ right of the axis: which side of the frame would meet it). None when the map
    shows nothing inside the corridor. ``metres`` holds depth along the camera's
    axis; intrinsics in the map's own pixels."""
    if width_m <= 0 or height_m <= 0 or metres.ndim != 2:
        return None
    pts = level_points(metres, fx, fy, cx, cy, pitch_deg, stride)
    return nearest_in(pts, width_m, height_m, 0.0, share, min_points)


def half_view_deg(width_px: int, fx: float, cx: float) -> float:
    """Half the map's horizontal view (the wider side of the principal point), degrees."""
    return math.degrees(math.atan2(max(cx, width_px - cx), fx))


def profile_bearings_deg(count: int, step_deg: float) -> list[float]:
    """The bearings of a profile's ``count`` entries: ``k * step_deg``, k from -n to n."""
    n = (count - 1) // 2
    return [(i - n) * step_deg for i in range(count)]


def profile_in(points: tuple[np.ndarray, np.ndarray, np.ndarray], half_deg: float, width_m: float,
               height_m: float, step_deg: float) -> list[float | None]:
    """:func:`profile` on the :func:`level_points` of a map whose half view is ``half_deg``."""
    if step_deg <= 0 or width_m <= 0 or height_m <= 0:
        return []
    out: list[float | None] = []
    for b in profile_bearings_deg(2 * int(half_deg // step_deg) + 1, step_deg):
        m = nearest_in(points, width_m, height_m, b)
        out.append(None if m is None else m[0])
    return out


def profile(metres: np.ndarray, fx: float, fy: float, cx: float, cy: float, pitch_deg: float,
            width_m: float, height_m: float, step_deg: float, stride: int = 2) -> list[float | None]:
    """The free distance (m) along each bearing ``k * step_deg`` across the view
    (k from -n to n, n as many steps as the half view holds): how far the frame
    could fly straight that way, turned to face it, before meeting a surface.
    None where nothing is seen inside that corridor. The pad approach checks its
    line with it (decide/pad_approach.py)."""
    if step_deg <= 0 or width_m <= 0 or height_m <= 0 or metres.ndim != 2:
        return []
    pts = level_points(metres, fx, fy, cx, cy, pitch_deg, stride)
    return profile_in(pts, half_view_deg(metres.shape[1], fx, cx), width_m, height_m, step_deg)


def free_along_mm(free_mm: list[int | None], step_deg: float, bearing_deg: float) -> int | None:
    """The free distance (mm) toward ``bearing_deg`` of a published profile
    (``Depth.free_mm``): the nearer of the two bearings around it, so an edge
    between them counts. None outside the profile or where it saw nothing."""
    if not free_mm or step_deg <= 0:
        return None
    x = (bearing_deg - profile_bearings_deg(len(free_mm), step_deg)[0]) / step_deg
    if x < 0 or x > len(free_mm) - 1:
        return None
    lo, hi = int(math.floor(x)), int(math.ceil(x))
    vals = [free_mm[i] for i in {lo, hi} if free_mm[i] is not None]
    return min(vals) if vals else None


def scan_in(points: tuple[np.ndarray, np.ndarray, np.ndarray], half_deg: float, height_m: float,
            step_deg: float, rank: int = 2) -> list[float | None]:
    """The map as a level range scan (ROS's depthimage_to_laserscan): per bearing bin
    ``step_deg`` wide (the profile's bearings, :func:`profile_bearings_deg`), the
    range (m, level from the camera) of the nearest surface within ``height_m``
    around the camera's level, the ``rank``-th nearest so one stray pixel is not a
    wall. None where the bin holds fewer points. The orchestrator keeps these
    points while they leave the view (decide/near_memory.py): a jamb beside the
    frame is out of the camera's view for its last 0.5 m."""
    if step_deg <= 0 or height_m <= 0:
        return []
    forward, right, down = points
    bearings = profile_bearings_deg(2 * int(half_deg // step_deg) + 1, step_deg)
    n = (len(bearings) - 1) // 2
    keep = (np.abs(down) <= height_m / 2) & (forward > 0)
    f, r = forward[keep], right[keep]
    rng = np.hypot(f, r)
    idx = np.rint(np.degrees(np.arctan2(r, f)) / step_deg).astype(np.int64) + n
    inside = (idx >= 0) & (idx < len(bearings))
    rng, idx = rng[inside], idx[inside]
    out: list[float | None] = [None] * len(bearings)
    if rng.size == 0:
        return out
    order = np.lexsort((rng, idx))
    idx_sorted, rng_sorted = idx[order], rng[order]
    starts = np.searchsorted(idx_sorted, np.arange(len(bearings)), side="left")
    ends = np.searchsorted(idx_sorted, np.arange(len(bearings)), side="right")
    for i in range(len(bearings)):
        if ends[i] - starts[i] >= rank:
            out[i] = float(rng_sorted[starts[i] + rank - 1])
    return out


JAMB_MARGIN_MM = 300  # the front beam must see this much farther than the corridor for a jamb


def jamb_beside(ahead: tuple[int, int] | None, front_mm: float | None, within_mm: float) -> bool:
    """Whether the corridor's nearest surface (``ahead``: adjusted mm, right mm) is a
    jamb beside the front beam: nearer than ``within_mm`` while the beam (adjusted,
    None: nothing in range) sees JAMB_MARGIN_MM farther. A wall ahead, square or at a
    slant, is about as near in both: that is no jamb."""
    return ahead is not None and ahead[0] < within_mm and (front_mm is None or ahead[0] < front_mm - JAMB_MARGIN_MM)


def corridor_mm(config: dict) -> tuple[float, float]:
    """(width, height) of the corridor from ``shield``; a width of 0 turns it off."""
    s = config["shield"]
    return float(s["corridor_width_mm"]), float(s["corridor_height_mm"])


def adjusted_ahead(depth, config: dict) -> tuple[int, int] | None:
    """(adjusted forward mm, right mm) of a ``Depth`` message's corridor, or None."""
    if depth is None or depth.ahead_mm is None:
        return None
    return adjusted_ahead_mm(depth.ahead_mm, config), int(depth.ahead_right_mm or 0)


def adjusted_ahead_mm(ahead_mm: int | None, config: dict) -> int | None:
    """``Depth.ahead_mm`` (from the camera) as the shield counts the front: from the
    front ToF (``depth.tof_offset_fwd_m`` behind the camera) less the front's offset,
    so it and the adjusted front reading compare directly."""
    if ahead_mm is None:
        return None
    from_tof = float(ahead_mm) + 1000.0 * float(config["depth"]["tof_offset_fwd_m"])
    return max(0, int(round(from_tof - float(config["shield"]["offsets_mm"]["front"]))))
