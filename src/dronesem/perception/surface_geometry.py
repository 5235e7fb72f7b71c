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
  that begins right above a floor pixel takes that contact's range;
- a wall whose contact is hidden (above furniture, or below the image) is put on
  the line the wall beside it draws on the floor plan (:func:`_extend_walls`);
- a wall or a piece of furniture that runs into the image's bottom edge stands
  nearer than the floor seen at that edge would be: its depth is cut to that
  bound (never pushed out).

A furniture top seen from above is not upright; it is put at its front's
contact, nearer than it is (the safe side).

The per-pixel labels come from a small segmentation network
(perception/surface_net.py) or, in ``dronesem eval perception --surface truth``,
from the renderer (the bound of the method).
"""

from __future__ import annotations

import math
import warnings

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


# A wall's contact hidden (by furniture, or below the image) is taken from the line
# the wall beside it draws on the floor plan: up to LINE_POINTS vertical lines of
# it, as long as they are straight to LINE_TOL_M + LINE_TOL_REL of their range; a
# line read at a grazing angle (|cos| under LINE_MIN_COS) is not extrapolated, and
# a range that is not within NET_RATIO of the network's own is refused (a corner or
# a door between them). A run at the image's bottom edge, right in front of the
# camera, is not put more than BOTTOM_NET_MAX times farther than the network reads
# it: there the network is rescaled to the front ToF, and the shield reads that
# range (a wall read too far ahead is a collision; too near, a detour). Chosen on
# the generated val houses (README "Walls along their line").
LINE_POINTS = 25
LINE_TOL_M, LINE_TOL_REL = 0.03, 0.01
LINE_MIN_COS = 0.05
NET_RATIO = (0.5, 1.5)
BOTTOM_NET_MAX = 1.2


def _side_lines(pts: np.ndarray, chain: np.ndarray, reverse: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each of the floor-plan points ``pts`` (k x 2, in column order) the line
    through it and the points before it (``reverse``: after it) of its chain, as many
    as stay straight: unit normals (k x 2), offsets (k) and the points used (k)."""
    if reverse:
        n_, d_, c_ = _side_lines(pts[::-1], chain[::-1], False)
        return n_[::-1], d_[::-1], c_[::-1]
    k = len(pts)
    zero = np.zeros((1, 2))
    cs = np.concatenate([zero, np.cumsum(pts, 0)])  # prefix sums: windows in O(1)
    cq = np.concatenate([np.zeros((1, 3)), np.cumsum(np.stack([pts[:, 0] ** 2, pts[:, 0] * pts[:, 1],
                                                                pts[:, 1] ** 2], 1), 0)])
    chain_start = np.maximum.accumulate(np.where(np.r_[True, chain[1:] != chain[:-1]], np.arange(k), 0))
    i = np.arange(k)[:, None]
    n = np.arange(2, LINE_POINTS + 1)[None, :]
    lo = i - n + 1  # windows [lo, i]
    inside = lo >= chain_start[:, None]
    lo_c = np.maximum(lo, 0)
    m = (cs[i + 1] - cs[lo_c]) / n[..., None]
    q = (cq[i + 1] - cq[lo_c]) / n[..., None]
    sxx, sxy, syy = q[..., 0] - m[..., 0] ** 2, q[..., 1] - m[..., 0] * m[..., 1], q[..., 2] - m[..., 1] ** 2
    half_tr, det = (sxx + syy) / 2, sxx * syy - sxy**2
    lam = half_tr - np.sqrt(np.maximum(half_tr**2 - det, 0.0))  # the smallest variance: across the line
    tol = LINE_TOL_M + LINE_TOL_REL * np.hypot(m[..., 0], m[..., 1])
    ok = np.cumprod(inside & (np.sqrt(np.maximum(lam, 0.0)) <= tol), axis=1).astype(bool)
    used = ok.sum(1)
    best = np.maximum(used - 1, 0)
    r = np.arange(k)
    mx, my = m[r, best, 0], m[r, best, 1]
    bxx, bxy, byy, bl = sxx[r, best], sxy[r, best], syy[r, best], lam[r, best]
    # the normal: the eigenvector of the smallest eigenvalue, (sxy, lam - sxx) or (lam - syy, sxy)
    a = np.stack([bxy, bl - bxx], 1)
    b = np.stack([bl - byy, bxy], 1)
    nv = np.where((np.hypot(a[:, 0], a[:, 1]) >= np.hypot(b[:, 0], b[:, 1]))[:, None], a, b)
    norm = np.hypot(nv[:, 0], nv[:, 1])
    nv = np.where(norm[:, None] > 1e-12, nv / np.maximum(norm, 1e-12)[:, None], np.nan)
    return nv, nv[:, 0] * mx + nv[:, 1] * my, np.where(used > 0, used + 1, 0)


def _extend_walls(z: np.ndarray, up: np.ndarray, start: np.ndarray, bottom_range: np.ndarray,
                  hz: np.ndarray, net: np.ndarray, azimuth: np.ndarray) -> int:
    """Give the topmost wall run of each vertical line whose contact is hidden the
    range the wall's line beside it says, in place in ``z`` (the vertical-line grid,
    bottom row first, nan where unplaced); the pixels given.

    Seen from above, a flat wall is a line on the floor plan, and each vertical line
    of the grid one bearing (``azimuth``: its horizontal direction, per column). The
    runs placed by their contact are points of that plan; the nearest straight
    stretch of them on each side of a hidden run, in the same wall region (the runs
    of neighbouring columns overlap in height), is extended to its bearing. Inside a
    room the nearer of the two is the wall seen (a corner). A run that starts at the
    image's bottom edge must be nearer than the floor seen there, and not much
    farther than the network reads it; any range far from the network's is refused."""
    h, w = up.shape
    wall = up == WALL
    has = wall.any(0)
    if not has.any():
        return 0
    cols = np.arange(w)
    top = np.where(has, h - 1 - np.argmax(wall[::-1], axis=0), 0)
    first = np.where(has, start[top, cols], 0)
    with np.errstate(invalid="ignore"):
        r_top = z[top, cols] * hz[top, cols]
    known = has & np.isfinite(r_top)
    hidden = has & ~known
    if not known.any() or not hidden.any():
        return 0
    link = has[1:] & has[:-1] & (np.minimum(top[1:], top[:-1]) >= np.maximum(first[1:], first[:-1]))
    chain = np.cumsum(np.r_[True, ~link])
    e = azimuth / np.hypot(azimuth[:, 0], azimuth[:, 1])[:, None]
    kc = cols[known]
    pts = r_top[known][:, None] * e[known]
    rng = []
    for reverse in (False, True):
        nv, d, used = _side_lines(pts, chain[known], reverse)
        # the nearest known column on this side of each column, by its index among the known
        idx = np.searchsorted(kc, cols, side="left") - (0 if reverse else 1)
        idx_c = np.clip(idx, 0, len(kc) - 1)
        same = (idx >= 0) & (idx < len(kc)) & (chain[kc[idx_c]] == chain) & (used[idx_c] >= 2)
        cos = np.einsum("ij,ij->i", nv[idx_c], e)
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.where(same & (np.abs(cos) >= LINE_MIN_COS), d[idx_c] / cos, np.nan)
        rng.append(np.where(r > 0.05, r, np.nan))
    with np.errstate(invalid="ignore"):
        r = np.fmin(rng[0], rng[1])  # the nearer: a corner seen from inside the room
    rows = np.arange(h)[:, None]
    run = (rows >= first[None, :]) & (rows <= top[None, :])
    r_net = np.full(w, np.nan)
    ask = hidden & np.isfinite(r)
    if ask.any():
        with warnings.catch_warnings():  # a run the network gives nothing on: no check
            warnings.simplefilter("ignore", RuntimeWarning)
            r_net[ask] = np.nanmedian(np.where(run[:, ask], net[:, ask] * hz[:, ask], np.nan), axis=0)
    with np.errstate(invalid="ignore"):
        ok = ask.copy()
        ok &= ~((first == 0) & np.isfinite(bottom_range) & (r > bottom_range * 1.02))
        farthest = np.where(first == 0, BOTTOM_NET_MAX, NET_RATIO[1])
        ok &= ~np.isfinite(r_net) | ((r >= NET_RATIO[0] * r_net) & (r <= farthest * r_net))
    fill = run & ok[None, :]
    z[fill] = (np.broadcast_to(r[None, :], (h, w)) / hz)[fill]
    return int(fill.sum())


def floor_and_walls(metres: np.ndarray, surface: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                    view: FloorView, upright: bool = True, max_m: float = 8.0,
                    extend: bool = True) -> tuple[np.ndarray, dict]:
    """The map with floor pixels on the floor plane and (``upright``) wall and object
    pixels at their floor contact's range, and (``extend``) walls whose contact is
    hidden on the line of the wall beside them (:func:`_extend_walls`); and the share
    of the pixels put each way.
    ``surface`` holds the SURFACES index of every pixel of ``metres`` (same shape)."""
    if surface.shape != metres.shape:
        raise ValueError(f"surface map {surface.shape} does not match the depth map {metres.shape}")
    h, w = metres.shape
    out = metres.astype(np.float32, copy=True)
    floor_rows = floor_depth_rows(h, fy, cy, view)  # inf at and above the horizon
    # the pad is a mat on the floor: the floor plane too
    floor = ((surface == FLOOR) | (surface == PAD)) & np.isfinite(floor_rows)[:, None] & (floor_rows <= max_m)[:, None]
    out[floor] = np.broadcast_to(floor_rows[:, None], (h, w))[floor]
    stats = {"floor": float(floor.mean()), "wall": 0.0, "object": 0.0, "bounded": 0.0, "extended": 0.0}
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
        # A wall or furniture run that starts at the bottom edge stands nearer than the floor seen there.
        bottom = stands & (start == 0) & np.isfinite(floor_range[0])[None, :]
        zb = np.where(bottom, floor_range[0][None, :] / hz_up, np.nan).astype(np.float32)[::-1]
    extended = 0
    if extend:
        net = metres if rect is None else _remap(metres, u_of, nan=True)
        azimuth = np.stack([(u_of[-1] - cx) / fx, np.broadcast_to(forward[-1], (w,))], axis=1)
        extended = _extend_walls(z[::-1], up, start, floor_range[0], hz_up, net[::-1], azimuth)
    if rect is not None:
        z, zb = _remap(z, j_of, nan=True), _remap(zb, j_of, nan=True)
    placed = upright_img & np.isfinite(z)
    out[placed] = z[placed]
    bounded = upright_img & ~placed & np.isfinite(zb) & (out > zb)
    out[bounded] = zb[bounded]
    stats.update(wall=float((placed & (surface == WALL)).mean()), object=float((placed & (surface == OBJECT)).mean()),
                 bounded=float(bounded.mean()), extended=extended / float(h * w))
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
