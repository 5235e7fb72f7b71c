"""Depth from what each pixel shows: the floor plane, and what stands upright on it.

The simulator's walls are flat colour: a depth network sees nothing on them but
their edges, and reads them worst (two thirds of its error, README "Where the
31 cm come from"). Their depth follows from geometry once it is known which
pixels are floor, wall or furniture:

- a floor pixel lies on the floor plane: its depth along the camera axis is
  ``H / (y_n cos(phi) + sin(phi))`` at its row (perception/ground.py), H the
  camera's height from the down ToF, phi its downward tilt;
- a wall or the face of a piece of furniture stands upright on the floor where
  it meets it, so its pixels have the horizontal range of that contact. Under a
  tilted camera the world's vertical lines are not image columns: they meet at
  the nadir, below the image, so the map is walked along those lines
  (:func:`_to_vertical_lines`). Along each, a run of wall (or of object) pixels
  that begins right above a floor pixel takes that contact's range; a wall seen
  above furniture, its contact hidden, keeps the network's depth;
- a wall that runs into the image's bottom edge stands nearer than the floor
  seen at that edge would be: its depth is cut to that bound (never pushed out).

A furniture top seen from above is not upright; it is put at its front's
contact, nearer than it is (the safe side).

The per-pixel labels come from a small segmentation network
(perception/surface_net.py) or, in ``dronesem eval perception --surface truth``,
from the renderer (the bound of the method).
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.dataset import SURFACES
from .ground import FloorView, floor_depth_rows

# The labels a surface map holds (sim/dataset.py, the one list).
FLOOR, WALL, OBJECT, PAD = (SURFACES.index(n) for n in ("floor", "wall", "object", "pad"))


def _to_vertical_lines(h: int, w: int, cx: float, cy: float, fy: float, down_rad: float):
    """For a camera tilted down, the world's vertical lines meet below the image, at
    the nadir (cx, cy + fy cot(phi)): the column index j of a "vertical-line" grid
    whose column j runs from pixel (j, last row) towards it. Returns, per grid cell,
    the image column it samples (``u_of``), and per image pixel its grid column
    (``j_of``); None when the camera is level enough for columns to be vertical."""
    if down_rad < 1e-3:
        return None
    vn = cy + fy / math.tan(down_rad)
    ref = h - 1.0
    v = np.arange(h, dtype=np.float64)[:, None]
    cols = np.arange(w, dtype=np.float64)[None, :]
    u_of = cx + (cols - cx) * (vn - v) / (vn - ref)
    j_of = cx + (cols - cx) * (vn - ref) / (vn - v)
    return u_of, j_of


def _remap(a: np.ndarray, cols: np.ndarray, nan: bool = False) -> np.ndarray:
    """``a`` sampled at (row, cols[row, k]) by the nearest pixel; outside: 0 (nan)."""
    import cv2

    h, w = a.shape
    rows = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    src = a.astype(np.float32)
    fill = float("nan") if nan else 0.0
    return cv2.remap(src, cols.astype(np.float32), rows.astype(np.float32), cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=fill)


def floor_and_walls(metres: np.ndarray, surface: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                    view: FloorView, upright: bool = True, max_m: float = 8.0) -> tuple[np.ndarray, dict]:
    """The map with floor pixels on the floor plane and (``upright``) wall and object
    pixels at their floor contact's range; and the share of the pixels put each way.
    ``surface`` holds the SURFACES index of every pixel of ``metres`` (same shape)."""
    if surface.shape != metres.shape:
        raise ValueError(f"surface map {surface.shape} does not match the depth map {metres.shape}")
    h, w = metres.shape
    out = metres.astype(np.float32, copy=True)
    floor_rows = floor_depth_rows(h, fy, cy, view)  # inf at and above the horizon
    # the pad is a mat on the floor: the floor plane too
    floor = ((surface == FLOOR) | (surface == PAD)) & np.isfinite(floor_rows)[:, None] & (floor_rows <= max_m)[:, None]
    out[floor] = np.broadcast_to(floor_rows[:, None], (h, w))[floor]
    stats = {"floor": float(floor.mean()), "wall": 0.0, "object": 0.0, "bounded": 0.0}
    if not upright:
        return out, stats
    upright_img = (surface == WALL) | (surface == OBJECT)
    lab = np.where(floor, FLOOR, np.where(upright_img, surface, 0)).astype(np.uint8)
    rect = _to_vertical_lines(h, w, cx, cy, fy, view.down_rad)
    if rect is None:  # a level camera: image columns are vertical lines already
        u_of = np.broadcast_to(np.arange(w, dtype=np.float64)[None, :], (h, w))
    else:
        u_of, j_of = rect
        lab = _remap(lab, u_of).astype(np.uint8)
    # The horizontal length of each grid cell's ray per metre of depth along the axis.
    forward = math.cos(view.down_rad) - (np.arange(h)[:, None] - cy) / fy * math.sin(view.down_rad)
    hz = np.sqrt(forward**2 + ((u_of - cx) / fx) ** 2)
    # Walk each grid column up from the bottom (row 0 of the flipped arrays): a pixel's
    # run of one label starts at ``start``; it stands on a contact when the pixel just
    # below that start is floor, and takes that floor pixel's horizontal range.
    up = lab[::-1]
    rows = np.arange(h)[:, None]
    changes = np.ones((h, w), bool)
    changes[1:] = up[1:] != up[:-1]
    start = np.maximum.accumulate(np.where(changes, rows, 0), axis=0)
    under = np.maximum(start - 1, 0)
    cols = np.arange(w)[None, :]
    floor_range = (floor_rows[:, None] * hz)[::-1]  # flipped too
    stands = (up == WALL) | (up == OBJECT)
    on_floor = stands & (start > 0) & (up[under, cols] == FLOOR)
    hz_up = hz[::-1]
    with np.errstate(invalid="ignore"):
        z = np.where(on_floor, floor_range[under, cols] / hz_up, np.nan).astype(np.float32)[::-1]
        # A wall run that starts at the bottom edge stands nearer than the floor seen there.
        bottom = (up == WALL) & (start == 0) & np.isfinite(floor_range[0])[None, :]
        zb = np.where(bottom, floor_range[0][None, :] / hz_up, np.nan).astype(np.float32)[::-1]
    if rect is not None:
        z, zb = _remap(z, j_of, nan=True), _remap(zb, j_of, nan=True)
    placed = upright_img & np.isfinite(z)
    out[placed] = z[placed]
    bounded = (surface == WALL) & ~placed & np.isfinite(zb) & (out > zb)
    out[bounded] = zb[bounded]
    stats.update(wall=float((placed & (surface == WALL)).mean()), object=float((placed & (surface == OBJECT)).mean()),
                 bounded=float(bounded.mean()))
    return out, stats


# depth.geometry: auto is upright with a depth network in mode sim (the surface
# network is trained on the simulator's renders), none elsewhere.
MODES = ("auto", "none", "floor", "upright")


def mode_for(configured: str, sim: bool) -> str:
    """The geometry ``depth.geometry`` asks for, ``auto`` resolved."""
    if configured not in MODES:
        raise ValueError(f"depth.geometry {configured!r}: use one of {', '.join(MODES)}")
    if configured == "auto":
        return "upright" if sim else "none"
    return configured


def apply(metres: np.ndarray, surface: np.ndarray, K, image_w: float, image_h: float,
          height_m: float | None, pitch_deg: float, mode: str) -> tuple[np.ndarray, dict | None]:
    """The depth process's and ``eval perception``'s one way to put a metric map's
    floor, walls and furniture where geometry says: ``K`` the camera at the image's size (the
    map may be smaller), the camera ``height_m`` over the floor from the down ToF.
    The map as it is, and no stats, with the mode none or the height unknown."""
    if mode == "none" or height_m is None:
        return metres, None
    h, w = metres.shape
    sx, sy = w / float(image_w or w), h / float(image_h or h)
    fx, fy = float(K[0][0]) * sx, float(K[1][1]) * sy
    cx, cy = float(K[0][2]) * sx, float(K[1][2]) * sy
    view = FloorView(float(height_m), math.radians(pitch_deg))
    return floor_and_walls(metres, surface, fx, fy, cx, cy, view, upright=mode == "upright")
