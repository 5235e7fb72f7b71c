"""Where a detection stands on the floor: its distance from the bottom edge of its box.

An object standing on the floor touches it along the bottom edge of its box.
The ray through that edge's centre meets the floor at a depth that follows
from the camera's height above the floor and its tilt alone, with no depth
map: z = H / (y_n cos(phi) + sin(phi)), y_n = (v - c_y) / f_y, phi the
camera's downward tilt. On the held-out renders this places objects much
closer to their true distance than the region depth of the trained depth
network, which puts them about 0.5 m too near (README "Evaluation:
perception", object distances).

A flat object (the landing pad) is placed where the ray through its box's
centre meets the floor: its own centre.

It cannot be used when the bottom edge is cut by the image's lower border
(the contact is out of view), when the ray does not go down enough to meet the
floor within ``max_m``, or when the object is not on the floor. The last is
caught by :func:`fuse`: an object on a table or a shelf has its bottom edge
higher in the image, so the floor behind it comes out much farther than the
depth map says; then the depth map is kept.

The same plane bounds a depth map (:func:`clamp_to_floor`): below the horizon
nothing along a pixel's ray lies beyond the floor, so a network's depth
farther than the floor's at that row is cut to it. Only ever nearer: a hole in
the floor (a stairwell) would be seen as floor, the safe side.

The camera's height over the floor comes from the down ToF
(:class:`FloorWindow`), for the detector and the depth process alike.
"""

from __future__ import annotations

import math
import collections
from dataclasses import dataclass

import numpy as np

from ..link import codec

# Classes that lie flat on the floor: the ray through the box's centre, not its
# bottom edge (the pad's near rim), meets the floor at the pad's centre.
FLAT_CLASSES = frozenset({"landing_pad"})
# The depth map may put an object this much nearer than its floor contact before
# the contact is distrusted: the trained network runs ~30 % short on objects, and
# 0.3 kept the most right contacts on the held-out renders (the pad left out, mean error
# 0.46 m at 0.5 and 0.37 m at 0.3).
DEFAULT_MIN_RATIO = 0.3


# A down reading this much shorter than the window's longest is furniture under the
# drone, not the drone coming down: the longest stands for the floor then. Closer
# readings are the drone's own climbs and descents, followed at once (the longest
# of a window read the floor plane 7 cm too far, the newest 2 cm, on the held-out
# flights, which climb and descend 2 cm a frame).
FURNITURE_DIP_M = 0.1

# detector.ground_contact: auto places by the floor with a depth network's map, not on
# the simulator's exact map (the paper's region depth is right there).
MODES = ("auto", "always", "never")


def applies(mode: str, network_depth: bool) -> bool:
    """Whether boxes are placed by their floor contact under ``detector.ground_contact``."""
    return mode == "always" or (mode == "auto" and network_depth)


@dataclass(frozen=True)
class FloorView:
    """The camera's height above the floor (m) and its downward tilt (rad) for one frame."""

    height_m: float
    down_rad: float


class FloorWindow:
    """The down ToF readings of the last moments, for the camera's height over the
    floor at a frame's capture (:meth:`height_m`): the newest reading, or the
    longest within ``window_s`` before it when the newest is furniture
    (``camera.floor_window_s``; the floor is the farthest thing below, so a moment
    over a chair or a bed does not bring it up), plus the camera's height over the
    sensor (``camera.height_over_down_tof_m``)."""

    def __init__(self, window_s: float, max_age_s: float, camera_over_tof_m: float, keep: int = 512):
        self.window_s, self.max_age_s, self.camera_over_tof_m = window_s, max_age_s, camera_over_tof_m
        self._downs: collections.deque[tuple[float | None, int | None]] = collections.deque(maxlen=keep)

    @classmethod
    def from_config(cls, config: dict) -> "FloorWindow":
        cam = config["camera"]
        return cls(float(cam["floor_window_s"]), float(config["depth"]["tof_max_age_s"]),
                   float(cam["height_over_down_tof_m"]))

    def add(self, stamp: float | None, down_mm: int | None) -> None:
        self._downs.append((stamp, down_mm))

    def add_sensors(self, messages) -> None:
        """Every sensors message of an update (a SubMaster's ``msgs`` for the topic)."""
        for m in messages:
            self.add(m.src_stamp, m.tof_mm.down)

    def height_m(self, t: float | None) -> float | None:
        """The camera's height (m) over the floor at time ``t`` (None: any time), or
        None with no reading near it, or only ones too close to mean anything: the
        newest reading, unless it is FURNITURE_DIP_M or more shorter than the
        window's longest (something under the drone), then the longest."""
        lo, hi = (None, None) if t is None else (t - self.window_s - self.max_age_s, t + self.max_age_s)
        downs = [d for ts, d in self._downs if d is not None and d >= codec.TOF_MIN_MM
                 and (lo is None or ts is None or lo <= ts <= hi)]
        if not downs:
            return None
        longest, newest = max(downs), downs[-1]
        mm = newest if newest > longest - FURNITURE_DIP_M * 1000.0 else longest
        return mm / 1000.0 + self.camera_over_tof_m


def floor_depth_rows(height_px: int, fy: float, cy: float, view: FloorView) -> np.ndarray:
    """The depth (m, along the camera axis) at which each image row's rays meet the
    floor; inf for the rows at and above the horizon."""
    yn = (np.arange(height_px, dtype=np.float64) - cy) / fy
    down = yn * math.cos(view.down_rad) + math.sin(view.down_rad)
    with np.errstate(divide="ignore"):
        return np.where(down > 1e-6, view.height_m / np.maximum(down, 1e-6), np.inf)


def clamp_to_floor(metres: np.ndarray, fy: float, cy: float, view: FloorView) -> tuple[np.ndarray, float]:
    """The map with every depth beyond the floor's at its row cut to the floor's, and
    the share of pixels cut (a pinhole camera tilted about its x axis only: the
    floor's depth along the axis is the same across a row)."""
    rows = floor_depth_rows(metres.shape[0], fy, cy, view).astype(np.float32)[:, None]
    cut = metres > rows
    share = float(cut.mean()) if cut.size else 0.0
    return (np.where(cut, rows, metres).astype(metres.dtype, copy=False) if share else metres), share


def clamp_at_height(metres: np.ndarray, fy: float, cy: float, height_m: float | None,
                    pitch_deg: float) -> tuple[np.ndarray, float | None]:
    """:func:`clamp_to_floor` for a camera ``height_m`` above the floor, tilted down
    by ``pitch_deg``; the map as it is (and no share) while the height is unknown.
    The depth process and ``eval perception`` bound their maps through it."""
    if height_m is None:
        return metres, None
    return clamp_to_floor(metres, fy, cy, FloorView(height_m, math.radians(pitch_deg)))


def contact_depth_m(bbox, fy: float, cy: float, image_h: float, view: FloorView,
                    bottom_margin_px: float = 2.0, max_m: float = 8.0, flat: bool = False) -> float:
    """The camera-frame depth (m) where the box's bottom edge meets the floor (``flat``:
    where the ray through its centre does), or nan."""
    y2 = float(bbox[3])
    if y2 >= image_h - bottom_margin_px or view.height_m <= 0:
        return math.nan
    row = (float(bbox[1]) + y2) / 2.0 if flat else y2
    yn = (row - cy) / fy
    down = yn * math.cos(view.down_rad) + math.sin(view.down_rad)  # the ray's downward component
    if down <= 0:
        return math.nan
    z = view.height_m / down
    return z if z <= max_m else math.nan


def fuse(region_z: float, contact_z: float, min_ratio: float) -> tuple[float, str]:
    """The depth to place a box at, and where it came from ("floor" or "region").

    The contact depth is taken unless the depth map puts the object nearer than
    ``min_ratio`` of it (the object is not on the floor: it stands on
    something, or its bottom is hidden behind a nearer object)."""
    if not math.isfinite(contact_z) or contact_z <= 0:
        return region_z, "region"
    if math.isfinite(region_z) and region_z > 0 and region_z < min_ratio * contact_z:
        return region_z, "region"
    return contact_z, "floor"


def fuse_boxes(bboxes: np.ndarray | list, class_names: list[str], region_z: list[float], fy: float, cy: float,
               image_h: float, view: FloorView | None, min_ratio: float) -> tuple[list[float], list[str]]:
    """:func:`fuse` for every box of a frame; without a view, the region depths as they are."""
    if view is None:
        return list(region_z), ["region"] * len(region_z)
    zs, srcs = [], []
    for b, name, zr in zip(bboxes, class_names, region_z):
        zc = contact_depth_m(b, fy, cy, image_h, view, flat=name in FLAT_CLASSES)
        z, src = fuse(zr, zc, min_ratio)
        zs.append(z)
        srcs.append(src)
    return zs, srcs
