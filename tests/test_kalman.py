"""The Kalman filter per track: the paper's model, filterpy's numbers, real dt,
convergence on a moving box, and the track life cycle."""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from dronesem.perception import kalman
from dronesem.perception.geometry import Box3D
from dronesem.perception.kalman import TrackFilter, Tracks3D, wrap_half_pi, wrap_pi


def box(c, dims=(0.8, 0.55, 0.6), yaw=0.1):
    c = np.asarray(c, dtype=float)
    return Box3D(c, np.asarray(dims, dtype=float), float(yaw), float(c[2]))


def test_paper_noise_matrices():
    assert kalman.Q.shape == (11, 11) and kalman.R.shape == (7, 7)
    np.testing.assert_allclose(np.diag(kalman.Q), [0.01] * 3 + [0.0025] * 3 + [0.01] + [0.0001] * 4)
    np.testing.assert_allclose(np.diag(kalman.R), [0.0025] * 3 + [0.0009] * 3 + [0.0025])
    assert not kalman.Q.flags.writeable and not kalman.R.flags.writeable


def test_initial_state_orders_size_as_w_h_l():
    tr = TrackFilter(box([1.0, 2.0, 3.0], dims=(0.8, 0.55, 0.6), yaw=0.25), t=10.0)
    np.testing.assert_allclose(tr.state, [1, 2, 3, 0.55, 0.8, 0.6, 0.25, 0, 0, 0, 0])
    b = tr.as_box()
    np.testing.assert_allclose(b.dims, [0.8, 0.55, 0.6])  # back to [h, w, l]
    np.testing.assert_allclose(b.center, [1, 2, 3])


def test_predict_uses_the_real_dt():
    tr = TrackFilter(box([0.0, 0.0, 2.0], yaw=0.0), t=5.0)
    x = tr.kf.x
    x[7:11] = [0.5, -0.2, 1.0, 0.3]
    tr.kf.x = x  # filterpy's attribute, kept in the tracker's arrays
    tr.predict(5.25)
    np.testing.assert_allclose(tr.state[[0, 1, 2, 6]], [0.125, -0.05, 2.25, 0.075])
    np.testing.assert_allclose(tr.state[3:6], [0.55, 0.8, 0.6])  # sizes do not move
    tr.predict(5.25)  # same time again: nothing moves
    tr.predict(5.0)  # older frame: nothing moves
    np.testing.assert_allclose(tr.state[[0, 1, 2, 6]], [0.125, -0.05, 2.25, 0.075])
    tr.predict(6.25)
    np.testing.assert_allclose(tr.state[[0, 1, 2, 6]], [0.625, -0.25, 3.25, 0.375])


def test_specialised_predict_update_equal_filterpy():
    """The fast path computes what filterpy's own predict/update compute."""
    rng = np.random.default_rng(3)
    first = box([0.4, 0.1, 3.0])
    fast, ref = TrackFilter(first, 0.0), TrackFilter(first, 0.0, fast=False)
    # And a plain filterpy filter built from the paper's matrices.
    kf = KalmanFilter(dim_x=11, dim_z=7)
    kf.x = kalman.measurement(first).tolist() + [0.0] * 4
    kf.x = np.array(kf.x)
    kf.P = kalman.P0.copy()
    kf.Q, kf.R, kf.H = kalman.Q.copy(), kalman.R.copy(), kalman.H.copy()
    t = 0.0
    for _ in range(40):
        dt = rng.uniform(0.02, 0.2)
        t += dt
        b = box(
            rng.normal([0.4, 0.1, 3.0], 0.1),
            dims=rng.normal([0.8, 0.55, 0.6], 0.02),
            yaw=rng.normal(0.1, 0.05),
        )
        fast.predict(t)
        fast.update(b)
        ref.predict(t)
        ref.update(b)
        F = np.eye(11)
        F[[0, 1, 2, 6], [7, 8, 9, 10]] = dt
        kf.predict(F=F)
        kf.update(kalman.measurement(b))
        np.testing.assert_allclose(fast.state, ref.state, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fast.kf.P, ref.kf.P, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(fast.state, kf.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fast.kf.P, kf.P, rtol=1e-8, atol=1e-14)


@pytest.mark.parametrize("fast", [True, False])
def test_converges_on_a_moving_box_with_real_dt(fast):
    rng = np.random.default_rng(0)
    v, w = np.array([0.3, -0.1, -0.5]), 0.2  # m/s, rad/s
    p0, dims = np.array([0.5, 0.2, 4.0]), np.array([0.8, 0.55, 0.6])
    t, tr, errs, raw = 0.0, None, [], []
    for k in range(300):
        t += rng.uniform(0.05, 0.15)  # irregular frame times
        c, yaw = p0 + v * t, 0.1 + w * t
        b = box(
            c + rng.normal(0, 0.05, 3), dims + rng.normal(0, 0.03, 3), yaw + rng.normal(0, 0.05)
        )
        if tr is None:
            tr = TrackFilter(b, t, fast=fast)
            continue
        tr.predict(t)
        tr.update(b)
        if k >= 200:
            errs.append(tr.state[3:6] - dims[[1, 0, 2]])
            raw.append(b.dims[[1, 0, 2]] - dims[[1, 0, 2]])
    s = tr.state
    np.testing.assert_allclose(s[7:10], v, atol=0.05)
    assert s[10] == pytest.approx(w, abs=0.05)
    np.testing.assert_allclose(s[:3], p0 + v * t, atol=0.1)
    # The constant sizes are smoothed below the measurement noise (only a little: the
    # paper's Q on sizes, 0.05², is larger than its R, 0.03²).
    assert np.sqrt(np.mean(np.square(errs))) < 0.9 * np.sqrt(np.mean(np.square(raw)))


def test_noiseless_velocity_converges_whatever_the_frame_rate():
    # Q is per prediction (the paper's), so at a high frame rate the position random
    # walk dominates and the velocity takes more frames: within 1 % after 20 s at 30 Hz.
    v = np.array([0.4, 0.0, -0.3])
    for dt in (0.033, 0.1, 0.25):
        tr = TrackFilter(box([0.0, 0.0, 3.0]), 0.0)
        for k in range(1, int(20 / dt)):
            t = k * dt
            tr.predict(t)
            tr.update(box(np.array([0.0, 0.0, 3.0]) + v * t))
        np.testing.assert_allclose(tr.velocity, v, atol=4e-3)


def test_yaw_flip_by_pi_does_not_shake_the_filter():
    # The paper's ±pi/2 rule flips the measured yaw by pi when a wide box crosses c_x.
    tr = TrackFilter(box([0.0, 0.0, 2.0], yaw=math.pi / 2 - 0.01), 0.0)
    for k in range(1, 20):
        y = (math.pi / 2 - 0.01) if k % 2 else (-math.pi / 2 - 0.01)
        tr.predict(k * 0.1)
        tr.update(box([0.0, 0.0, 2.0], yaw=y))
    assert wrap_half_pi(tr.state[6] - (math.pi / 2 - 0.01)) == pytest.approx(0.0, abs=1e-6)
    assert abs(tr.state[10]) < 1e-6
    assert -math.pi <= tr.state[6] < math.pi


def test_wrap_helpers():
    assert wrap_pi(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert wrap_pi(-0.3) == pytest.approx(-0.3)
    assert wrap_half_pi(math.pi - 0.1) == pytest.approx(-0.1)
    assert wrap_half_pi(0.2) == pytest.approx(0.2)


def test_tracks_create_update_drop():
    tracks = Tracks3D(max_age_s=1.0)
    out = tracks.step(0.0, {1: box([0.0, 0.0, 2.0]), 2: box([1.0, 0.0, 3.0])})
    assert set(out) == {1, 2} and len(tracks) == 2
    first = out[1]
    assert first.hits == 1

    out = tracks.step(0.5, {1: box([0.1, 0.0, 2.0])})
    assert set(out) == {1} and out[1] is first and first.hits == 2
    assert 0.0 < first.state[0] < 0.1 and first.state[7] > 0  # moved toward the new box
    assert 2 in tracks and len(tracks) == 2  # seen 0.5 s ago: kept

    out = tracks.step(1.0, {1: box([0.2, 0.0, 2.0])})
    assert 2 in tracks  # exactly max_age_s: kept
    out = tracks.step(1.2, {1: box([0.25, 0.0, 2.0]), 3: box([0.0, 1.0, 4.0])})
    assert 2 not in tracks and set(tracks.tracks) == {1, 3}  # 1.2 s unseen: dropped
    assert out[3].hits == 1 and out[3].t_created == 1.2

    # A track that comes back after being dropped starts afresh.
    out = tracks.step(1.3, {2: box([5.0, 0.0, 5.0])})
    assert out[2].hits == 1
    np.testing.assert_allclose(out[2].state[:3], [5.0, 0.0, 5.0])

    out = tracks.step(5.0, {})
    assert out == {} and len(tracks) == 0


def test_tracks_use_each_track_own_dt():
    tracks = Tracks3D(max_age_s=10.0)
    tracks.step(0.0, {1: box([0.0, 0.0, 2.0]), 2: box([0.0, 0.0, 2.0])})
    # Track 2 is missed for a while; its next predict spans the whole gap.
    for k in range(1, 40):
        t = 0.1 * k
        obs = {1: box([0.5 * t, 0.0, 2.0])}
        if k % 4 == 0:
            obs[2] = box([0.5 * t, 0.0, 2.0])
        tracks.step(t, obs)
    np.testing.assert_allclose(tracks.tracks[1].velocity[0], 0.5, atol=0.02)
    np.testing.assert_allclose(tracks.tracks[2].velocity[0], 0.5, atol=0.05)


def test_tracker_equals_filterpy_for_many_tracks_growing_past_capacity():
    """Tracks3D (arrays, all tracks at once) against one plain filterpy filter per track."""
    rng = np.random.default_rng(7)
    tracks = Tracks3D(max_age_s=100.0, capacity=2)
    refs: dict[int, TrackFilter] = {}
    t = 0.0
    for frame in range(30):
        t += rng.uniform(0.03, 0.2)
        ids = [i for i in range(6) if rng.random() < 0.7]  # tracks come and go
        obs = {
            i: box(
                rng.normal([i, 0.1, 3.0], 0.1),
                dims=rng.normal([0.8, 0.55, 0.6], 0.02),
                yaw=rng.normal(0.3 * i, 0.05),
            )
            for i in ids
        }
        out = tracks.step(t, obs)
        for i, b in obs.items():
            if i not in refs:
                refs[i] = TrackFilter(b, t, fast=False)
            else:
                refs[i].predict(t)
                refs[i].update(b)
            np.testing.assert_allclose(out[i].state, refs[i].state, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(out[i].kf.P, refs[i].kf.P, rtol=1e-8, atol=1e-14)
            assert out[i].hits == refs[i].hits
    assert len(tracks) == 6 and len(tracks._store) >= 6
    states = tracks.states(list(range(6)))
    for i in range(6):
        np.testing.assert_allclose(states[i], refs[i].state, rtol=1e-9, atol=1e-12)


def test_track_kf_is_a_filterpy_filter():
    tr = TrackFilter(box([1.0, 2.0, 3.0]), 0.0)
    assert isinstance(tr.kf, KalmanFilter)
    assert tr.kf.Q is kalman.Q and tr.kf.R is kalman.R and tr.kf.H is kalman.H
    np.testing.assert_allclose(tr.kf.P, kalman.P0)
    tr.predict(0.5)
    np.testing.assert_allclose(np.diag(tr.kf.P)[:3], 0.0025 + 0.25 * 1.0 + 0.01)  # a + dt² d + q


def test_step_arrays_rejects_a_repeated_id():
    with pytest.raises(ValueError, match="twice"):
        Tracks3D().step_arrays(0.0, [1, 1], np.zeros((2, 7)))


def test_project_boxes_equals_project_of_corners():
    from dronesem.perception.geometry import boxes_corners, project, project_boxes

    rng = np.random.default_rng(2)
    c = rng.normal([0, 0, 4], 1, (12, 3))
    d = rng.uniform(0.1, 2, (12, 3))
    y = rng.uniform(-3, 3, 12)
    c[1] = [0.0, 0.0, 0.3]  # straddles the camera: some corners behind it
    d[1] = [1.0, 1.0, 1.0]
    c[7] = [0.0, 0.0, -2.0]  # wholly behind
    K = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    P = K @ np.hstack([np.eye(3), [[0.1], [0.0], [0.2]]])
    a, b = project_boxes(c, d, y, P), project(boxes_corners(c, d, y), P)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-9)
    assert np.isnan(a).any() and np.array_equal(np.isnan(a), np.isnan(b))
    # Fewer than 4 boxes take the plain-float path: the same numbers.
    for k in (1, 2, 3):
        small = project_boxes(c[:k], d[:k], y[:k], P)
        np.testing.assert_allclose(small, b[:k], rtol=1e-10, atol=1e-9)
        assert np.array_equal(np.isnan(small), np.isnan(b[:k]))
    assert project_boxes(c[:0], d[:0], y[:0], P).shape == (0, 8, 2)


@pytest.mark.parametrize("with_t, with_z", [(True, True), (True, False), (False, True)])
def test_small_batch_path_equals_the_array_path(with_t, with_z):
    rng = np.random.default_rng(11)
    st = kalman._Store(5)
    for i in range(5):
        z = np.concatenate([rng.normal(0, 1, 3), rng.uniform(0.2, 2, 3), [rng.uniform(-3, 3)]])
        st.init(i, z, t=float(i) * 0.1)
    st.data[:, 7:11] = rng.normal(0, 0.5, (5, 4))  # some velocity
    st.data[:, 21:25] = rng.uniform(0, 0.01, (5, 4))  # and covariance with it
    s = np.array([4, 0, 2])
    t = 0.25 if with_t else None  # rows 0, 2 move; row 4 (t = 0.4) is ahead and stays
    Z = rng.normal(0, 1, (3, 7)) if with_z else None
    if Z is not None:
        Z[:, 6] = rng.uniform(-3, 3, 3) + np.pi  # yaw residuals beyond pi
    a, b = kalman._Store(5), kalman._Store(5)
    a.data[:], b.data[:] = st.data, st.data
    ga = kalman._predict_update_small(a, s, t, Z)
    kalman.SMALL_BATCH, old = 0, kalman.SMALL_BATCH
    try:
        gb = kalman._predict_update(b, s, t, Z)
    finally:
        kalman.SMALL_BATCH = old
    np.testing.assert_allclose(ga, gb, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.data, b.data, rtol=1e-12, atol=1e-12)
    assert not np.array_equal(a.data, st.data)
