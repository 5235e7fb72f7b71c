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
"""

from __future__ import annotations

import math
from collections import deque

from ..perception.corridor import profile_bearings_deg
from .pad_approach import to_body, to_ground

REACH_M = 1.5  # points farther than this from the drone are dropped
CELL_M = 0.03  # one point per cell this wide: a wall seen in 30 frames is not 30 copies
POSE_HISTORY_S = 1.0  # the poses kept to place a scan at its frame's capture
NEAREST_M = 0.05  # scan ranges under this are the camera's own housing, not the world
MOVING_MPS = 0.05  # measured slower than this over the last second, the drone holds still ...
MOVING_RAD_S = math.radians(5.0)  # ... if it also turns slower than this
STILL_HOLD = 3.0  # a point is dropped after memory_s times this, moving or not

Pose = tuple[float, float, float]  # north m, east m, heading rad (clockwise from north)


class NearMemory:
    def __init__(self, keep_s: float, camera_offset_fwd_m: float):
        self.keep_s = float(keep_s)
        self.camera_offset_fwd_m = float(camera_offset_fwd_m)
        self._poses: deque[tuple[float, Pose]] = deque()
        # cell -> north, east, seen (time), seen (moving clock)
        self._cells: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        self.moving_s = 0.0  # a clock that runs only while the drone moves or turns

    @property
    def enabled(self) -> bool:
        return self.keep_s > 0

    def __len__(self) -> int:
        return len(self._cells)

    def track(self, now: float, pose: Pose | None) -> None:
        """The vehicle's pose now (None: not known; the memory is cleared)."""
        if pose is None:
            self._poses.clear()
            self._cells.clear()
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

    def _prune(self, now: float) -> None:
        pose = self._poses[-1][1] if self._poses else None
        for key, (n, e, seen, seen_moving) in list(self._cells.items()):
            if (self.moving_s - seen_moving > self.keep_s or now - seen > STILL_HOLD * self.keep_s
                    or (pose is not None and math.hypot(n - pose[0], e - pose[1]) > REACH_M)):
                del self._cells[key]

    def near(self, now: float) -> list[tuple[float, float]]:
        """The kept points (forward, right) in m from the drone's centre at its newest pose."""
        if not self._poses or not self._cells:
            return []
        self._prune(now)
        north0, east0, heading = self._poses[-1][1]
        return [to_body(n - north0, e - east0, heading) for n, e, _, _ in self._cells.values()]
