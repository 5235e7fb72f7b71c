"""A marker check for the "H" landing pad on a camera frame (OpenCV), for when
the detector has no landing-pad class (``mission.pad_detect: marker | either``).

An "H" seen from any yaw and at a slant is still one blob with exactly two
deep notches (convexity defects) on opposite sides of its centre, about
equally deep, filling roughly half to four fifths of its convex hull. Letters
and furniture edges fail at least one of these: a "T" or an "L" has its
notches side by side or one, an "E" or a "U" on one side, a box none. Both
polarities are tried (a dark H on a light poster, a light H on a dark pad).

Furniture seen against a wall can still make an H (a chair and a sofa joined
by their shadow). The pad lies on the floor, so :func:`floor_depth_m` tells
how deep a stretch of floor the blob's rows would cover; a blob that reaches
the horizon, or covers far more floor than the pad is big, is not the pad
(``Mission`` applies it when it knows its height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MarkerHit:
    center_px: tuple[float, float]
    size_px: float  # the longer side of the blob's bounding box
    solidity: float
    notch_ratio: float  # shallower notch / deeper notch
    rows_px: tuple[float, float] = (0.0, 0.0)  # the blob's top and bottom image rows


def floor_depth_m(rows_px: tuple[float, float], fy: float, cy: float, down_rad: float,
                  height_m: float) -> float:
    """How deep (m, along the floor) the stretch of floor between two image rows
    is for a camera ``height_m`` above it looking ``down_rad`` below the
    horizontal; inf when the upper row is at or above the horizon."""
    def ground(v: float) -> float:
        a = down_rad + math.atan((v - cy) / fy)  # the ray's angle below the horizontal
        return math.inf if a <= 0 else height_m / math.tan(a)

    top, bottom = rows_px
    return ground(top) - ground(bottom)


def _decode(frame) -> np.ndarray:
    """A BGR/gray image from a numpy array, a messages.Frame (JPEG) or a SimFrame (rgb bytes)."""
    import cv2

    if isinstance(frame, np.ndarray):
        return frame
    jpeg = getattr(frame, "jpeg", b"")
    if jpeg:
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError("frame JPEG does not decode")
        return img
    rgb = getattr(frame, "rgb", b"")
    if rgb:
        img = np.frombuffer(rgb, np.uint8).reshape(frame.height, frame.width, 3)
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"cannot read an image from {type(frame).__name__}")


def find_h_marker(frame, min_area_px: float = 60.0, min_solidity: float = 0.45,
                  max_solidity: float = 0.85, min_notch: float = 0.2) -> MarkerHit | None:
    """The largest H-shaped blob in ``frame``, or None."""
    import cv2

    img = _decode(frame)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    if gray.dtype != np.uint8:
        gray = np.clip(gray, 0, 255).astype(np.uint8)
    gray = cv2.GaussianBlur(gray, (3, 3), 0)
    best: MarkerHit | None = None
    for flag in (cv2.THRESH_BINARY_INV, cv2.THRESH_BINARY):  # dark H, then light H
        _, binary = cv2.threshold(gray, 0, 255, flag | cv2.THRESH_OTSU)
        contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        for c in contours:
            hit = _h_shape(c, min_area_px, min_solidity, max_solidity, min_notch)
            if hit is None or (best is not None and hit.size_px <= best.size_px):
                continue
            if _stands_out(gray, c):
                best = hit
    return best


def _stands_out(gray: np.ndarray, c, min_contrast: float = 50.0, max_band_std: float = 45.0) -> bool:
    """A printed H: its strokes and the poster around them are each even in
    tone and far apart; a blob cut out of clutter or noise is not."""
    import cv2

    x, y, w, h = cv2.boundingRect(c)
    pad = max(3, int(0.15 * max(w, h)))
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(gray.shape[1], x + w + pad), min(gray.shape[0], y + h + pad)
    roi = gray[y0:y1, x0:x1]
    inside = np.zeros(roi.shape, np.uint8)
    cv2.drawContours(inside, [c - (x0, y0)], -1, 255, thickness=-1)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
    grown = cv2.dilate(inside, k)
    core = cv2.erode(inside, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    # The band just outside the strokes, a few pixels off them (blur, JPEG).
    band = (grown > 0) & (cv2.dilate(inside, np.ones((3, 3), np.uint8)) == 0)
    core_px, band_px = roi[core > 0], roi[band]
    if core_px.size < 10 or band_px.size < 10:
        return False
    return (abs(float(core_px.mean()) - float(band_px.mean())) >= min_contrast
            and float(band_px.std()) <= max_band_std and float(core_px.std()) <= max_band_std)


def _h_shape(c, min_area_px: float, min_solidity: float, max_solidity: float,
             min_notch: float) -> MarkerHit | None:
    import cv2

    area = cv2.contourArea(c)
    if area < min_area_px or len(c) < 8:
        return None
    hull_pts = cv2.convexHull(c)
    hull_area = cv2.contourArea(hull_pts)
    if hull_area <= 0:
        return None
    solidity = area / hull_area
    if not min_solidity <= solidity <= max_solidity:
        return None
    # The blob's size across its short side, from the rotated bounding box.
    (cx, cy), (w, h), _ = cv2.minAreaRect(c)
    short = min(w, h)
    if short < 4:
        return None
    hull_idx = cv2.convexHull(c, returnPoints=False)
    try:
        defects = cv2.convexityDefects(c, hull_idx)
    except cv2.error:  # self-intersecting contour
        return None
    if defects is None:
        return None
    # Each notch by its depth and the middle of its mouth (the hull chord across
    # it): an H's two mouths lie on opposite sides of its centre.
    deep = [(d[0][3] / 256.0, (c[d[0][0]][0] + c[d[0][1]][0]) / 2.0) for d in defects
            if d[0][3] / 256.0 >= min_notch * short]
    if len(deep) != 2:
        return None
    (d1, p1), (d2, p2) = deep
    mom = cv2.moments(c)
    centroid = (mom["m10"] / mom["m00"], mom["m01"] / mom["m00"])  # a T's sits up in its bar
    v1 = np.array(p1, float) - centroid
    v2 = np.array(p2, float) - centroid
    n1, n2 = np.linalg.norm(v1), np.linalg.norm(v2)
    if n1 == 0 or n2 == 0:
        return None
    if float(v1 @ v2) / (n1 * n2) > -0.9:  # the notches face each other across the centre
        return None
    ratio = min(d1, d2) / max(d1, d2)
    if ratio < 0.6:  # an H is symmetric; a "T" with a short stem is not
        return None
    _, y, _, bh = cv2.boundingRect(c)
    return MarkerHit((float(cx), float(cy)), float(max(w, h)), float(solidity), float(ratio),
                     (float(y), float(y + bh)))

