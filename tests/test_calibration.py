"""Calibration file, P from Rodrigues, scaling, and `dronesem calibrate` on chessboard
images synthesised here with a known K."""

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from dronesem.cli import main as cli_main
from dronesem.config import ConfigError, load_config
from dronesem.perception.calibration import Calibration, load_camera

PAPER_K = [[1356.29847, 0.0, 360.59406], [0.0, 1437.35719, 245.234035], [0.0, 0.0, 1.0]]


def test_default_file_holds_the_paper_values():
    cal = Calibration.load("configs/calibration.yaml")
    np.testing.assert_array_equal(cal.K, PAPER_K)
    assert cal.image_size == (720, 480)
    np.testing.assert_array_equal(cal.dist, np.zeros(5))
    np.testing.assert_array_equal(cal.P, np.hstack([cal.K, np.zeros((3, 1))]))  # P = K [I | 0]
    # And it is the file the default config points at.
    cfg = load_config()
    assert load_camera(cfg).K.tolist() == PAPER_K


def test_round_trip(tmp_path):
    cal = Calibration(
        PAPER_K,
        [-0.31, 0.12, 0.001, -0.002, 0.05],
        [0.1, -0.2, 0.3],
        [0.05, 0.0, -0.1],
        (720, 480),
        meta={"rms_px": 0.21, "views": 14},
    )
    path = tmp_path / "sub" / "cal.yaml"
    cal.save(path)
    back = Calibration.load(path)
    for a in ("K", "dist", "rvec", "tvec"):
        np.testing.assert_array_equal(getattr(back, a), getattr(cal, a))
    assert back.image_size == (720, 480) and back.meta == {"rms_px": 0.21, "views": 14}
    np.testing.assert_allclose(back.P, cal.P, rtol=0, atol=0)


def test_P_is_K_R_t_with_rodrigues():
    rvec = np.array([0.2, -0.4, 0.3])
    tvec = np.array([0.1, -0.05, 0.3])
    cal = Calibration(PAPER_K, np.zeros(5), rvec, tvec, (720, 480))
    R, _ = cv2.Rodrigues(rvec)
    np.testing.assert_allclose(cal.P, np.array(PAPER_K) @ np.hstack([R, tvec[:, None]]), rtol=1e-12)
    # By hand: rvec (0, 0, pi/2) turns x into y: R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]].
    cal = Calibration(PAPER_K, np.zeros(5), [0.0, 0.0, math.pi / 2], [0.0, 0.0, 1.0], (720, 480))
    expect = np.array(PAPER_K) @ np.array([[0.0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 1]])
    np.testing.assert_allclose(cal.P, expect, atol=1e-9)


def test_scaled_to_another_frame_size():
    cal = Calibration.load("configs/calibration.yaml")
    half = cal.scaled(360, 240)
    # f' = f s; c' = (c + 0.5) s - 0.5 (pixel centres, as cv2.resize maps them).
    np.testing.assert_allclose(
        half.K, [[678.149235, 0, 180.04703], [0, 718.678595, 122.3670175], [0, 0, 1]], rtol=1e-12
    )
    assert half.image_size == (360, 240)
    assert cal.scaled(720, 480) is cal
    np.testing.assert_allclose(half.scaled(720, 480).K, cal.K, rtol=1e-12)
    assert load_camera(load_config(), 360, 240).K.tolist() == half.K.tolist()


def test_from_intrinsics_is_the_ideal_pinhole():
    cal = Calibration.from_intrinsics(300.0, 310.0, 160.0, 120.0, 320, 240)
    np.testing.assert_array_equal(cal.P, [[300, 0, 160, 0], [0, 310, 120, 0], [0, 0, 1, 0]])
    assert cal.image_size == (320, 240) and not cal.dist.any()
    assert (
        load_camera({}, 320, 240, intrinsics=[300.0, 310.0, 160.0, 120.0]).K.tolist()
        == cal.K.tolist()
    )


@pytest.mark.parametrize(
    "text, key",
    [
        ("K: [[1, 0, 0], [0, 1, 0]]\nimage_size: [720, 480]\n", "'K'"),
        ("image_size: [720, 480]\n", "'K'"),
        ("K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n", "'image_size'"),
        ("K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nimage_size: [720, 480]\nrvec: [1, 2]\n", "'rvec'"),
        (
            "K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nimage_size: [720, 480]\ndist: [1, 2, 3]\n",
            "'dist'",
        ),
        ("K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nimage_size: [720, 480.5]\n", "'image_size'"),
        ("K: [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]\nimage_size: [720, 480]\n", "'K'"),
        ("K: [[a, 0, 0], [0, 1, 0], [0, 0, 1]]\nimage_size: [720, 480]\n", "'K'"),
        ("K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nimage_size: [720, 480]\nfocal: 3\n", "'focal'"),
        ("K: [[1, 0, 0]\n", "not valid YAML"),
        ("- 1\n", "mapping"),
    ],
)
def test_bad_files_give_one_line_errors(tmp_path, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        Calibration.load(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and key in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found.*dronesem calibrate"):
        Calibration.load(tmp_path / "none.yaml")


# --- dronesem calibrate on synthesised boards ----------------------------------------
COLS, ROWS, SQ = 9, 6, 25.0  # inner corners, mm
TRUE_K = np.array([[800.0, 0.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])


def _board_texture(ppm=2.0, margin=25.0, cols=COLS, rows=ROWS):
    """A (cols + 1) x (rows + 1) square chessboard with a white border, ppm texture px per mm."""
    h_mm, w_mm = (rows + 1) * SQ + 2 * margin, (cols + 1) * SQ + 2 * margin
    tex = np.full((int(h_mm * ppm), int(w_mm * ppm)), 255, np.uint8)
    s = int(SQ * ppm)
    for i in range(rows + 1):
        for j in range(cols + 1):
            if (i + j) % 2 == 0:
                y0, x0 = int((margin + i * SQ) * ppm), int((margin + j * SQ) * ppm)
                tex[y0 : y0 + s, x0 : x0 + s] = 0
    # Texture pixel (a, b) -> board plane (mm), origin at the first inner corner.
    A = np.array(
        [
            [1 / ppm, 0, 0.5 / ppm - (margin + SQ)],
            [0, 1 / ppm, 0.5 / ppm - (margin + SQ)],
            [0, 0, 1],
        ]
    )
    return tex, A


POSES = [
    (0, 0, 0),
    (25, 0, 0),
    (-25, 0, 0),
    (0, 25, 0),
    (0, -25, 0),
    (20, 20, 10),
    (-20, 15, -10),
    (15, -20, 5),
]


def synth_boards(folder: Path, cols=COLS, rows=ROWS, poses=POSES, K=TRUE_K, name="board") -> list[str]:
    """Views of the board rendered at K: its texture warped by the homography of each pose
    (rotations about x, y, z in degrees; 650 mm away and more)."""
    tex, A = _board_texture(cols=cols, rows=rows)
    paths = []
    middle = np.array([(cols - 1) * SQ / 2, (rows - 1) * SQ / 2, 0.0])
    for k, (ax, ay, az) in enumerate(poses):
        R = (
            cv2.Rodrigues(np.array([0, 0, math.radians(az)]))[0]
            @ cv2.Rodrigues(np.array([0, math.radians(ay), 0]))[0]
            @ cv2.Rodrigues(np.array([math.radians(ax), 0, 0]))[0]
        )
        t = np.array([0.0, 0.0, 650.0 + 20 * k]) - R @ middle
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
        img = cv2.warpPerspective(tex, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=128)
        img = cv2.GaussianBlur(img, (3, 3), 0.7)
        p = folder / f"{name}_{k}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
    return paths


def test_calibrate_recovers_a_known_K(tmp_path, capsys):
    paths = synth_boards(tmp_path)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 200, np.uint8))
    out = tmp_path / "cal.yaml"
    rc = cli_main(
        [
            "calibrate",
            *paths,
            str(blank),
            "--rows",
            "6",
            "--cols",
            "9",
            "--square-mm",
            "25",
            "--out",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "no 9x6 board found" in captured.err and "blank.png" in captured.err
    assert "from 8 of 9 images" in captured.out
    cal = Calibration.load(out)
    assert cal.image_size == (640, 480)
    np.testing.assert_allclose(np.diag(cal.K)[:2], [800.0, 780.0], rtol=0.01)
    np.testing.assert_allclose(cal.K[:2, 2], [330.0, 235.0], atol=5.0)
    assert cal.meta["views"] == 8 and cal.meta["rms_px"] < 0.5
    assert not cal.rvec.any() and not cal.tvec.any()


def test_calibrate_errors_are_one_line(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((120, 160), 200, np.uint8))
    assert cli_main(["calibrate", str(blank), "--out", str(tmp_path / "c.yaml")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        err[-1].startswith("dronesem calibrate: found a 9x6 board") and "need at least 3" in err[-1]
    )
    assert not (tmp_path / "c.yaml").exists()

    notimg = tmp_path / "notes.txt"
    notimg.write_text("hello")
    assert cli_main(["calibrate", str(notimg)]) == 1
    assert "cannot read" in capsys.readouterr().err
    assert cli_main(["calibrate", str(tmp_path / "missing.png")]) == 1
    assert "no such image file" in capsys.readouterr().err

    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((60, 80), 200, np.uint8))
    assert cli_main(["calibrate", str(blank), str(small)]) == 1
    assert "is 80x60 px but the first image is 160x120" in capsys.readouterr().err

    assert cli_main(["calibrate", str(blank), "--rows", "1", "--cols", "6"]) == 1
    assert "at least 2" in capsys.readouterr().err


def test_calibrate_accepts_a_square_board(tmp_path, capsys):
    """A 7 x 7 inner-corner board (a chess board): its orientation in each view is
    ambiguous, which changes only that view's pose, not K. Views rendered at a
    known K, some turned by 90 and 180 degrees, give K back within 1 %."""
    K = np.array([[720.0, 0.0, 318.0], [0.0, 735.0, 244.0], [0.0, 0.0, 1.0]])
    poses = [(0, 0, 0), (25, 0, 0), (-25, 0, 90), (0, 25, 0), (0, -25, 180), (20, 20, 10),
             (-20, 15, -80), (15, -20, 95), (10, -25, 45)]
    paths = synth_boards(tmp_path, cols=7, rows=7, poses=poses, K=K, name="chess")
    out = tmp_path / "chess.yaml"
    rc = cli_main(["calibrate", *paths, "--rows", "7", "--cols", "7", "--square-mm", "25", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert f"from {len(poses)} of {len(poses)} images" in captured.out
    cal = Calibration.load(out)
    np.testing.assert_allclose([cal.fx, cal.fy, cal.cx, cal.cy], [720.0, 735.0, 318.0, 244.0], rtol=0.01)
    assert cal.meta["board"] == {"cols": 7, "rows": 7, "square_mm": 25.0}
    assert cal.meta["rms_px"] < 0.5


def test_calibrate_as_a_command(tmp_path):
    paths = synth_boards(tmp_path)[:4]
    out = tmp_path / "cal.yaml"
    r = subprocess.run(
        [sys.executable, "-m", "dronesem.cli", "calibrate", *paths, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stdout
    np.testing.assert_allclose(Calibration.load(out).K[0, 0], 800.0, rtol=0.03)
