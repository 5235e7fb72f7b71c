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
seven measured terms (nothing measures a velocity). The trailing 0.04² belongs
to no measured term and is left out, so R is 7x7 (docs/architecture.md §5).
Q is added once per prediction, as in the paper, whatever the time step.

Each track is a filterpy ``KalmanFilter`` (``TrackFilter.kf``) holding its x
and P, with F, Q, R and H shared by all tracks. The arithmetic does not go
through filterpy's generic predict/update, which cost 9 µs + 55 µs per track
on the 2-core build machine (10 tracks would spend the whole 0.5 ms budget of
a frame): with F = I + dt·E, diagonal Q, R, P₀ and H = [I₇ 0], P stays block
diagonal, one 2x2 block (value, velocity) for each of x, y, z, theta and one
variance for each of w, h, l, so the filter is exactly seven independent
scalar-measurement filters. ``Tracks3D`` runs them for all tracks of a frame
at once on one array, a row per track; each track's ``kf.x`` and ``kf.P`` read
and write its row (as the full 11-vector and 11x11 matrix). The tests check
the result against filterpy's own predict/update to 1e-9;
``TrackFilter(..., fast=False)`` runs filterpy's methods on the same row.

Yaw: a box turned by pi is the same box, and the paper's ±pi/2 rule flips the
measured yaw by pi when an elongated object crosses c_x; the yaw innovation is
therefore taken modulo pi (in [-pi/2, pi/2)), so such a flip does not shake
the filter. The state's yaw is kept in [-pi, pi).

The whole 3D estimate of a frame (region depth, the paper's equations, this
filter, corners) is ``detector_node.Lifter``, the one the detector runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from filterpy.kalman import KalmanFilter

from ..conventions import wrap_half_pi, wrap_pi
from .geometry import Box3D

DIM_X, DIM_Z = 11, 7
_POS = np.array([0, 1, 2, 6])  # the values that have a velocity ...
_VEL = np.array([7, 8, 9, 10])  # ... and their velocities

Q = np.diag([0.1**2] * 3 + [0.05**2] * 3 + [0.1**2] + [0.01**2] * 4)
# Seven measured terms; the paper's trailing 0.04² has no term to belong to (see above).
R = np.diag([0.05**2] * 3 + [0.03**2] * 3 + [0.05**2])
H = np.hstack([np.eye(DIM_Z), np.zeros((DIM_Z, DIM_X - DIM_Z))])
# Initial uncertainty: the measured terms as uncertain as one measurement; the
# velocities unknown, 1 m/s and 1 rad/s (indoor flight speeds).
P0 = np.diag(list(np.diag(R)) + [1.0**2] * 4)

for _a in (Q, R, H, P0):
    _a.flags.writeable = False

_TWO_PI = 2 * math.pi
_HALF_PI = math.pi / 2


def measurement(box: Box3D) -> np.ndarray:
    """[x, y, z, w, h, l, theta] of a box."""
    c, d = box.center, box.dims
    return np.array([c[0], c[1], c[2], d[1], d[0], d[2], box.yaw], dtype=np.float64)


def measurements(centers: np.ndarray, dims: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(N, 7) measurements of N boxes given as arrays (dims [h, w, l])."""
    z = np.empty((len(yaws), DIM_Z))
    z[:, :3] = centers
    z[:, 3] = dims[:, 1]
    z[:, 4] = dims[:, 0]
    z[:, 5] = dims[:, 2]
    z[:, 6] = yaws
    return z


# The filter as seven independent (value, velocity) blocks, in the order
# x, y, z, theta, w, h, l; a size is a block whose velocity stays 0 (no process
# noise on it, no covariance with it). _BLK maps the blocks to state indices.
_BLK = np.array([0, 1, 2, 6, 3, 4, 5])
_BLK_VEL = np.array([7, 8, 9, 10])
_QA = np.diag(Q)[_BLK]  # process noise on the values
_QD = np.concatenate([np.diag(Q)[_BLK_VEL], np.zeros(3)])  # ... on the velocities
_RB = np.diag(R)[_BLK]
_P0A = np.diag(P0)[_BLK]
_P0D = np.concatenate([np.diag(P0)[_BLK_VEL], np.zeros(3)])
# Columns of a _Store row.
_VAL, _VELC, _A, _B, _D, _META = (
    slice(0, 7),
    slice(7, 14),
    slice(14, 21),
    slice(21, 28),
    slice(28, 35),
    slice(35, 39),
)
_NCOL = 39


class _Store:
    """The filters of many tracks, one row per track: per block its value, its
    velocity and the nonzero entries of P (a: the value's variance, b: its
    covariance with the velocity, d: the velocity's variance), then
    t (last predict), t created, t last seen, hits."""

    __slots__ = ("data",)

    def __init__(self, cap: int) -> None:
        self.data = np.zeros((cap, _NCOL))

    def __len__(self) -> int:
        return len(self.data)

    def grow(self, cap: int) -> None:
        new = np.zeros((cap, _NCOL))
        new[: len(self.data)] = self.data
        self.data = new

    def init(self, i: int, z: np.ndarray, t: float) -> None:
        row = self.data[i]
        row[_VAL] = z[_BLK]
        row[3] = wrap_pi(float(row[3]))
        row[_VELC] = 0.0
        row[_A] = _P0A
        row[_B] = 0.0
        row[_D] = _P0D
        row[_META] = (t, t, t, 1.0)


def _predict_update(st: _Store, s: np.ndarray, t: float | None, Z: np.ndarray | None) -> np.ndarray:
    """Predict rows s of the store to time t (a row whose last prediction is at or after t
    stays where it is), then fuse the measurements Z (len(s), 7); either may be None.
    Returns the rows as written back."""
    if len(s) < SMALL_BATCH:
        return _predict_update_small(st, s, t, Z)
    G = st.data[s]
    val, vel, a, b, d = G[:, _VAL], G[:, _VELC], G[:, _A], G[:, _B], G[:, _D]
    if t is not None:
        dt = t - G[:, _T]
        moving = dt > 0.0
        if moving.all():
            dtc, qa, qd = dt[:, None], _QA, _QD
        else:
            m = moving[:, None]
            dtc, qa, qd = np.where(m, dt[:, None], 0.0), m * _QA, m * _QD
        val += dtc * vel
        a += dtc * (b + b + dtc * d) + qa
        b += dtc * d
        d += qd
        np.maximum(G[:, _T], t, out=G[:, _T])
    if Z is not None:
        y = Z[:, _BLK] - val
        y[:, 3] = (y[:, 3] + _HALF_PI) % math.pi - _HALF_PI  # yaw modulo pi
        inv_s = 1.0 / (a + _RB)
        k1 = a * inv_s
        k2 = b * inv_s
        val += k1 * y
        vel += k2 * y
        d -= k2 * b
        b -= k1 * b
        a -= k1 * a
        G[:, _SEEN] = G[:, _T]
        G[:, _HITS] += 1.0
    val[:, 3] = (val[:, 3] + math.pi) % _TWO_PI - math.pi
    st.data[s] = G
    return G


_T, _T0, _SEEN, _HITS = 35, 36, 37, 38  # meta columns

# Below this many rows, plain float arithmetic beats numpy's per-call overhead.
SMALL_BATCH = 4
_QA_L, _QD_L, _RB_L = _QA.tolist(), _QD.tolist(), _RB.tolist()
_PI = math.pi


def _predict_update_small(st: _Store, s: np.ndarray, t: float | None, Z: np.ndarray | None):
    """_predict_update for a few rows, one float at a time (the same arithmetic)."""
    G = st.data[s]
    rows = G.tolist()
    zs = Z.tolist() if Z is not None else None
    for r, row in enumerate(rows):
        if t is not None:
            dt = t - row[35]
            if dt > 0.0:
                for j in range(7):
                    v, bj, dj = row[7 + j], row[21 + j], row[28 + j]
                    row[j] += dt * v
                    row[14 + j] += dt * (bj + bj + dt * dj) + _QA_L[j]
                    row[21 + j] = bj + dt * dj
                    row[28 + j] = dj + _QD_L[j]
                row[35] = t
        if zs is not None:
            z = zs[r]
            meas = (z[0], z[1], z[2], z[6], z[3], z[4], z[5])
            for j in range(7):
                y = meas[j] - row[j]
                if j == 3:
                    y = (y + _HALF_PI) % _PI - _HALF_PI
                aj, bj = row[14 + j], row[21 + j]
                inv_s = 1.0 / (aj + _RB_L[j])
                k1, k2 = aj * inv_s, bj * inv_s
                row[j] += k1 * y
                row[7 + j] += k2 * y
                row[28 + j] -= k2 * bj
                row[21 + j] = bj - k1 * bj
                row[14 + j] = aj - k1 * aj
            row[37] = row[35]
            row[38] += 1.0
        row[3] = (row[3] + _PI) % _TWO_PI - _PI
    G = np.array(rows)
    st.data[s] = G
    return G


def _row_state(row: np.ndarray) -> np.ndarray:
    x = np.empty(DIM_X)
    x[_BLK] = row[_VAL]
    x[_BLK_VEL] = row[7:11]
    return x


class _TrackKF(KalmanFilter):
    """filterpy's KalmanFilter whose x and P live in a row of a _Store: reading
    them builds the 11-vector and the 11x11 matrix, assigning them writes the row."""

    def __init__(self, store: _Store, slot: int) -> None:
        self._store, self._slot = store, slot
        super().__init__(dim_x=DIM_X, dim_z=DIM_Z)

    @property
    def x(self) -> np.ndarray:
        return _row_state(self._store.data[self._slot])

    @x.setter
    def x(self, value) -> None:
        row = self._store.data[self._slot]
        v = np.asarray(value, dtype=np.float64).reshape(-1)
        row[_VAL] = v[_BLK]
        row[7:11] = v[_BLK_VEL]
        row[11:14] = 0.0

    @property
    def P(self) -> np.ndarray:
        row = self._store.data[self._slot]
        M = np.zeros((DIM_X, DIM_X))
        M[_BLK, _BLK] = row[_A]
        M[_POS, _VEL] = M[_VEL, _POS] = row[21:25]
        M[_VEL, _VEL] = row[28:32]
        return M

    @P.setter
    def P(self, value) -> None:
        # Off the blocks P is zero for this model (F, Q, R, H, P0 keep it block diagonal).
        row = self._store.data[self._slot]
        M = np.asarray(value, dtype=np.float64)
        row[_A] = M[_BLK, _BLK]
        row[21:25] = 0.5 * (M[_POS, _VEL] + M[_VEL, _POS])
        row[25:28] = 0.0
        row[28:32] = M[_VEL, _VEL]
        row[32:35] = 0.0


class TrackFilter:
    """The Kalman filter of one track: ``predict(t)`` with real time, ``update(box)``.

    ``kf`` is its filterpy KalmanFilter (x, P; shared F, Q, R, H); inside Tracks3D
    its x and P are a row of the tracker's arrays."""

    __slots__ = ("_F", "_slot", "_store", "fast", "kf")

    def __init__(self, box: Box3D, t: float, fast: bool = True) -> None:
        self._attach(_Store(1), 0, measurement(box), float(t), fast)

    def _attach(self, store: _Store, slot: int, z: np.ndarray, t: float, fast: bool) -> None:
        self._store, self._slot, self.fast, self._F = store, slot, fast, None
        kf = _TrackKF(store, slot)
        kf.Q, kf.R, kf.H = Q, R, H  # shared, read-only
        store.init(slot, z, t)
        self.kf = kf

    @classmethod
    def _attached(cls, store: _Store, slot: int, z: np.ndarray, t: float) -> TrackFilter:
        tr = cls.__new__(cls)
        tr._attach(store, slot, z, t, True)
        return tr

    # --- time ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Time of the last prediction (s)."""
        return float(self._store.data[self._slot, _T])

    @property
    def t_created(self) -> float:
        return float(self._store.data[self._slot, _T0])

    @property
    def last_seen(self) -> float:
        return float(self._store.data[self._slot, _SEEN])

    @property
    def hits(self) -> int:
        """Number of boxes fused, the first one included."""
        return int(self._store.data[self._slot, _HITS])

    def predict(self, t: float) -> None:
        """Move the state to time t (s); dt = t - the time of the last predict."""
        row = self._store.data[self._slot]
        dt = float(t) - row[_T]
        if dt <= 0.0:
            return  # same frame again, or an older one: nothing to move
        if self.fast:
            _predict_update(self._store, np.array([self._slot]), float(t), None)
            return
        row[_T] = float(t)
        if self._F is None:
            self._F = np.eye(DIM_X)
        self._F[_POS, _VEL] = dt
        self.kf.predict(F=self._F)

    def update(self, box: Box3D) -> None:
        """Fuse the box measured at the time of the last predict."""
        z = measurement(box)
        if self.fast:
            _predict_update(self._store, np.array([self._slot]), None, z[None, :])
            return
        row = self._store.data[self._slot]
        row[_SEEN] = row[_T]
        row[_HITS] += 1
        kf = self.kf
        x = kf.x
        # Yaw residual modulo pi: move the measurement next to the state.
        z[6] = x[6] + wrap_half_pi(z[6] - x[6])
        kf.update(z)
        x = kf.x
        x[6] = wrap_pi(x[6])
        kf.x = x

    # --- results ------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """[x, y, z, w, h, l, theta, vx, vy, vz, vtheta] (a copy)."""
        return _row_state(self._store.data[self._slot])

    @property
    def velocity(self) -> np.ndarray:
        return self._store.data[self._slot, 7:10].copy()

    def as_box(self) -> Box3D:
        v = self._store.data[self._slot, :7]
        return Box3D(v[:3].copy(), np.array((v[5], v[4], v[6])), float(v[3]), float(v[2]))


class Tracks3D:
    """A TrackFilter per track id: created on first sight, updated, dropped when not
    seen for more than max_age_s (s). All tracks of a frame are filtered at once."""

    def __init__(self, max_age_s: float = 1.0, capacity: int = 64) -> None:
        self.max_age_s = float(max_age_s)
        self.tracks: dict[int, TrackFilter] = {}
        self._slot: dict[int, int] = {}
        cap = max(int(capacity), 1)
        self._store = _Store(cap)
        self._free = list(range(cap - 1, -1, -1))

    def step(self, t: float, observations: dict[int, Box3D]) -> dict[int, TrackFilter]:
        """Fuse this frame's boxes (track id -> box measured at time t) and return the
        filter of each observed id; tracks last seen more than max_age_s ago are dropped."""
        ids = list(observations)
        if ids:
            Z = np.array([measurement(b) for b in observations.values()])
        else:
            Z = np.empty((0, DIM_Z))
        self.step_arrays(t, ids, Z)
        tracks = self.tracks
        return {tid: tracks[tid] for tid in ids}

    def step_arrays(self, t: float, ids: Sequence[int], Z: np.ndarray) -> np.ndarray:
        """As step, with the measurements as an (N, 7) array [x, y, z, w, h, l, theta]
        (see ``measurements``); returns the (N, 11) filtered states of ids, in order."""
        t = float(t)
        tracks, slot, st = self.tracks, self._slot, self._store
        n = len(ids)
        old_rows, old_slots, new_rows = [], [], []
        for i, tid in enumerate(ids):
            s = slot.get(tid)
            if s is None:
                new_rows.append(i)
            else:
                old_rows.append(i)
                old_slots.append(s)
        if len(set(ids)) != n:
            raise ValueError("Tracks3D: a track id appears twice in one frame")
        G = None
        if old_rows:
            G = _predict_update(
                st, np.array(old_slots), t, Z if len(old_rows) == n else Z[old_rows]
            )
        for i in new_rows:
            if not self._free:
                cap = len(st)
                st.grow(2 * cap)
                self._free = list(range(2 * cap - 1, cap - 1, -1))
            s = self._free.pop()
            slot[ids[i]] = s
            tracks[ids[i]] = TrackFilter._attached(st, s, np.asarray(Z[i], dtype=np.float64), t)
        if len(tracks) > n:
            seen = st.data[:, _SEEN]
            for tid in [k for k, s in slot.items() if t - seen[s] > self.max_age_s]:
                del tracks[tid]
                self._free.append(slot.pop(tid))
        if G is not None and len(old_rows) == n:
            out = np.empty((n, DIM_X))
            out[:, _BLK] = G[:, _VAL]
            out[:, _BLK_VEL] = G[:, 7:11]
            return out
        return self.states(ids)

    def states(self, ids: Sequence[int]) -> np.ndarray:
        """(N, 11) states of the given live track ids."""
        rows = self._store.data[[self._slot[tid] for tid in ids]]
        out = np.empty((len(rows), DIM_X))
        out[:, _BLK] = rows[:, _VAL]
        out[:, _BLK_VEL] = rows[:, 7:11]
        return out

    def __len__(self) -> int:
        return len(self.tracks)

    def __contains__(self, tid: int) -> bool:
        return tid in self.tracks

    def clear(self) -> None:
        for tid in list(self.tracks):
            del self.tracks[tid]
            self._free.append(self._slot.pop(tid))
