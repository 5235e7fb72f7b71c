"""The paper's depth normalisation and region depth, and the two conversions to metres."""

import math

import numpy as np
import pytest

from dronesem.perception.depth_metric import (
    DepthFitError,
    MetricDepth,
    affine,
    from_ground_truth,
    normalise,
    region_value,
    scale_bbox,
    tof_beam_box,
    tof_fit,
)


def test_normalise_min_max():
    raw = np.array([[2.0, 4.0], [6.0, 10.0]])
    n = normalise(raw)
    assert n.dtype == np.float32
    np.testing.assert_allclose(n, [[0.0, 0.25], [0.5, 1.0]])


def test_normalise_flat_and_non_finite():
    np.testing.assert_array_equal(normalise(np.full((3, 4), 7.0)), np.zeros((3, 4)))
    n = normalise(np.array([[1.0, np.nan], [3.0, np.inf]]))
    np.testing.assert_allclose(n, [[0.0, 0.0], [1.0, 0.0]])
    assert normalise(np.array([[np.nan]])).tolist() == [[0.0]]


# A 4 x 6 map whose values say where they are: 10 * row + column.
MAP = np.arange(4)[:, None] * 10.0 + np.arange(6)[None, :]


def test_region_median_mean_min():
    box = [1, 1, 4, 3]  # columns 1..3, rows 1..2: 11 12 13 / 21 22 23
    assert region_value(MAP, box) == 17.0  # the default is the median
    assert region_value(MAP, box, "median") == 17.0
    assert region_value(MAP, box, "mean") == 17.0
    assert region_value(MAP, box, "min") == 11.0
    # An odd count, where median and mean differ: column 0 of rows 0..2 plus one outlier.
    m = MAP.copy()
    m[2, 0] = 100.0
    assert region_value(m, [0, 0, 1, 3], "median") == 10.0
    assert region_value(m, [0, 0, 1, 3], "mean") == pytest.approx(110 / 3)


def test_region_covers_every_touched_pixel_and_clips():
    # Fractional edges: floor(0.5) .. ceil(1.2) = columns 0..1, rows 0..0.
    assert region_value(MAP, [0.5, 0.2, 1.2, 0.9], "mean") == 0.5
    # Partly outside: clipped to columns 4..5, rows 2..3.
    assert region_value(MAP, [4, 2, 50, 50], "min") == 24.0
    assert region_value(MAP, [-10, -10, 1, 1], "median") == 0.0


def test_point_method_is_the_centre_pixel_or_zero_outside():
    assert region_value(MAP, [2, 1, 4, 3], "point") == 23.0  # centre (3, 2)
    assert region_value(MAP, [5.2, 3.1, 5.8, 3.9], "point") == 35.0
    assert region_value(MAP, [6, 0, 8, 2], "point") == 0.0  # x = 7 >= W
    assert region_value(MAP, [-3, -3, -1, -1], "point") == 0.0
    # A box entirely outside the map has no region: the point rule, 0.
    assert region_value(MAP, [10, 10, 20, 20], "median") == 0.0


def test_region_skips_non_finite_pixels():
    m = MAP.copy()
    m[1, 1] = np.nan
    m[1, 2] = np.inf
    assert region_value(m, [1, 1, 4, 2], "min") == 13.0
    m[1, 3] = np.nan
    assert region_value(m, [1, 1, 4, 2], "median") == 0.0  # none finite: centre pixel is NaN -> 0


def test_region_in_frame_coordinates():
    # A 60 x 40 frame box, looked up in the 6 x 4 map.
    assert scale_bbox([10, 10, 40, 30], (60, 40), (6, 4)) == (1.0, 1.0, 4.0, 3.0)
    assert region_value(MAP, [10, 10, 40, 30], "min", frame_size=(60, 40)) == 11.0


def test_region_unknown_method():
    with pytest.raises(ValueError, match="point, median, mean, min"):
        region_value(MAP, [0, 0, 1, 1], "mode")


def test_affine():
    n = np.array([[1.0, 0.5, 0.0]], dtype=np.float32)
    md = affine(n, 3.0, 0.3)
    assert isinstance(md, MetricDepth) and md.kind == "metric" and md.conversion == "affine"
    assert md.metres.dtype == np.float32
    np.testing.assert_allclose(md.metres, [[0.3, 1.8, 3.3]], rtol=1e-6)  # 3 (1 - n) + 0.3
    assert (md.scale, md.offset) == (3.0, 0.3)


def test_tof_fit_matches_the_tof_at_the_beam():
    n = np.full((8, 10), 0.25, dtype=np.float32)
    n[2:6, 3:7] = 0.5  # where the beam falls
    n[0, 0], n[7, 9] = 1.0, 0.0
    md = tof_fit(n, 2.0, (3, 2, 7, 6))
    assert md.conversion == "tof-fit" and md.kind == "metric" and md.metres.dtype == np.float32
    assert md.scale == pytest.approx(1.0)  # 2.0 m * n_beam 0.5
    assert region_value(md.metres, (3, 2, 7, 6)) == pytest.approx(2.0)
    assert md.metres[1, 1] == pytest.approx(4.0)  # 1 / 0.25: twice as far (inverse depth)
    assert md.metres[0, 0] == pytest.approx(1.0)
    assert md.metres[7, 9] == pytest.approx(20.0)  # n = 0: clipped to max_m
    assert tof_fit(n, 2.0, (3, 2, 7, 6), max_m=8.0).metres[7, 9] == pytest.approx(8.0)


def test_tof_fit_recovers_a_scene_in_inverse_depth():
    # A map that is inverse depth up to scale (what the fit assumes) comes back in metres.
    true = np.linspace(0.5, 4.0, 48, dtype=np.float32).reshape(6, 8)
    inv = 1.0 / true
    n = inv / inv.max()  # proportional to inverse depth, max 1
    beam = (3, 2, 5, 4)
    tof = float(np.median(true[2:4, 3:5]))
    md = tof_fit(n, tof, beam)
    # The beam's median is one pixel of a symmetric 2x2 patch: exact up to its spread.
    np.testing.assert_allclose(md.metres, true, rtol=0.03)


def test_tof_fit_cannot_fit_without_a_reading():
    n = np.full((4, 4), 0.5, dtype=np.float32)
    for bad in (None, 0.0, -1.0, math.nan):
        with pytest.raises(DepthFitError, match="no valid front ToF reading"):
            tof_fit(n, bad, (0, 0, 4, 4))
    zero = np.zeros((4, 4), dtype=np.float32)
    with pytest.raises(DepthFitError, match="farthest"):
        tof_fit(zero, 1.0, (0, 0, 4, 4))
    md = tof_fit(n, None, (0, 0, 4, 4), fallback=(3.0, 0.3))
    assert md.conversion == "affine" and "ToF" in md.note
    np.testing.assert_allclose(md.metres, 1.8, rtol=1e-6)


def test_tof_beam_box():
    K = np.array([[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]])
    half = 300.0 * math.tan(math.radians(13.5))  # 72.02 px
    box = tof_beam_box(K, 320, 240, fov_deg=27.0)
    np.testing.assert_allclose(box, [160 - half, 120 - half, 160 + half, 120 + half])
    # Clipped to the image.
    assert tof_beam_box(K, 320, 240, fov_deg=120.0) == (0.0, 0.0, 320.0, 240.0)


def test_ground_truth():
    md = from_ground_truth(np.array([[1.5, 2.0]], dtype=np.float64))
    assert md.conversion == "ground-truth" and md.metres.dtype == np.float32 and md.scale == 1.0
