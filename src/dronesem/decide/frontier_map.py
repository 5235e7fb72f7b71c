"""Where the drone has looked, and the nearest place it has not (docs/architecture.md §8).

The rule policy follows walls with no memory of where it has been: in the
paper's house it circled the living room for minutes, passing the hall's door
each lap (README "Frontier exploration"). This map gives the ``frontier``
policy that memory: an occupancy grid on the ground, in the flight controller's
local frame (LOCAL_POSITION_NED north and east), filled from what the drone
measures and kept for the whole flight.

- **What fills it.** The depth map's level range scan (``Depth.scan_mm``, one
  range per bearing across the camera's view: perception/corridor.py
  ``scan_in``) and the four horizontal ToF beams, each as a ray: the cells it
  crosses are free, the cell it ends in is occupied. Log-odds, so one wrong
  range is outvoted by the next frames. A scan range beyond ``TRUST_M`` marks
  free space up to there only: the depth network is least sure far off. The
  drone's own footprint is free.
- **A frontier** is a free cell beside a cell never seen, and not beside a
  surface: the edge of what is known, such as the end of the view through a
  doorway (a gap in a mapped wall, a cell no ray happened to end in, is not
  one). Groups smaller than ``MIN_FRONTIER_CELLS`` are noise at the grazing
  end of a ray.
- **The plan** is the cheapest path to the nearest cell within ``LOOK_M`` of a
  frontier (Dijkstra over the free cells the frame fits in: ``clearance_m``
  from every occupied cell; scipy's csgraph), each step costing more near
  surfaces (``soft_m``), so the path keeps to the middle of a doorway.

A frontier that was given up (the policy made no progress toward it) is
masked for a while: a corner behind furniture that no view can reach would
otherwise hold the drone for the rest of the flight, while one the drone
could not see from where it stood may be seen from elsewhere later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .pad_approach import to_ground

CELL_M = 0.1  # a cell's side: a 0.9 m door is nine cells
SIZE_M = 40.0  # the map's side, centred on the first pose (a house, not a campus)
FREE_STEP = -0.4  # log-odds per ray through a cell ...
HIT_STEP = 1.2  # ... and per ray ending in it: a wall seen once outweighs the next rays grazing it
BEAM_HIT_STEP = 2.0  # a ToF beam's end (its range good to a centimetre or two) is a surface at once
LOGODDS_MIN, LOGODDS_MAX = -2.0, 3.5  # bounded, so a person who walked off is free again in a few frames
OCCUPIED_ABOVE = 1.5  # log-odds above this: occupied (two hits more than the rays through it) ...
FREE_BELOW = 0.0  # ... below this: free; between the two, unsure: not flown through, and no surface
# to keep clear of either. With the depth network a single wrong range (its far walls read 15-40 cm
# near) put a cell in a doorway that closed it at one hit (README "Frontier exploration").
TRUST_M = 3.0  # a scan range beyond this marks free space up to here only
BEAM_RANGE_M = 3.5  # a beam out of range (nothing within its 4 m): free this far along its axis
LOOK_M = 0.6  # the drone flies to within this of a frontier: from there it sees past it
HIT_SHADOW_CELLS = 1.5  # a ray frees no cell this near (in cells) the surface it ends on
FRONTIER_OFF_SURFACE_M = 0.15  # a frontier cell is at least this far from every occupied one
HOLE_CELLS = 8  # unknown pockets smaller than this between free cells are gaps between rays
MIN_FRONTIER_CELLS = 3  # a frontier group smaller than this is the grazing end of a ray
BODY_FREE_M = 0.2  # the cells under the drone are free: it is there
SOFT_COST = 4.0  # a step beside a surface costs up to this much more than one in the open
NEAR_START_M = 0.5  # the drone may leave a surface it is closer to than the clearance, within this


@dataclass
class Plan:
    """The way to the nearest frontier: ``path`` (north, east) from the drone's cell to
    ``target``, the nearest cell the frame fits in within LOOK_M of a frontier;
    ``length_m`` the path's length."""

    path: list[tuple[float, float]]
    length_m: float
    target: tuple[float, float]
    frontier: tuple[float, float]  # the frontier cell the target looks at (north, east)
    frontier_cells: int  # the size of its group


class FrontierMap:
    def __init__(self, cell_m: float = CELL_M, size_m: float = SIZE_M):
        self.cell = float(cell_m)
        self.n = int(round(size_m / cell_m))
        self.logodds = np.zeros((self.n, self.n), np.float32)
        self.seen = np.zeros((self.n, self.n), bool)
        self.given_up = np.full((self.n, self.n), -np.inf)  # a frontier cell is masked until this time
        self.origin: tuple[float, float] | None = None  # (north, east) of cell (0, 0)'s corner
        self._clear = None  # the last plan's window and its free cells' distance to a surface

    # --- cells ------------------------------------------------------------------------------------
    def _anchor(self, north: float, east: float) -> None:
        if self.origin is None:
            half = self.n * self.cell / 2
            self.origin = (north - half, east - half)

    def index(self, north, east):
        """Row and column of (north, east) (arrays or floats); -1 outside the map."""
        n0, e0 = self.origin
        i = np.floor((np.asarray(north) - n0) / self.cell).astype(np.int64)
        j = np.floor((np.asarray(east) - e0) / self.cell).astype(np.int64)
        out = (i < 0) | (i >= self.n) | (j < 0) | (j >= self.n)
        return np.where(out, -1, i), np.where(out, -1, j)

    def centre(self, i: int, j: int) -> tuple[float, float]:
        n0, e0 = self.origin
        return float(n0 + (i + 0.5) * self.cell), float(e0 + (j + 0.5) * self.cell)

    # --- filling ----------------------------------------------------------------------------------
    def add_rays(self, north0: float, east0: float, headings: np.ndarray, ranges_m: np.ndarray,
                 hits: np.ndarray, width_rad: float = 0.0, hit_step: float = HIT_STEP) -> None:
        """Rays from (north0, east0) along ``headings`` (rad, clockwise from north),
        ``ranges_m`` long; a ray with ``hits`` ends on a surface (its last cell occupied).
        A ray ``width_rad`` wide (a scan's bin: its range is the nearest surface across
        it) frees its whole width, as rays a third of it apart."""
        self._anchor(north0, east0)
        if len(ranges_m) == 0:
            return
        step = self.cell / 2
        free_i, free_j, hit_i, hit_j = [], [], [], []
        for h, r, hit in zip(headings, ranges_m, hits):
            if not math.isfinite(r) or r <= 0:
                continue
            # Stop short of the surface: the next bearing's ray reaches a wall cell this one
            # only grazes, and freeing it would open a gap in the wall.
            free_to = r - HIT_SHADOW_CELLS * self.cell if hit else r
            t = np.arange(0.0, max(free_to, 0.0), step)
            for off in ((-width_rad / 3, 0.0, width_rad / 3) if width_rad > 0 else (0.0,)):
                i, j = self.index(north0 + t * math.cos(h + off), east0 + t * math.sin(h + off))
                ok = i >= 0
                free_i.append(i[ok])
                free_j.append(j[ok])
            dn, de = math.cos(h), math.sin(h)
            if hit:
                hi, hj = self.index(north0 + r * dn, east0 + r * de)
                if hi >= 0:
                    hit_i.append(int(hi))
                    hit_j.append(int(hj))
        hit_flat = np.unique(np.array(hit_i, np.int64) * self.n + np.array(hit_j, np.int64))
        if free_i:
            flat = np.unique(np.concatenate(free_i) * self.n + np.concatenate(free_j))
            flat = np.setdiff1d(flat, hit_flat, assume_unique=True)  # a wall grazed by the next ray stays
            self._update(flat, FREE_STEP)
        self._update(hit_flat, hit_step)

    def _update(self, flat: np.ndarray, delta: float) -> None:
        if flat.size == 0:
            return
        lo = self.logodds.reshape(-1)
        lo[flat] = np.clip(lo[flat] + delta, LOGODDS_MIN, LOGODDS_MAX)
        self.seen.reshape(-1)[flat] = True

    def observe_scan(self, pose: tuple[float, float, float], scan_mm: list, bearings_deg: list[float],
                     camera_fwd_m: float) -> int:
        """A level range scan (mm from the camera, None: no surface in that bin) taken at
        ``pose`` (north, east, heading); returns the rays added."""
        north, east, heading = pose
        dn, de = to_ground(camera_fwd_m, 0.0, heading)
        heads, ranges, hits = [], [], []
        for b, mm in zip(bearings_deg, scan_mm):
            if mm is None:
                continue
            r = float(mm) / 1000.0
            heads.append(heading + math.radians(b))
            ranges.append(min(r, TRUST_M))
            hits.append(r <= TRUST_M)
        width = math.radians(abs(bearings_deg[1] - bearings_deg[0])) if len(bearings_deg) > 1 else 0.0
        self.add_rays(north + dn, east + de, np.array(heads), np.array(ranges), np.array(hits, bool), width)
        return len(ranges)

    def observe_beams(self, pose: tuple[float, float, float], raw_mm: dict, bearings_rad: dict,
                      far: tuple | list = ()) -> int:
        """The horizontal ToF readings (raw mm from the drone's centre; None: no reading,
        unless the side is in ``far``: nothing within its range) along each beam's axis."""
        north, east, heading = pose
        heads, ranges, hits = [], [], []
        for side, b in bearings_rad.items():
            mm = raw_mm.get(side)
            if mm is None and side not in far:
                continue
            heads.append(heading + b)
            ranges.append(BEAM_RANGE_M if mm is None else float(mm) / 1000.0)
            hits.append(mm is not None)
        self.add_rays(north, east, np.array(heads), np.array(ranges), np.array(hits, bool), hit_step=BEAM_HIT_STEP)
        return len(ranges)

    def mark_body(self, north: float, east: float, radius_m: float = BODY_FREE_M) -> None:
        """The cells under the drone are free."""
        self._anchor(north, east)
        i, j = self.index(north, east)
        if i < 0:
            return
        k = int(math.ceil(radius_m / self.cell))
        ii, jj = np.mgrid[max(0, i - k):min(self.n, i + k + 1), max(0, j - k):min(self.n, j + k + 1)]
        ni, nj = self.centre(0, 0)
        near = np.hypot(ni + ii * self.cell - north, nj + jj * self.cell - east) <= radius_m
        flat = (ii[near] * self.n + jj[near]).astype(np.int64)
        lo = self.logodds.reshape(-1)
        lo[flat] = np.minimum(lo[flat], FREE_STEP)
        self.seen.reshape(-1)[flat] = True

    def give_up(self, north: float, east: float, radius_m: float, until: float = np.inf) -> None:
        """Mask the frontier cells within ``radius_m`` of (north, east) until ``until``
        (the clock ``plan`` is given)."""
        i, j = self.index(north, east)
        if i < 0:
            return
        k = int(math.ceil(radius_m / self.cell))
        box = self.given_up[max(0, i - k):i + k + 1, max(0, j - k):j + k + 1]
        np.maximum(box, until, out=box)

    # --- reading ----------------------------------------------------------------------------------
    def occupied(self) -> np.ndarray:
        return self.seen & (self.logodds > OCCUPIED_ABOVE)

    def free(self) -> np.ndarray:
        return self.seen & (self.logodds < FREE_BELOW)

    def explored_m2(self) -> float:
        return float(self.seen.sum()) * self.cell * self.cell

    def _window(self, i: int, j: int, margin: int = 3) -> tuple[slice, slice]:
        rows = np.flatnonzero(self.seen.any(axis=1))
        cols = np.flatnonzero(self.seen.any(axis=0))
        r0, r1 = min(rows[0], i) - margin, max(rows[-1], i) + margin + 1
        c0, c1 = min(cols[0], j) - margin, max(cols[-1], j) + margin + 1
        return slice(max(0, r0), min(self.n, r1)), slice(max(0, c0), min(self.n, c1))

    def plan(self, north: float, east: float, clearance_m: float, soft_m: float, now: float = 0.0,
             wary: bool = False) -> Plan | None:
        """The cheapest path from (north, east) to the nearest frontier the frame fits
        through; None when no frontier is reachable (the house is explored, or the
        drone is walled in by what it measured). ``wary``: keep the clearance from the
        unsure cells too (any net hit), not only from the surfaces."""
        if self.origin is None:
            return None
        i0, j0 = self.index(north, east)
        if i0 < 0 or not self.seen.any():
            return None
        rs, cs = self._window(int(i0), int(j0))
        seen = self.seen[rs, cs]
        occ = seen & (self.logodds[rs, cs] > (FREE_BELOW if wary else OCCUPIED_ABOVE))
        free = seen & (self.logodds[rs, cs] < FREE_BELOW)
        # Distance of every cell to the nearest occupied one (m); cells beyond the window's
        # edge are unknown, not occupied.
        clear = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, 5) * self.cell
        si, sj = int(i0) - rs.start, int(j0) - cs.start
        ii, jj = np.indices(free.shape)
        near_start = np.hypot(ii - si, jj - sj) * self.cell <= NEAR_START_M
        passable = free & ((clear >= clearance_m) | (near_start & (clear >= self.cell)))
        passable[si, sj] = True
        # Unknown space worth flying to: not a hole of a few cells between rays (a 2.5° scan's
        # rays are 10 cm apart at 2.3 m), which the next views fill.
        unknown = ~seen
        count, labels, stats, _ = cv2.connectedComponentsWithStats(unknown.astype(np.uint8), connectivity=4)
        hole = np.zeros(count, bool)
        hole[1:] = stats[1:, cv2.CC_STAT_AREA] < HOLE_CELLS
        unknown &= ~hole[labels]
        beside_unknown = cv2.dilate(unknown.astype(np.uint8), np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8),
                                    borderValue=1).astype(bool)
        # Not beside a surface: a wall's cell that no ray happened to end in is unknown, and
        # the free cell before it is no way on.
        frontier = free & beside_unknown & (clear > FRONTIER_OFF_SURFACE_M) & (self.given_up[rs, cs] <= now)
        if not frontier.any():
            return None
        count, labels, stats, _ = cv2.connectedComponentsWithStats(frontier.astype(np.uint8), connectivity=8)
        big = np.zeros(count, bool)
        big[1:] = stats[1:, cv2.CC_STAT_AREA] >= MIN_FRONTIER_CELLS
        frontier &= big[labels]
        if not frontier.any():
            return None
        # Where the frame can see a frontier from: passable cells within LOOK_M of one.
        to_frontier = cv2.distanceTransform((~frontier).astype(np.uint8), cv2.DIST_L2, 5) * self.cell
        goals = passable & (to_frontier <= LOOK_M)
        # Step cost: 1 per cell, up to 1 + SOFT_COST nearer a surface than soft_m.
        soft = np.clip((soft_m - clear) / max(soft_m - clearance_m, 1e-6), 0.0, 1.0) ** 2
        cost = 1.0 + SOFT_COST * soft
        dist, pred, cell_of = _dijkstra(passable, cost, si, sj)
        reach = goals & np.isfinite(dist)
        if not reach.any():
            return None
        ti, tj = np.unravel_index(int(np.argmin(np.where(reach, dist, np.inf))), dist.shape)
        # The frontier it looks at: the nearest frontier cell to the goal, and its group.
        k = int(math.ceil(LOOK_M / self.cell)) + 1
        fi, fj = np.nonzero(frontier[max(0, ti - k):ti + k + 1, max(0, tj - k):tj + k + 1])
        near = int(np.argmin(np.hypot(fi + max(0, ti - k) - ti, fj + max(0, tj - k) - tj)))
        fi, fj = int(fi[near]) + max(0, ti - k), int(fj[near]) + max(0, tj - k)
        width = dist.shape[1]
        cells = [(int(ti), int(tj))]
        node = int(np.searchsorted(cell_of, ti * width + tj))
        while pred[node] >= 0:
            node = int(pred[node])
            cells.append(divmod(int(cell_of[node]), width))
        path = [self.centre(rs.start + ci, cs.start + cj) for ci, cj in reversed(cells)]
        length = float(sum(math.dist(a, b) for a, b in zip(path, path[1:])))
        # Kept for line_passable: the window and each free cell's distance to a surface.
        self._clear = (rs, cs, np.where(free, clear, 0.0))
        return Plan(path=path, length_m=length, target=path[-1],
                    frontier=self.centre(rs.start + fi, cs.start + fj),
                    frontier_cells=int(stats[labels[fi, fj], cv2.CC_STAT_AREA]))

    def line_passable(self, a: tuple[float, float], b: tuple[float, float], clearance_m: float) -> bool:
        """Whether the straight line a -> b (north, east) crosses only free cells at least
        ``clearance_m`` from every surface, as the last plan measured them (the drone's
        own surroundings, within NEAR_START_M of a, excepted)."""
        if self._clear is None:
            return False
        rs, cs, clear = self._clear
        d = math.dist(a, b)
        t = np.linspace(0.0, 1.0, max(2, int(d / (self.cell / 2)) + 1))
        i, j = self.index(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        i, j = i - rs.start, j - cs.start
        if not ((i >= 0) & (i < clear.shape[0]) & (j >= 0) & (j < clear.shape[1])).all():
            return False
        far = t * d > NEAR_START_M
        return bool((clear[i[far], j[far]] >= clearance_m).all())


def _dijkstra(passable: np.ndarray, cost: np.ndarray, si: int, sj: int):
    """Cost-weighted distances (in cells) from (si, sj) over the passable cells,
    8-connected, each step the mean of its two cells' costs; the predecessor of each
    node (-9999: none, scipy's mark); each node's flat cell index, ascending."""
    h, w = passable.shape
    cell_of = np.flatnonzero(passable.reshape(-1))  # node -> flat cell, ascending
    ids = -np.ones(h * w, np.int64)
    ids[cell_of] = np.arange(cell_of.size)
    ids = ids.reshape(h, w)
    pi, pj = np.nonzero(passable)
    rows, cols, weights = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        qi, qj = pi + di, pj + dj
        ok = (qi >= 0) & (qi < h) & (qj >= 0) & (qj < w)
        ok[ok] = passable[qi[ok], qj[ok]]
        rows.append(ids[pi[ok], pj[ok]])
        cols.append(ids[qi[ok], qj[ok]])
        weights.append(math.hypot(di, dj) * (cost[pi[ok], pj[ok]] + cost[qi[ok], qj[ok]]) / 2)
    n = cell_of.size
    g = csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    d, pred = dijkstra(g, directed=False, indices=int(ids[si, sj]), return_predecessors=True)
    dist = np.full(h * w, np.inf)
    dist[cell_of] = d
    return dist.reshape(h, w), pred, cell_of
