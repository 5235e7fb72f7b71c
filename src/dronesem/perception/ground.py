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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Classes that lie flat on the floor: the ray through the box's centre, not its
# bottom edge (the pad's near rim), meets the floor at the pad's centre.
FLAT_CLASSES = frozenset({"landing_pad"})
# The depth map may put an object this much nearer than its floor contact before
# the contact is distrusted: the trained network runs ~30 % short on objects, and
# 0.3 kept the most right contacts on the held-out renders (the pad left out, mean error
# 0.46 m at 0.5 and 0.37 m at 0.3).
DEFAULT_MIN_RATIO = 0.3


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
