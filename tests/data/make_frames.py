"""Draws the recorded test frames in tests/data/frames/ (run once; the JPEGs are committed).

A room seen from a drone: back wall, floor with perspective lines, a door and
three coloured boxes (a "table", a "chair" and a "bed") that drift a few
pixels per frame so a tracker sees motion. 320x240, JPEG quality 80.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

W, H, N = 320, 240, 10

# name, colour (BGR), box at frame 0 [x1, y1, x2, y2], drift px per frame
BOXES = [
    ("table", (40, 90, 200), [40, 130, 130, 190], (2, 0)),
    ("chair", (200, 120, 30), [170, 110, 215, 185], (-1, 1)),
    ("bed", (60, 170, 60), [225, 140, 310, 200], (1, 0)),
]


def draw(k: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    horizon = 100
    for y in range(horizon):  # back wall, lighter towards the ceiling
        img[y, :] = (170 - y // 2, 175 - y // 2, 180 - y // 2)
    for y in range(horizon, H):  # floor, darker towards the camera
        img[y, :] = (90 - (y - horizon) // 4, 110 - (y - horizon) // 4, 130 - (y - horizon) // 4)
    for x in range(-200, W + 200, 60):  # floor boards converging on the vanishing point
        cv2.line(img, (W // 2, horizon), (x, H), (70, 85, 100), 1, cv2.LINE_AA)
    cv2.rectangle(img, (120, 30), (160, horizon), (60, 80, 110), -1)  # door
    for _name, colour, (x1, y1, x2, y2), (dx, dy) in BOXES:
        x1, x2, y1, y2 = x1 + dx * k, x2 + dx * k, y1 + dy * k, y2 + dy * k
        top = (x1 + 8, y1 - 8)
        cv2.fillPoly(
            img,
            [np.array([(x1, y1), top, (x2 + 8, y1 - 8), (x2, y1)])],
            tuple(min(255, c + 40) for c in colour),
        )
        cv2.rectangle(img, (x1, y1), (x2, y2), colour, -1)
        cv2.rectangle(img, (x1, y1), (x2, y2), (20, 20, 20), 1)
    return img


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for k in range(N):
        ok, buf = cv2.imencode(".jpg", draw(k), [cv2.IMWRITE_JPEG_QUALITY, 80])
        assert ok
        (out / f"frame_{k:03d}.jpg").write_bytes(buf.tobytes())


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent / "frames")
