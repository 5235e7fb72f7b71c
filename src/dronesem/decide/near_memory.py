"""What the camera saw a moment ago, kept while it is beside the frame (docs/architecture.md §8).

Flying through a doorway, the jamb leaves the camera's 75° view when it is still
0.5 m ahead and to the side, and the side beams meet it only once the frame is
level with it: for the last half metre no sensor sees the edge the frame's front
corner meets (the LLM's collisions at the hall's door, in three trials out of
twenty at the same jamb). So the orchestrator keeps the depth map's level range
scan (``Depth.scan_mm``, perception/corridor.py ``scan_in``) as points fixed to
the ground, placed with the flight controller's local position and heading
(LOCAL_POSITION_NED and ATTITUDE at the frame's capture), and the shield's slow
zone measures the frame's edges against them (decide/shield.py
``slow_near_points``).

- A point in the camera's view is not kept from before: each scan replaces what
  it covers, so a person who walked off or a wrong pixel of the network lasts
  one frame, and the memory holds only what left the view.
- A point is dropped ``shield.memory_s`` of moving after it was last seen, or
  once it is farther than ``REACH_M`` from the drone. The clock stops while the
  drone holds still (under ``MOVING_MPS`` and ``MOVING_RAD_S`` over the last
  second): a placed point goes wrong as the drone flies, not as it waits, and
  the LLM held the frame beside the living room's jamb for 8 s, slowed by
  its points, until they expired and its next sideways answer met the jamb
  (seed 8). Held still for ``STILL_HOLD`` times ``memory_s``, a point is
  dropped all the same: a person who stood there may have walked off.
- With no local position (a board with no optical flow or other position
  source sends no LOCAL_POSITION_NED) nothing is kept: points placed by a
  guess would stop the drone at walls that are not there.
- **The beams' hits** (``shield.memory_tof``) are kept as well, as a layer of
  their own: Depth Anything reads a near jamb against a far room as far as
  the room (traced with the trained network, seed 0: a jamb 0.2–0.5 m off
  the frame's front-right corner read 1.0–2.4 m, twice in one flight, and
  the corner met it both times), so a scan of the map would erase what the
  front beam had just measured there. A horizontal beam's reading is the
  nearest surface somewhere in its cone, so it is kept as an arc of points
  across the cone at that range (from the drone's centre, as the sides'
  offsets are), and a later reading clears the kept hits inside its cone
  nearer than itself: every ray of a cone reaches at least as far as its
  reading, so the clearing is exact where the arc is only cautious; a beam
  out of range (``Sensors.tof_far``: nothing within its 4 m, not a missing
  reading) clears its whole cone. The camera's scans do not clear them.
"""

from __future__ import annotations

import math
from collections import deque

from ..link.codec import TOF_MIN_MM
from ..perception.corridor import profile_bearings_deg
from .shield import HORIZONTAL, SIDE_DIRECTION
from .pad_approach import to_body, to_ground

REACH_M = 1.5  # points farther than this from the drone are dropped
CELL_M = 0.03  # one point per cell this wide: a wall seen in 30 frames is not 30 copies
POSE_HISTORY_S = 1.0  # the poses kept to place a scan at its frame's capture
NEAREST_M = 0.05  # scan ranges under this are the camera's own housing, not the world
MOVING_MPS = 0.05  # measured slower than this over the last second, the drone holds still ...
MOVING_RAD_S = math.radians(5.0)  # ... if it also turns slower than this
STILL_HOLD = 3.0  # a point is dropped after memory_s times this, moving or not
# The horizontal beams, by their bearing from the heading (rad, right positive).
BEAM_BEARING_RAD = {side: math.atan2(SIDE_DIRECTION[side][1], SIDE_DIRECTION[side][0]) for side in HORIZONTAL}
BEAM_RAYS = 5  # points across a beam's cone at its reading
BEAM_CLEAR_M = 0.05  # a reading clears the hits in its cone nearer than itself by more than this (3 sigma at 1.5 m)
BEAM_PERIOD_S = 0.05  # the beams are taken in at most this often (the sensors come at 100 Hz)

Pose = tuple[float, float, float]  # north m, east m, heading rad (clockwise from north)


class NearMemory:
    def __init__(self, keep_s: float, camera_offset_fwd_m: float, beam_fov_deg: float = 0.0):
        self.keep_s = float(keep_s)
        self.camera_offset_fwd_m = float(camera_offset_fwd_m)
        self._poses: deque[tuple[float, Pose]] = deque()
        # cell -> north, east, seen (time), seen (moving clock): the camera's scans ...
        self._cells: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        # ... and the ToF beams' hits, which the scans do not replace (0: not kept)
        self._beam_cells: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        self.beam_half = math.radians(max(0.0, float(beam_fov_deg))) / 2
        self._beams_at = -math.inf
        self.moving_s = 0.0  # a clock that runs only while the drone moves or turns

    @property
    def enabled(self) -> bool:
        return self.keep_s > 0

    @property
    def keeps_beams(self) -> bool:
        return self.enabled and self.beam_half > 0

    def __len__(self) -> int:
        return len(self._cells) + len(self._beam_cells)

    def track(self, now: float, pose: Pose | None) -> None:
        """The vehicle's pose now (None: not known; the memory is cleared)."""
        if pose is None:
            self._poses.clear()
            self._cells.clear()
            self._beam_cells.clear()
            return
        if self._poses:
            dt = now - self._poses[-1][0]
            if dt > 0 and self._moving(now, pose):
                self.moving_s += dt
        self._poses.append((now, pose))
        while self._poses and now - self._poses[0][0] > POSE_HISTORY_S:
            self._poses.popleft()

    def _moving(self, now: float, pose: Pose) -> bool:
        """Whether the drone moved or turned since the oldest pose kept (up to a
        second ago): a rate over the window, not between two samples, so the
        position's noise does not read as motion."""
        t0, (n0, e0, h0) = self._poses[0]
        span = max(now - t0, 0.1)
        turned = abs(math.atan2(math.sin(pose[2] - h0), math.cos(pose[2] - h0)))
        return math.hypot(pose[0] - n0, pose[1] - e0) / span > MOVING_MPS or turned / span > MOVING_RAD_S

    def pose_at(self, at: float) -> Pose | None:
        """The tracked pose nearest in time to ``at``; None when none is tracked."""
        if not self._poses:
            return None
        return min(self._poses, key=lambda p: abs(p[0] - at))[1]

    def observe(self, scan_mm: list[int | None], step_deg: float, at: float, now: float) -> int:
        """A depth message's scan, its frame captured at ``at``: what it covers is
        replaced by what it shows. Returns the points added."""
        if not self.enabled or not scan_mm or step_deg <= 0:
            return 0
        pose = self.pose_at(at)
        if pose is None:
            return 0
        north0, east0, heading = pose
        bearings = profile_bearings_deg(len(scan_mm), step_deg)
        half = math.radians(abs(bearings[0]) + step_deg / 2)
        cam_n, cam_e = to_ground(self.camera_offset_fwd_m, 0.0, heading)
        cam_n, cam_e = north0 + cam_n, east0 + cam_e
        for key, (n, e, _, _) in list(self._cells.items()):
            f, r = to_body(n - cam_n, e - cam_e, heading)
            if f > 0 and abs(math.atan2(r, f)) <= half:
                del self._cells[key]  # in view: the scan says what is there now
        added = 0
        for b, rng in zip(bearings, scan_mm):
            if rng is None or rng / 1000.0 < NEAREST_M or rng / 1000.0 > REACH_M:
                continue
            br = math.radians(b)
            dn, de = to_ground(rng / 1000.0 * math.cos(br), rng / 1000.0 * math.sin(br), heading)
            n, e = cam_n + dn, cam_e + de
            self._cells[(round(n / CELL_M), round(e / CELL_M))] = (n, e, now, self.moving_s)
            added += 1
        self._prune(now)
        return added

    def observe_beams(self, raw_mm: dict[str, int | None], now: float, far: tuple[str, ...] | list[str] = ()) -> int:
        """The horizontal ToF readings (raw mm from the drone's centre; None: no
        reading, which clears nothing, unless its side is in ``far``: out of range,
        which clears the whole cone) at the pose now: each clears its cone's kept
        hits nearer than itself and is kept as an arc across its cone. At most every
        ``BEAM_PERIOD_S``; returns the points added."""
        if not self.keeps_beams or not self._poses or now - self._beams_at < BEAM_PERIOD_S:
            return 0
        self._beams_at = now
        north0, east0, heading = self._poses[-1][1]
        kept = []  # each kept hit's key, range and bearing from the centre, once for the four beams
        for key, (n, e, _, _) in self._beam_cells.items():
            f, r = to_body(n - north0, e - east0, heading)
            kept.append((key, math.hypot(f, r), math.atan2(r, f)))
        added = 0
        for side, axis in BEAM_BEARING_RAD.items():
            raw = raw_mm.get(side)
            if raw is None and side not in far:
                continue
            rng = math.inf if raw is None else max(float(raw), float(TOF_MIN_MM)) / 1000.0
            for key, dist, b in kept:
                if dist < rng - BEAM_CLEAR_M and abs(math.remainder(b - axis, math.tau)) <= self.beam_half:
                    self._beam_cells.pop(key, None)  # the beam reaches past it: nothing there now
            if rng > REACH_M:
                continue
            for i in range(BEAM_RAYS):
                a = axis + self.beam_half * (2.0 * i / (BEAM_RAYS - 1) - 1.0)
                dn, de = to_ground(rng * math.cos(a), rng * math.sin(a), heading)
                n, e = north0 + dn, east0 + de
                self._beam_cells[(round(n / CELL_M), round(e / CELL_M))] = (n, e, now, self.moving_s)
                added += 1
        self._prune(now)
        return added

    def _prune(self, now: float) -> None:
        pose = self._poses[-1][1] if self._poses else None
        for cells in (self._cells, self._beam_cells):
            for key, (n, e, seen, seen_moving) in list(cells.items()):
                if (self.moving_s - seen_moving > self.keep_s or now - seen > STILL_HOLD * self.keep_s
                        or (pose is not None and math.hypot(n - pose[0], e - pose[1]) > REACH_M)):
                    del cells[key]

    def near(self, now: float) -> list[tuple[float, float]]:
        """The kept points (forward, right) in m from the drone's centre at its newest pose:
        the scans' and the beams'."""
        if not self._poses or not (self._cells or self._beam_cells):
            return []
        self._prune(now)
        north0, east0, heading = self._poses[-1][1]
        return [to_body(n - north0, e - east0, heading)
                for cells in (self._cells, self._beam_cells) for n, e, _, _ in cells.values()]
