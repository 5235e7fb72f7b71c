"""`dronesem calibrate IMAGES...`: camera calibration from chessboard photos.

OpenCV's chessboard detector and calibrateCamera (Zhang's method) give K and
the distortion; the file written is the one ``calibration.file`` points at
(format: perception/calibration.py). The pose (rvec, tvec) is written as the
identity: the 3D boxes live in the camera frame, so P = K [I | 0].
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate the camera from chessboard images and write the calibration file",
        description="Find a chessboard in each image (count its INNER corners: a board of "
        "10 x 7 squares has 9 x 6), run OpenCV's calibrateCamera (Zhang's method) and write K, "
        "the distortion and the image size to a calibration file. Use it with "
        "--set calibration.file=FILE. At least 3 images with a board are needed; 10-20 "
        "from different angles and distances give a good K.",
    )
    p.add_argument(
        "images", nargs="+", metavar="IMAGE", help="chessboard photos (one camera, one size)"
    )
    p.add_argument(
        "--rows", type=int, default=6, help="inner corners along the board's short side (default 6)"
    )
    p.add_argument(
        "--cols", type=int, default=9, help="inner corners along the board's long side (default 9)"
    )
    p.add_argument(
        "--square-mm", type=float, default=25.0, help="side of one square in mm (default 25)"
    )
    p.add_argument(
        "--out", default="calibration.yaml", help="file to write (default calibration.yaml)"
    )
    p.set_defaults(func=handle)


def _err(msg: str) -> int:
    print(f"dronesem calibrate: {msg}", file=sys.stderr)
    return 1


def find_corners(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """The board's inner corners, refined to sub-pixel, or None."""
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags)
    if not found:
        found, corners = cv2.findChessboardCornersSB(
            gray, (cols, rows), cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not found:
            return None
        return corners
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)


def handle(args) -> int:
    import cv2

    from ..perception.calibration import Calibration

    if args.rows < 2 or args.cols < 2:
        return _err(
            "--rows and --cols count inner corners and must be at least 2 "
            f"(got {args.rows} x {args.cols})"
        )
    # A square board (rows == cols, a chess board's 7 x 7) is fine: which corner the
    # detector starts from is ambiguous in each view, but that changes only the
    # view's pose (a quarter turn maps the corner grid onto itself), not K or the
    # distortion, and the pose is not kept (see the module text).
    if not args.square_mm > 0:
        return _err(f"--square-mm must be positive (got {args.square_mm})")
    objp = np.zeros((args.rows * args.cols, 3), np.float32)
    objp[:, :2] = np.mgrid[0 : args.cols, 0 : args.rows].T.reshape(-1, 2) * args.square_mm
    obj_pts, img_pts, used, size = [], [], [], None
    for path in args.images:
        if not Path(path).is_file():
            return _err(f"no such image file {path!r}")
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if img is None:
            return _err(f"cannot read {path!r} as an image; pass JPEG or PNG files")
        h, w = img.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            return _err(
                f"{path!r} is {w}x{h} px but the first image is {size[0]}x{size[1]}; "
                "calibrate one camera at one size"
            )
        corners = find_corners(img, args.cols, args.rows)
        if corners is None:
            print(f"  {path}: no {args.cols}x{args.rows} board found, skipped", file=sys.stderr)
            continue
        obj_pts.append(objp)
        img_pts.append(corners)
        used.append(path)
    if len(used) < 3:
        return _err(
            f"found a {args.cols}x{args.rows} board (inner corners) in {len(used)} of "
            f"{len(args.images)} images; need at least 3: check --rows/--cols and that the "
            "whole board with a white border is in view"
        )
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    cal = Calibration(
        K,
        dist.ravel()[:5],
        np.zeros(3),
        np.zeros(3),
        size,
        meta={
            "method": "opencv calibrateCamera (Zhang)",
            "rms_px": round(float(rms), 4),
            "views": len(used),
            "board": {"cols": args.cols, "rows": args.rows, "square_mm": float(args.square_mm)},
        },
    )
    out = Path(args.out)
    try:
        cal.save(out)
    except OSError as e:
        return _err(f"cannot write {str(out)!r}: {e.strerror or e}")
    print(
        f"calibrated from {len(used)} of {len(args.images)} images ({size[0]}x{size[1]} px), "
        f"reprojection error {rms:.3f} px"
    )
    print(f"  fx {K[0, 0]:.2f}  fy {K[1, 1]:.2f}  cx {K[0, 2]:.2f}  cy {K[1, 2]:.2f}")
    print(f"wrote {out}; use it with --set calibration.file={out}")
    return 0
