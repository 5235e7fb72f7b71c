"""3D boxes from 2D detections and depth: the paper's equations (docs/architecture.md §5).

Camera frame: x right, y down, z forward (OpenCV). A box is its centre p, its
size [h, w, l] (m) and its yaw theta about the camera's y axis; its corners
are R_y(theta) [±l/2, ±h/2, ±w/2] + p, projected with P = K [R | t].

Each function has a scalar form (one detection, what the detector calls per
object) and the estimator has a vectorised form (``estimate_boxes``) for many
objects at once. Both use plain float arithmetic on K's entries rather than
building K⁻¹: K is upper triangular with K[2,2] = 1, so
K⁻¹ [u, v, 1] = [(u - c_x - s y_n) / f_x, y_n, 1] with y_n = (v - c_y) / f_y,
which is K⁻¹ exactly, without a matrix inverse per call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .priors import Priors, normalise_name

HALF_PI = math.pi / 2

# The paper's yaw rule: these classes take the ray angle as their yaw...
RAY_YAW_CLASSES = frozenset({"sofa", "table"})
# ...and boxes wider than this many times their height are turned by ±pi/2.
ELONGATED_RATIO = 1.5

# Used when the caller passes no Priors: enough to resolve the paper's yaw classes.
_BUILTIN_SYNONYMS = {
    "couch": "sofa",
    "dining table": "table",
    "diningtable": "table",
    "human": "person",
    "people": "person",
}

# Corner order: signs of (l, h, w) per corner. Camera y points down, so corners
# 0-3 (+h/2) are the bottom face and 4-7 the top face, both counter-clockwise
# seen from above; EDGES joins them for drawing.
_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [-1, -1, -1],
        [-1, -1, 1],
    ],
    dtype=np.float64,
)
EDGES = (
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
)


@dataclass
class Box3D:
    center: np.ndarray  # [x, y, z] m, camera frame
    dims: np.ndarray  # [h, w, l] m
    yaw: float  # rad about the camera's y axis
    distance: float  # the depth z the box was placed at (the region statistic), m

    def corners(self) -> np.ndarray:
        return box_corners(self.center, self.dims, self.yaw)


def backproject(center_px: tuple[float, float], z: float, K: np.ndarray) -> np.ndarray:
    """p = z K⁻¹ [u, v, 1]ᵀ."""
    u, v = center_px
    yn = (v - K[1, 2]) / K[1, 1]
    xn = (u - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    return np.array([z * xn, z * yn, z], dtype=np.float64)


def _class_info(class_name: str, priors: Priors | None) -> tuple[str, str, tuple | None]:
    if priors is None:
        name = normalise_name(class_name)
        name = _BUILTIN_SYNONYMS.get(name, name)
        rule = (
            "plant"
            if name == "plant" or name == "potted plant"
            else ("person" if name == "person" else "generic")
        )
        return name, rule, None
    return priors._lookup(class_name)


def _dims(rule: str, prior, bbox, z: float, K: np.ndarray) -> tuple[float, float, float]:
    x1, y1, x2, y2 = bbox
    if rule == "prior":
        return prior
    h = (y2 - y1) * z / K[1, 1]
    if rule == "plant":
        return (h, 0.6 * h, 0.6 * h)
    if rule == "person":
        return (h, 0.6 * h, 0.3 * h)
    # No prior and no rule: the paper measures only the height. The footprint is
    # measured the same way from the box width and taken as square, so the box
    # looks the same whatever the yaw rule turns it by.
    w = (x2 - x1) * z / K[0, 0]
    return (h, w, w)


def estimate_dims(
    class_name: str, bbox: Sequence[float], z: float, K: np.ndarray, priors: Priors | None
) -> np.ndarray:
    """[h, w, l] in m by the four rules: class prior; plant (h from the image,
    w = l = 0.6 h); person (w = 0.6 h, l = 0.3 h); generic (h = (y2 - y1) z / f_y,
    w = l = (x2 - x1) z / f_x)."""
    _, rule, prior = _class_info(class_name, priors)
    return np.array(_dims(rule, prior, bbox, z, K), dtype=np.float64)


def _yaw(canonical: str, rule: str, bbox, x: float, z: float, cx: float) -> float:
    theta_ray = math.atan2(x, z)
    if canonical in RAY_YAW_CLASSES or rule == "person":
        return theta_ray  # person: alpha = 0
    x1, y1, x2, y2 = bbox
    bw, bh = x2 - x1, y2 - y1
    if bh > 0 and bw / bh > ELONGATED_RATIO:
        # The paper's alpha, on both sides of the principal point: +pi/2 when the
        # box centre is left of c_x, -pi/2 when it is at or right of c_x.
        return theta_ray + (HALF_PI if (x1 + x2) / 2 < cx else -HALF_PI)
    return theta_ray


def estimate_yaw(
    class_name: str,
    bbox: Sequence[float],
    center_m: Sequence[float],
    K: np.ndarray,
    priors: Priors | None = None,
) -> float:
    """theta_ray = atan2(x, z); sofa/table: theta_ray; person: theta_ray (alpha = 0);
    others: theta_ray + alpha, alpha = ±pi/2 for boxes wider than 1.5x their height
    (+ left of c_x = K[0, 2], - otherwise), 0 else."""
    canonical, rule, _ = _class_info(class_name, priors)
    return _yaw(canonical, rule, bbox, float(center_m[0]), float(center_m[2]), K[0, 2])


def estimate_box(
    bbox: Sequence[float], class_name: str, z: float, K: np.ndarray, priors: Priors | None
) -> Box3D:
    """The 3D box of one detection placed at depth z (m)."""
    x1, y1, x2, y2 = (float(v) for v in bbox)
    z = float(z)
    canonical, rule, prior = _class_info(class_name, priors)
    yn = ((y1 + y2) * 0.5 - K[1, 2]) / K[1, 1]
    xn = ((x1 + x2) * 0.5 - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    x, y = z * xn, z * yn
    b = (x1, y1, x2, y2)
    dims = _dims(rule, prior, b, z, K)
    yaw = _yaw(canonical, rule, b, x, z, K[0, 2])
    return Box3D(np.array((x, y, z)), np.array(dims, dtype=np.float64), yaw, z)


def estimate_boxes(
    bboxes: np.ndarray,
    class_names: Sequence[str],
    z: np.ndarray,
    K: np.ndarray,
    priors: Priors | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """estimate_box for N detections: (centers (N, 3), dims (N, 3), yaws (N,)).

    The three are views of one (N, 7) array [x, y, z, h, w, l, yaw]. Plain float
    arithmetic per box, one array at the end: for the handful of boxes of a frame
    this is faster than numpy's per-call overhead on many small arrays."""
    fx, s_, cx = float(K[0, 0]), float(K[0, 1]), float(K[0, 2])
    fy, cy = float(K[1, 1]), float(K[1, 2])
    rows = []
    append = rows.append
    b = bboxes.tolist() if isinstance(bboxes, np.ndarray) else bboxes
    zs = z.tolist() if isinstance(z, np.ndarray) else z
    atan2 = math.atan2
    for (x1, y1, x2, y2), zi, name in zip(b, zs, class_names):
        canonical, rule, prior = _class_info(name, priors)
        yn = ((y1 + y2) * 0.5 - cy) / fy
        x = zi * ((x1 + x2) * 0.5 - cx - s_ * yn) / fx
        bh = y2 - y1
        if rule == "prior":
            h, w, l = prior
        else:
            h = bh * zi / fy
            if rule == "plant":
                w = l = 0.6 * h
            elif rule == "person":
                w, l = 0.6 * h, 0.3 * h
            else:
                w = l = (x2 - x1) * zi / fx
        yaw = atan2(x, zi)
        if (
            rule != "person"
            and canonical not in RAY_YAW_CLASSES
            and bh > 0
            and (x2 - x1) / bh > ELONGATED_RATIO
        ):
            yaw += HALF_PI if (x1 + x2) * 0.5 < cx else -HALF_PI
        append((x, zi * yn, zi, h, w, l, yaw))
    if len(rows) != len(b):
        raise ValueError(f"estimate_boxes: {len(b)} boxes but {len(rows)} class names or depths")
    out = np.array(rows, dtype=np.float64).reshape(-1, 7)
    return out[:, :3], out[:, 3:6], out[:, 6]


def _rot_y(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def box_corners(center: Sequence[float], dims: Sequence[float], yaw: float) -> np.ndarray:
    """(8, 3) corners R_y(yaw) [±l/2, ±h/2, ±w/2]ᵀ + p, in the order of EDGES."""
    h, w, l = (float(v) for v in dims)
    local = _SIGNS * (0.5 * np.array([l, h, w]))
    return local @ _rot_y(float(yaw)).T + np.asarray(center, dtype=np.float64)


def _half_axes(dims: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rows: the box's half-axes along l, h, w, rotated by R_y(yaw), so that
    corner k = signs[k] @ A + p."""
    c, s = np.cos(yaws), np.sin(yaws)
    A = np.zeros((len(yaws), 3, 3))
    l2, h2, w2 = 0.5 * dims[:, 2], 0.5 * dims[:, 0], 0.5 * dims[:, 1]
    # R_y(yaw) e_x = (c, 0, -s), R_y e_y = e_y, R_y e_z = (s, 0, c).
    A[:, 0, 0] = c * l2
    A[:, 0, 2] = -s * l2
    A[:, 1, 1] = h2
    A[:, 2, 0] = s * w2
    A[:, 2, 2] = c * w2
    return A


def boxes_corners(centers: np.ndarray, dims: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners of N boxes at once."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    dims = np.asarray(dims, dtype=np.float64).reshape(-1, 3)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    return _SIGNS @ _half_axes(dims, yaws) + centers[:, None, :]


def project_boxes(
    centers: np.ndarray, dims: np.ndarray, yaws: np.ndarray, P: np.ndarray
) -> np.ndarray:
    """(N, 8, 2) projected corners of N boxes: project(boxes_corners(...), P) in one pass
    (P acts on the half-axes and the centres, not on 8 N corners)."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    dims = np.asarray(dims, dtype=np.float64).reshape(-1, 3)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    if len(yaws) < 4:
        return _project_boxes_small(centers, dims, yaws, P)
    P3 = P[:, :3]
    h = _SIGNS @ (_half_axes(dims, yaws) @ P3.T) + (centers @ P3.T + P[:, 3])[:, None, :]
    w = h[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / w
    return np.where(w > 1e-9, uv, np.nan)


_SIGNS_L = _SIGNS.tolist()
_NAN2 = [math.nan, math.nan]


def _project_boxes_small(centers, dims, yaws, P) -> np.ndarray:
    """project_boxes for a few boxes, one float at a time (numpy's per-call overhead
    dominates there); the same arithmetic."""
    Pl = P.tolist()
    out = []
    for (x, y, z), (h, w, l), yaw in zip(centers.tolist(), dims.tolist(), yaws.tolist()):
        c, s = math.cos(yaw), math.sin(yaw)
        l2, h2, w2 = 0.5 * l, 0.5 * h, 0.5 * w
        # Half-axes R_y e_x l/2, e_y h/2, R_y e_z w/2 and the centre, through P.
        ax = [c * l2, 0.0, -s * l2]
        az = [s * w2, 0.0, c * w2]
        ha = [r[0] * ax[0] + r[2] * ax[2] for r in Pl]
        hb = [r[1] * h2 for r in Pl]
        hc = [r[0] * az[0] + r[2] * az[2] for r in Pl]
        ho = [r[0] * x + r[1] * y + r[2] * z + r[3] for r in Pl]
        box = []
        for sl, sh, sw in _SIGNS_L:
            u = sl * ha[0] + sh * hb[0] + sw * hc[0] + ho[0]
            v = sl * ha[1] + sh * hb[1] + sw * hc[1] + ho[1]
            q = sl * ha[2] + sh * hb[2] + sw * hc[2] + ho[2]
            box.append([u / q, v / q] if q > 1e-9 else _NAN2)
        out.append(box)
    return np.array(out, dtype=np.float64).reshape(-1, 8, 2)


def project(points: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(..., 3) points to (..., 2) pixels: (P [X, 1]ᵀ)[:2] / (P [X, 1]ᵀ)[2].

    A point at or behind the camera (third coordinate <= 0) has no image: NaN."""
    pts = np.asarray(points, dtype=np.float64)
    h = pts @ P[:, :3].T + P[:, 3]
    w = h[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / w
    return np.where(w > 1e-9, uv, np.nan)
