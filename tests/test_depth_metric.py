"""The paper's depth normalisation and region depth, and the conversions to metres:
scale and shift of the disparity fitted to the front ToF over a window of
frames (checked away from the beam), and the configured affine map."""

import math

import numpy as np
import pytest

from dronesem.perception.depth_metric import (
    Converter,
    MetricDepth,
    TofFit,
    affine,
    beam_disparity,
    disparity_to_metres,
    fit_scale_shift,
    from_ground_truth,
    normalise,
    region_value,
    scale_bbox,
    tof_beam_box,
    tof_camera_z,
    tof_local,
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


def _scene(width=64, height=48, near=0.5, far=4.0, beam_m=2.0):
    """A 0.5-4 m scene: depth rises from left to right; the beam box (in the middle)
    sees a patch at beam_m."""
    z = np.tile(np.linspace(near, far, width, dtype=np.float32), (height, 1))
    box = (28, 20, 36, 28)
    z[20:28, 28:36] = beam_m
    return z, box


def _disparity(z, a=3.7, b=-0.4):
    """What a relative depth network gives: disparity up to scale a and shift b."""
    return (a / z + b).astype(np.float32)


def test_min_max_then_scale_over_n_bends_depth_away_from_the_beam():
    # The conversion this module used to make, for the record: right at the beam only.
    z, box = _scene()
    n = normalise(_disparity(z))
    with np.errstate(divide="ignore"):
        wrong = 2.0 * region_value(n, box) / n
    col1, col3 = np.argmin(abs(z[0] - 1.0)), np.argmin(abs(z[0] - 3.0))
    assert abs(wrong[0, col1] - 1.0) > 0.2 and abs(wrong[0, col3] - 3.0) > 1.0


def test_window_fit_gets_depths_away_from_the_beam_right():
    # The drone moves: the beam sees 2 m, then nearer and farther surfaces; the network's
    # unknown scale and shift stay the same from frame to frame.
    fit = TofFit(window=12, percentile=50.0)
    for k, beam_m in enumerate([2.0, 1.6, 2.4, 1.2, 3.0, 2.0]):
        z, box = _scene(beam_m=beam_m)
        raw = _disparity(z)
        norm = normalise(raw)  # the node's display map: never used for metres
        assert norm.max() == pytest.approx(1.0)
        assert fit.add(raw, box, beam_m, t=float(k))
    md = fit.convert(raw, t=5.0)
    assert md.conversion == "tof-fit" and md.kind == "metric" and md.metres.dtype == np.float32
    z, _ = _scene(beam_m=2.0)
    for target in (0.5, 1.0, 3.0, 4.0):
        col = int(np.argmin(abs(z[0] - target)))
        assert md.metres[0, col] == pytest.approx(z[0, col], rel=0.01)
    assert md.scale == pytest.approx(1 / 3.7, rel=1e-3) and md.offset == pytest.approx(0.4 / 3.7, rel=1e-3)
    assert fit.inliers == 6


def test_window_fit_is_robust_to_a_bad_reading():
    fit = TofFit(window=12, percentile=50.0)
    for k, beam_m in enumerate([2.0, 1.5, 2.5, 1.0, 3.0]):
        z, box = _scene(beam_m=beam_m)
        fit.add(_disparity(z), box, beam_m, t=float(k))
    z, box = _scene(beam_m=2.0)
    fit.add(_disparity(z), box, 0.6, t=5.0)  # the ToF saw something else (a glint, a passer-by)
    md = fit.convert(_disparity(z), t=5.0)
    col = int(np.argmin(abs(z[0] - 3.0)))
    assert md.metres[0, col] == pytest.approx(z[0, col], rel=0.01)
    assert fit.inliers == 5


def test_one_frame_fixes_the_scale_and_holds_the_shift():
    # Hovering in front of one surface: the pairs do not separate scale from shift; the
    # shift stays at its prior (0 at first) and the beam comes out at the ToF reading.
    fit = TofFit(percentile=50.0)
    z, box = _scene(beam_m=2.0)
    raw = 3.0 / z  # a network whose disparity has no shift
    for k in range(4):
        fit.add(raw, box, 2.0, t=float(k))
    md = fit.convert(raw, t=3.0)
    assert region_value(md.metres, box) == pytest.approx(2.0, rel=1e-3)
    np.testing.assert_allclose(md.metres, z, rtol=1e-3)


def test_no_reading_no_fit_and_an_old_fit_expires():
    fit = TofFit(max_age_s=2.0)
    z, box = _scene()
    for bad in (None, 0.0, -1.0, math.nan):
        assert not fit.add(_disparity(z), box, bad, t=0.0)
    assert fit.convert(_disparity(z), t=0.0) is None
    assert fit.add(_disparity(z), box, 2.0, t=0.0)
    md = fit.convert(_disparity(z), t=1.0)  # one second later the fit still holds
    assert md.conversion == "tof-fit" and md.kind == "metric"
    assert region_value(md.metres, box) == pytest.approx(2.0, rel=1e-2)  # the beam is at the ToF reading
    assert fit.convert(_disparity(z), t=3.0) is None  # the fit is too old


def test_fit_scale_shift_and_conversion():
    z = np.array([0.6, 1.0, 1.5, 2.5, 3.5])
    d = 2.0 / z + 0.3
    s, t, mask = fit_scale_shift(d, 1 / z)
    assert s == pytest.approx(0.5, rel=1e-6) and t == pytest.approx(-0.15, rel=1e-5) and mask.all()
    assert fit_scale_shift([], []) is None
    assert fit_scale_shift([1.0, 2.0, 3.0], [1.0, 0.5, 0.25]) is not None  # one point on the prior line
    m = disparity_to_metres(np.array([[2.0 / 0.6 + 0.3, 0.0]]), s, t, max_m=20.0)
    assert m[0, 0] == pytest.approx(0.6, rel=1e-5) and m[0, 1] == 20.0  # 1/z <= 0: beyond infinity


def test_beam_disparity_is_the_near_end_of_the_beam():
    raw = np.zeros((10, 10), np.float32)
    raw[4:6, 4:6] = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert beam_disparity(raw, (4, 4, 6, 6), 100.0) == 4.0
    assert beam_disparity(raw, (4, 4, 6, 6), 50.0) == 2.5
    assert beam_disparity(raw, (20, 20, 30, 30)) is None


def test_tof_depth_along_the_camera_axis():
    assert tof_camera_z(2.0) == 2.0
    # 0.12 m behind, 0.04 m below a camera tilted down 10 degrees.
    p = math.radians(10.0)
    assert tof_camera_z(2.0, 0.12, 0.04, 10.0) == pytest.approx(1.88 * math.cos(p) + 0.04 * math.sin(p))


def test_tof_beam_box():
    K = np.array([[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]])
    half = 300.0 * math.tan(math.radians(13.5))  # 72.02 px
    box = tof_beam_box(K, 320, 240, fov_deg=27.0)
    np.testing.assert_allclose(box, [160 - half, 120 - half, 160 + half, 120 + half])
    # Clipped to the image.
    assert tof_beam_box(K, 320, 240, fov_deg=120.0) == (0.0, 0.0, 320.0, 240.0)
    # A camera tilted down 10 degrees sees the horizontal beam above its centre; a flat beam box.
    x1, y1, x2, y2 = tof_beam_box(K, 320, 240, 27.0, pitch_deg=10.0, vfov_deg=4.0)
    v = 120 - 300 * math.tan(math.radians(10.0))
    assert (y1 + y2) / 2 == pytest.approx(v) and y2 - y1 == pytest.approx(600 * math.tan(math.radians(2.0)))
    assert (x1, x2) == pytest.approx((160 - half, 160 + half))


def test_ground_truth():
    md = from_ground_truth(np.array([[1.5, 2.0]], dtype=np.float64))
    assert md.conversion == "ground-truth" and md.metres.dtype == np.float32 and md.scale == 1.0


def test_a_one_frame_window_gives_each_frame_its_own_scale():
    """depth.tof_window: 1 (the default): a network whose disparity is right up
    to a scale that changes from frame to frame converts right everywhere, the
    beam fixing each frame's scale; a window over frames mixes the scales."""
    z = np.tile(np.linspace(0.5, 4.0, 64, dtype=np.float32), (48, 1))
    box = [30, 20, 31, 28]  # one column of the map: its depth is the beam's
    one, many = TofFit(window=1), TofFit(window=12)
    for k, gain in enumerate((0.3, 2.0, 7.0, 1.1)):
        raw = gain / z
        for fit in (one, many):
            fit.add(raw, box, float(z[0, 30]), t=float(k))
        assert one.convert(raw, float(k)).metres == pytest.approx(z, rel=1e-3)
    assert not np.allclose(many.convert(raw, 3.0).metres, z, rtol=0.05)


def _dcfg(**kw) -> dict:
    d = {"conversion": "tof-fit", "affine_scale": 3.0, "affine_offset": 0.3, "tof_window": 1,
         "tof_window_s": 5.0, "tof_percentile": 90.0, "tof_local_span": 2.5}
    d.update(kw)
    return d


def test_converter_on_a_metric_model():
    """A metric model's metres: as they are (model), rescaled so the beam reads the
    ToF (tof-fit), and its own metres, not the affine map, while there is no fit."""
    z = np.tile(np.linspace(0.5, 4.0, 64, dtype=np.float32), (48, 1))
    box = [30, 20, 31, 28]
    net = z * 1.25  # the network 25 % too far everywhere
    as_is = Converter(_dcfg(conversion="model"), metric=True).convert(net, box, None, 0.0)
    assert as_is.conversion == "model" and as_is.metres == pytest.approx(net) and not as_is.note
    conv = Converter(_dcfg(), metric=True)
    first = conv.convert(net, box, None, 0.0)
    assert first.conversion == "model" and first.note == "no valid front ToF reading"
    fitted = conv.convert(net, box, float(z[0, 30]), 1.0)
    assert fitted.conversion == "tof-fit" and fitted.metres == pytest.approx(z, rel=1e-3)
    assert conv.disparity(net) == pytest.approx(1.0 / net)


def test_converter_on_a_relative_model_falls_back_to_the_affine_map():
    raw = np.tile(np.linspace(0.2, 2.0, 64, dtype=np.float32), (48, 1))
    md = Converter(_dcfg(), metric=False).convert(raw, [30, 20, 31, 28], None, 0.0)
    assert md.conversion == "affine" and md.note == "no valid front ToF reading"
    assert md.metres.min() == pytest.approx(0.3) and md.metres.max() == pytest.approx(3.3)


def test_tof_local_corrects_the_surfaces_at_the_beams_depth_and_leaves_far_ones():
    """A network that reads what is near too far (regression to the mean, as the
    shipped one does): the ToF fixes the beam's surface and those about as far, and
    leaves what is span times farther as the network has it."""
    z = np.tile(np.linspace(0.5, 4.0, 64, dtype=np.float32), (48, 1))
    box = [11, 20, 12, 28]  # the beam on the column at ~0.9 m
    beam_true = float(z[0, 11])
    net = z.copy()
    net[:, :24] *= 1.3  # everything under ~1.8 m read 30 % too far
    md = tof_local(net, box, beam_true, span=2.5)
    note = md.note
    assert not note and md.conversion == "tof-local" and md.scale == pytest.approx(1 / 1.3, rel=0.02)
    near = slice(8, 16)  # within 1.2x of the beam's depth: mostly corrected
    assert np.abs(md.metres[:, near] - z[:, near]).mean() < 0.3 * np.abs(net[:, near] - z[:, near]).mean()
    assert md.metres[:, 11] == pytest.approx(z[:, 11], rel=0.02)
    far = net >= 2.5 * net[0, 11]  # span times the beam's reading or farther: untouched
    assert far.any() and md.metres[far] == pytest.approx(net[far])
    # The correction never moves a pixel by more than the ratio, and keeps the network's order
    # of depths (with every ratio inside TOF_LOCAL_RATIO and a span wider than it).
    assert (md.metres >= net / 1.3 - 1e-5).all() and (md.metres <= net + 1e-5).all()
    for ratio in (0.5, 0.8, 1.6, 2.0):
        ramp = tof_local(z, box, ratio * float(z[0, 11]), span=2.5)
        assert (np.diff(ramp.metres[0]) > 0).all()


def test_tof_local_without_a_reading_or_with_a_wild_one():
    z = np.full((48, 64), 2.0, np.float32)
    box = [30, 20, 31, 28]
    md = tof_local(z, box, None, 2.5)
    note = md.note
    assert md.conversion == "model" and note == "no valid front ToF reading" and md.metres == pytest.approx(z)
    md = tof_local(z, [70, 50, 80, 60], 1.0, 2.5)  # the beam box outside the map
    note = md.note
    assert md.conversion == "model" and note == "no beam in the image"
    md = tof_local(z, box, 0.2, 2.5)  # the ToF on something the map does not show: ratio capped at 0.5
    assert md.scale == 0.5 and md.metres == pytest.approx(z * 0.5)
    conv = Converter(_dcfg(conversion="tof-local"), metric=True)
    got = conv.convert(z * 1.25, box, 2.0, 0.0)
    assert got.conversion == "tof-local" and got.metres == pytest.approx(z, rel=1e-3)
    fallback = conv.convert(z * 1.25, box, None, 1.0)
    assert fallback.conversion == "model" and fallback.note == "no valid front ToF reading"
    with pytest.raises(ValueError, match="tof_local_span 1.0: must be above 1"):
        Converter(_dcfg(conversion="tof-local", tof_local_span=1.0), metric=True)
    with pytest.raises(ValueError, match="tof-local needs a metric depth model"):
        Converter(_dcfg(conversion="tof-local"), metric=False)


def test_auto_conversion_follows_the_head():
    assert Converter(_dcfg(conversion="auto"), metric=True).conversion == "tof-local"
    assert Converter(_dcfg(conversion="auto"), metric=False).conversion == "tof-fit"
    assert Converter(_dcfg(conversion="auto")).conversion == "tof-fit"  # before the model is known


def test_converter_refuses_what_cannot_work():
    with pytest.raises(ValueError, match="depth.conversion 'magic'"):
        Converter(_dcfg(conversion="magic"))
    with pytest.raises(ValueError, match="needs a metric depth model"):
        Converter(_dcfg(conversion="model"), metric=False)
