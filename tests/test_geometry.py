"""The 3D box equations (docs/architecture.md §5) against values worked out by hand with the
paper's K: f_x 1356.29847, f_y 1437.35719, c_x 360.59406, c_y 245.234035."""

import math

import numpy as np
import pytest

from dronesem.perception.calibration import Calibration
from dronesem.perception.geometry import (
    EDGES,
    Box3D,
    backproject,
    box_corners,
    boxes_corners,
    estimate_box,
    estimate_boxes,
    estimate_dims,
    estimate_yaw,
    project,
)
from dronesem.perception.priors import Priors

FX, FY, CX, CY = 1356.29847, 1437.35719, 360.59406, 245.234035
K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
P = np.hstack([K, np.zeros((3, 1))])


@pytest.fixture(scope="module")
def priors():
    return Priors.load("configs/priors.yaml")


def box_around(u, v, w, h):
    return [u - w / 2, v - h / 2, u + w / 2, v + h / 2]


# --- back-projection ---------------------------------------------------------------
def test_backproject_paper_K():
    # u = c_x + 0.25 f_x, v = c_y + 0.1 f_y: K⁻¹ [u, v, 1] = [0.25, 0.1, 1], times z = 3.
    u, v = CX + 0.25 * FX, CY + 0.1 * FY
    assert u == pytest.approx(699.6686775) and v == pytest.approx(388.969754)
    np.testing.assert_allclose(backproject((u, v), 3.0, K), [0.75, 0.3, 3.0], rtol=1e-12)
    # The principal point lies on the optical axis at every depth.
    np.testing.assert_allclose(backproject((CX, CY), 1.7, K), [0.0, 0.0, 1.7], atol=1e-15)
    # Pixel (0, 0) at z = 2: x = -2 c_x / f_x, y = -2 c_y / f_y.
    np.testing.assert_allclose(
        backproject((0.0, 0.0), 2.0, K), [-0.5317326060, -0.3412290789, 2.0], rtol=1e-9
    )


def test_backproject_equals_inverse_with_skew():
    Ks = K.copy()
    Ks[0, 1] = 3.5
    p = backproject((100.0, 400.0), 2.5, Ks)
    np.testing.assert_allclose(p, 2.5 * np.linalg.inv(Ks) @ [100.0, 400.0, 1.0], rtol=1e-12)


def test_box_centre_is_the_bbox_centroid(priors):
    bbox = box_around(CX + 0.25 * FX, CY + 0.1 * FY, 80.0, 60.0)
    box = estimate_box(bbox, "chair", 3.0, K, priors)
    np.testing.assert_allclose(box.center, [0.75, 0.3, 3.0], rtol=1e-12)
    assert box.distance == 3.0


# --- size rules -------------------------------------------------------------------
def test_size_prior_bed_from_the_paper(priors):
    dims = estimate_dims("bed", [10, 20, 300, 200], 2.0, K, priors)
    np.testing.assert_allclose(dims, [0.6, 1.5, 2.0])  # [600, 1500, 2000] mm
    # Case-insensitive, and COCO's names through synonyms.
    np.testing.assert_allclose(estimate_dims("BED", [0, 0, 1, 1], 9.0, K, priors), [0.6, 1.5, 2.0])
    assert priors.get("Couch") == priors.get("sofa") is not None
    assert priors.get("dining table") == priors.get("Table") is not None
    assert priors.get("landing_pad") == pytest.approx((0.02, 0.6, 0.6))


def test_size_rule_plant(priors):
    # Box height 0.2 f_y px at z = 2.5 m: h = 0.2 * 2.5 = 0.5 m; w = l = 0.6 h = 0.3 m.
    bbox = [100.0, 50.0, 160.0, 50.0 + 0.2 * FY]
    for name in ("potted plant", "Potted-Plant", "plant"):
        np.testing.assert_allclose(
            estimate_dims(name, bbox, 2.5, K, priors), [0.5, 0.3, 0.3], rtol=1e-12
        )
    assert priors.rule("pottedplant") == "plant" and priors.get("potted plant") is None


def test_size_rule_person(priors):
    # Box height 0.5 f_y px at z = 3.4 m: h = 1.7 m; w = 0.6 h = 1.02 m; l = 0.3 h = 0.51 m.
    bbox = [300.0, 10.0, 420.0, 10.0 + 0.5 * FY]
    np.testing.assert_allclose(
        estimate_dims("person", bbox, 3.4, K, priors), [1.7, 1.02, 0.51], rtol=1e-12
    )
    np.testing.assert_allclose(
        estimate_dims("Person", bbox, 3.4, K, None), [1.7, 1.02, 0.51], rtol=1e-12
    )


def test_size_rule_generic_without_prior(priors):
    # h = (y2 - y1) z / f_y = 0.1 * 4 = 0.4 m; w = l = (x2 - x1) z / f_x = 0.05 * 4 = 0.2 m.
    bbox = [200.0, 100.0, 200.0 + 0.05 * FX, 100.0 + 0.1 * FY]
    assert priors.rule("fire extinguisher") == "generic"
    np.testing.assert_allclose(
        estimate_dims("fire extinguisher", bbox, 4.0, K, priors), [0.4, 0.2, 0.2], rtol=1e-12
    )


# --- yaw ----------------------------------------------------------------------------
def test_yaw_ray_angle_for_sofa_table_and_person(priors):
    # Centre at K⁻¹ [u, v, 1] = [0.25, 0.1, 1]: theta_ray = atan2(0.75, 3) = 0.2449786631.
    wide = box_around(CX + 0.25 * FX, CY + 0.1 * FY, 300.0, 100.0)  # 3:1, wider than 1.5
    c = [0.75, 0.3, 3.0]
    for name in ("sofa", "couch", "table", "dining table", "person"):
        assert estimate_yaw(name, wide, c, K, priors) == pytest.approx(0.2449786631, abs=1e-10), (
            name
        )
    assert estimate_yaw("couch", wide, c, K) == pytest.approx(0.2449786631, abs=1e-10)


def test_yaw_other_classes_not_elongated_is_the_ray(priors):
    # Exactly 1.5 times as wide as tall is not "> 1.5": alpha = 0.
    bbox = box_around(CX + 0.25 * FX, CY, 150.0, 100.0)
    assert estimate_yaw("chair", bbox, [0.75, 0.0, 3.0], K, priors) == pytest.approx(
        0.2449786631, abs=1e-10
    )


def test_yaw_plus_half_pi_left_of_cx(priors):
    # Centre at x_n = -0.1 (left of c_x), z = 2: theta_ray = atan2(-0.2, 2) = -0.0996686525,
    # + pi/2 = 1.4711276743.
    u = CX - 0.1 * FX
    bbox = box_around(u, CY, 200.0, 100.0)
    box = estimate_box(bbox, "chair", 2.0, K, priors)
    np.testing.assert_allclose(box.center, [-0.2, 0.0, 2.0], atol=1e-12)
    assert box.yaw == pytest.approx(1.4711276743, abs=1e-10)
    assert estimate_yaw("chair", bbox, box.center, K, priors) == box.yaw


def test_yaw_minus_half_pi_right_of_cx(priors):
    u = CX + 0.1 * FX
    bbox = box_around(u, CY, 200.0, 100.0)
    box = estimate_box(bbox, "bed", 2.0, K, priors)
    assert box.yaw == pytest.approx(0.0996686525 - math.pi / 2, abs=1e-10)  # -1.4711276743


def test_yaw_minus_half_pi_at_cx_exactly(priors):
    # The paper's rule: centre >= c_x takes -pi/2; at c_x the ray angle is 0.
    bbox = [CX - 128.0, 200.0, CX + 128.0, 300.0]
    assert (bbox[0] + bbox[2]) / 2 == CX
    assert estimate_box(bbox, "door", 2.0, K, priors).yaw == pytest.approx(-math.pi / 2, abs=1e-12)
    # One hundredth of a pixel to the left flips it to +pi/2.
    left = [b - 0.01 for b in bbox]
    assert estimate_box(left, "door", 2.0, K, priors).yaw == pytest.approx(math.pi / 2, abs=1e-5)


def test_yaw_uses_the_principal_point_of_K(priors):
    # Same box, camera with c_x moved right of it: the box is now left of c_x.
    bbox = [300.0, 200.0, 500.0, 300.0]  # centre 400 > 360.59
    assert estimate_yaw("chair", bbox, [0.1, 0.0, 2.0], K, priors) == pytest.approx(
        math.atan2(0.1, 2) - math.pi / 2
    )
    K2 = K.copy()
    K2[0, 2] = 450.0
    assert estimate_yaw("chair", bbox, [0.1, 0.0, 2.0], K2, priors) == pytest.approx(
        math.atan2(0.1, 2) + math.pi / 2
    )


# --- corners and projection --------------------------------------------------------
CENTER = np.array([0.75, 0.3, 3.0])
BED = np.array([0.6, 1.5, 2.0])  # h, w, l

# R_y(pi/2) [±l/2, ±h/2, ±w/2] + p, by hand: R_y(pi/2) maps (a, b, c) to (c, b, -a).
CORNERS_HALF_PI = np.array(
    [
        [1.5, 0.6, 2.0],
        [0.0, 0.6, 2.0],
        [0.0, 0.6, 4.0],
        [1.5, 0.6, 4.0],
        [1.5, 0.0, 2.0],
        [0.0, 0.0, 2.0],
        [0.0, 0.0, 4.0],
        [1.5, 0.0, 4.0],
    ]
)


def test_corners_yaw_zero():
    c = box_corners(CENTER, BED, 0.0)
    assert c.shape == (8, 3)
    np.testing.assert_allclose(c[0], [1.75, 0.6, 3.75])  # (+l/2, +h/2, +w/2) + p
    np.testing.assert_allclose(c[6], [-0.25, 0.0, 2.25])  # (-l/2, -h/2, -w/2) + p
    np.testing.assert_allclose(c.mean(axis=0), CENTER)
    np.testing.assert_allclose(c.max(axis=0) - c.min(axis=0), [2.0, 0.6, 1.5])  # l, h, w


def test_corners_yaw_half_pi_by_hand():
    np.testing.assert_allclose(box_corners(CENTER, BED, math.pi / 2), CORNERS_HALF_PI, atol=1e-12)


def test_corners_rotation_matches_paper_matrix():
    yaw = 0.37
    Ry = np.array(
        [[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]]
    )
    local = box_corners(np.zeros(3), BED, 0.0)
    np.testing.assert_allclose(box_corners(CENTER, BED, yaw), local @ Ry.T + CENTER, atol=1e-12)
    # The edges are the box's 12 edges: 4 of each length l, h, w.
    c = box_corners(CENTER, BED, yaw)
    lengths = sorted(round(float(np.linalg.norm(c[a] - c[b])), 9) for a, b in EDGES)
    assert lengths == [0.6] * 4 + [1.5] * 4 + [2.0] * 4


def test_project_corners_with_P():
    uv = project(CORNERS_HALF_PI, P)
    # (1.5, 0.6, 2.0): u = f_x 0.75 + c_x = 1377.8179125, v = f_y 0.3 + c_y = 676.441192.
    np.testing.assert_allclose(uv[0], [1377.8179125, 676.441192], rtol=1e-12)
    # (0, 0, 4): the principal point.
    np.testing.assert_allclose(uv[6], [CX, CY], rtol=1e-12)
    # (0.0, 0.6, 4.0): u = c_x, v = f_y 0.15 + c_y = 460.8376135.
    np.testing.assert_allclose(uv[2], [CX, 460.8376135], rtol=1e-12)


def test_project_with_a_pose_from_rodrigues():
    # rvec (0, 0, pi/2): R maps (x, y, z) to (-y, x, z); t = (0, 0, 1).
    cal = Calibration(K, np.zeros(5), [0.0, 0.0, math.pi / 2], [0.0, 0.0, 1.0], (720, 480))
    uv = project(np.array([[1.5, 0.6, 2.0]]), cal.P)
    # Camera point (-0.6, 1.5, 3.0): u = -0.2 f_x + c_x = 89.334366, v = 0.5 f_y + c_y = 963.91263.
    np.testing.assert_allclose(uv[0], [89.334366, 963.91263], rtol=1e-9)


def test_project_behind_camera_is_nan():
    uv = project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.1, 0.1, 1.0]]), P)
    assert np.isnan(uv[:2]).all() and np.isfinite(uv[2]).all()


def test_project_keeps_leading_shape():
    pts = np.stack([CORNERS_HALF_PI, CORNERS_HALF_PI + [0, 0, 1]])
    assert project(pts, P).shape == (2, 8, 2)


# --- the vectorised estimator agrees with the scalar one ---------------------------
def test_estimate_boxes_matches_estimate_box(priors):
    rng = np.random.default_rng(1)
    names = ["bed", "couch", "person", "potted plant", "door", "widget", "chair", "table"] * 3
    n = len(names)
    x1 = rng.uniform(0, 600, n)
    y1 = rng.uniform(0, 400, n)
    bboxes = np.stack([x1, y1, x1 + rng.uniform(5, 300, n), y1 + rng.uniform(5, 200, n)], axis=1)
    z = rng.uniform(0.3, 6.0, n)
    centers, dims, yaws = estimate_boxes(bboxes, names, z, K, priors)
    for i in range(n):
        b = estimate_box(bboxes[i], names[i], z[i], K, priors)
        np.testing.assert_allclose(centers[i], b.center, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(dims[i], b.dims, rtol=1e-12)
        assert yaws[i] == pytest.approx(b.yaw, abs=1e-12), names[i]
    corners = boxes_corners(centers, dims, yaws)
    for i in range(n):
        np.testing.assert_allclose(
            corners[i], box_corners(centers[i], dims[i], yaws[i]), atol=1e-12
        )


def test_box3d_corners_method():
    b = Box3D(CENTER, BED, math.pi / 2, 3.0)
    np.testing.assert_allclose(b.corners(), CORNERS_HALF_PI, atol=1e-12)


# --- the priors table ----------------------------------------------------------------
def test_every_synonym_names_a_known_class(priors):
    import yaml

    data = yaml.safe_load(open("configs/priors.yaml"))
    known = set(priors.names())
    for alias, target in data["synonyms"].items():
        assert priors.canonical(alias) in known, (alias, target)
        assert priors.rule(alias) in ("prior", "plant", "person"), alias
    # The classes the brief names all have a size or a rule.
    for name in [
        "chair",
        "sofa",
        "couch",
        "table",
        "dining table",
        "desk",
        "bed",
        "tv",
        "toilet",
        "sink",
        "refrigerator",
        "bookshelf",
        "door",
        "cabinet",
        "potted plant",
        "person",
        "bottle",
        "laptop",
        "landing_pad",
    ]:
        assert priors.rule(name) != "generic", name


@pytest.mark.parametrize(
    "text, key",
    [
        ("sizes_mm: {bed: [600, 1500]}\n", "'sizes_mm.bed'"),
        ("sizes_mm: {bed: [600, -1, 2000]}\n", "'sizes_mm.bed'"),
        ("sizes_mm: {bed: [600, true, 2000]}\n", "'sizes_mm.bed'"),
        ("rules: {plant: tree}\n", "'rules.plant'"),
        ("synonyms: {couch: [sofa]}\n", "'synonyms.couch'"),
        ("sizes: {bed: [1, 2, 3]}\n", "'sizes'"),
        ("sizes_mm: [1, 2]\n", "'sizes_mm'"),
        ("sizes_mm: {bed: [1, 2, 3]\n", "not valid YAML"),
    ],
)
def test_bad_priors_give_one_line_errors(tmp_path, text, key):
    from dronesem.config import ConfigError

    path = tmp_path / "priors.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        Priors.load(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and key in msg, msg


def test_priors_missing_file(tmp_path):
    from dronesem.config import ConfigError

    with pytest.raises(ConfigError, match="not found.*calibration.priors"):
        Priors.load(tmp_path / "none.yaml")


def test_estimate_boxes_of_an_empty_frame(priors):
    c, d, y = estimate_boxes(np.empty((0, 4)), [], np.empty(0), K, priors)
    assert c.shape == (0, 3) and d.shape == (0, 3) and y.shape == (0,)
    from dronesem.perception.geometry import project_boxes

    assert project_boxes(c, d, y, P).shape == (0, 8, 2)
    with pytest.raises(ValueError, match="class names"):
        estimate_boxes(np.zeros((2, 4)), ["bed"], np.ones(2), K, priors)
