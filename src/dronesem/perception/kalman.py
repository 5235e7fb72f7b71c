"""A Kalman filter per tracked object (paper §3D Bounding Box Estimation).

State x = [x, y, z, w, h, l, theta, vx, vy, vz, vtheta] (m, m, rad, m/s, rad/s),
constant velocity over the real time between frames: position and yaw move
with their velocities, the size is constant. The measurement is the box of the
frame, [x, y, z, w, h, l, theta] (note: w, h, l in the state's order, while a
Box3D's dims are [h, w, l]).

Noise, from the paper:
  Q = diag(0.1² I₃, 0.05² I₃, 0.1², 0.01² I₄)   position, size, yaw, velocities
  R = diag(0.05² I₃, 0.03² I₃, 0.05²)           the 7 measured terms
The paper lists R = diag(0.05² I₃, 0.03² I₃, 0.05², 0.04²): eight entries for
seven measured terms (there is no measured velocity). The trailing 0.04²
belongs to no measured term and is left out, so R is 7x7 (DESIGN.md §4).
Q is applied once per prediction, as in the paper, whatever the time step.

Each track owns a filterpy ``KalmanFilter`` that holds its x and P; F, Q, R
and H are shared by all tracks (they are constants, F apart from its dt
entries). Predict and update run as numpy code specialised to this model
(H = [I₇ 0], F = I + dt·E): filterpy's generic ``update`` took 55 µs per call
on the 2-core build machine, which alone would spend the whole 0.5 ms frame
budget on 10 objects; the specialised update computes the same x and P
(the tests check it against filterpy's own predict/update) in a fraction of
the time. ``TrackFilter(..., fast=False)`` runs filterpy's methods instead.

Yaw: a box turned by pi is the same box, and the paper's ±pi/2 rule flips the
measured yaw by pi when an elongated object crosses c_x; the yaw innovation is
therefore taken modulo pi (in [-pi/2, pi/2)), so such a flip does not shake the
filter.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from .geometry import Box3D

DIM_X, DIM_Z = 11, 7
_VEL = (0, 1, 2, 6)  # states that have a velocity ...
_VEL_OF = (7, 8, 9, 10)  # ... and where it is

Q = np.diag([0.1**2] * 3 + [0.05**2] * 3 + [0.1**2] + [0.01**2] * 4)
# Seven measured terms; the paper's trailing 0.04² has no term to belong to (see above).
R = np.diag([0.05**2] * 3 + [0.03**2] * 3 + [0.05**2])
H = np.hstack([np.eye(DIM_Z), np.zeros((DIM_Z, DIM_X - DIM_Z))])
# Initial uncertainty: the measured terms as uncertain as one measurement; the
# velocities unknown, 1 m/s and 1 rad/s (indoor flight speeds).
P0 = np.diag(list(np.diag(R)) + [1.0**2] * 4)

for _a in (Q, R, H, P0):
    _a.flags.writeable = False


def _F(dt: float) -> np.ndarray:
    F = np.eye(DIM_X)
    F[_VEL, _VEL_OF] = dt
    return F


def wrap_pi(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def wrap_half_pi(a: float) -> float:
    """An angle modulo pi, in [-pi/2, pi/2): a box's yaw is defined modulo pi."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


def measurement(box: Box3D) -> np.ndarray:
    c, d = box.center, box.dims
    return np.array([c[0], c[1], c[2], d[1], d[0], d[2], box.yaw], dtype=np.float64)


class TrackFilter:
    """The Kalman filter of one track; ``predict(t)`` with real time, ``update(box)``."""

    __slots__ = ("kf", "t", "t_created", "last_seen", "hits", "fast", "_F")

    def __init__(self, box: Box3D, t: float, fast: bool = True) -> None:
        kf = KalmanFilter(dim_x=DIM_X, dim_z=DIM_Z)
        kf.x = np.zeros(DIM_X)
        kf.x[:DIM_Z] = measurement(box)
        kf.x[6] = wrap_pi(kf.x[6])
        kf.P = P0.copy()
        kf.Q, kf.R, kf.H = Q, R, H  # shared, read-only
        self._F = np.eye(DIM_X)  # one per track: only its dt entries change
        kf.F = self._F
        self.kf = kf
        self.t = float(t)
        self.t_created = float(t)
        self.last_seen = float(t)
        self.hits = 1
        self.fast = fast

    def predict(self, t: float) -> None:
        """Move the state to time t (s); dt = t - the time of the last predict."""
        dt = float(t) - self.t
        if dt <= 0.0:
            return  # same frame again, or an older one: nothing to move
        self.t = float(t)
        F = self._F
        F[_VEL, _VEL_OF] = dt
        kf = self.kf
        if not self.fast:
            kf.predict()
            return
        x = kf.x
        x[0] += dt * x[7]
        x[1] += dt * x[8]
        x[2] += dt * x[9]
        x[6] += dt * x[10]
        kf.P = F @ kf.P @ F.T + Q

    def update(self, box: Box3D) -> None:
        """Fuse the box measured at the time of the last predict."""
        z = measurement(box)
        kf = self.kf
        # Yaw residual modulo pi: move the measurement next to the state.
        z[6] = kf.x[6] + wrap_half_pi(z[6] - kf.x[6])
        self.last_seen = self.t
        self.hits += 1
        if not self.fast:
            kf.update(z)
        else:
            P = kf.P
            S = P[:DIM_Z, :DIM_Z] + R
            PHt = P[:, :DIM_Z]
            # K = P Hᵀ S⁻¹, from S Kᵀ = H P (S and P symmetric).
            K = np.linalg.solve(S, PHt.T).T
            kf.x = kf.x + K @ (z - kf.x[:DIM_Z])
            P = P - K @ PHt.T
            kf.P = 0.5 * (P + P.T)
        kf.x[6] = wrap_pi(kf.x[6])

    @property
    def state(self) -> np.ndarray:
        """[x, y, z, w, h, l, theta, vx, vy, vz, vtheta] (a copy)."""
        return self.kf.x.copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[7:10].copy()

    def as_box(self) -> Box3D:
        x = self.kf.x
        return Box3D(np.array(x[:3]), np.array((x[4], x[3], x[5])), float(x[6]), float(x[2]))


class Tracks3D:
    """A TrackFilter per track id: created on first sight, updated, dropped when
    not seen for max_age_s (s)."""

    def __init__(self, max_age_s: float = 1.0, fast: bool = True) -> None:
        self.max_age_s = float(max_age_s)
        self.fast = fast
        self.tracks: dict[int, TrackFilter] = {}

    def step(self, t: float, observations: dict[int, Box3D]) -> dict[int, TrackFilter]:
        """Fuse this frame's boxes (track id -> box measured at time t) and return the
        filter of each observed id; tracks last seen more than max_age_s ago are dropped."""
        out: dict[int, TrackFilter] = {}
        tracks = self.tracks
        for tid, box in observations.items():
            tr = tracks.get(tid)
            if tr is None:
                tr = tracks[tid] = TrackFilter(box, t, fast=self.fast)
            else:
                tr.predict(t)
                tr.update(box)
            out[tid] = tr
        if len(tracks) > len(out):
            old = [tid for tid, tr in tracks.items() if t - tr.last_seen > self.max_age_s]
            for tid in old:
                del tracks[tid]
        return out

    def __len__(self) -> int:
        return len(self.tracks)

    def __contains__(self, tid: int) -> bool:
        return tid in self.tracks

    def clear(self) -> None:
        self.tracks.clear()
