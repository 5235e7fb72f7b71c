# Camera calibration for the 3D boxes (docs/architecture.md §5, paper §Camera Calibration Parameters).
# Written by `dronesem calibrate IMAGES...` (OpenCV chessboard, Zhang's method);
# these defaults are the paper's.
#
# K: the paper's intrinsic matrix (px). Its principal point (360.6, 245.2) sits at
#   the centre of a 720x480 frame, the size an analogue FPV receiver delivers, so
#   image_size is taken to be 720x480. Frames of another size use K scaled to them.
# dist: Brown-Conrady k1 k2 p1 p2 k3. The paper computed them but left them
#   uncorrected and did not publish them: zeros.
# rvec, tvec: the pose in P = K [R | t], R = Rodrigues(rvec). The 3D boxes live in
#   the camera frame, so the identity pose (zeros) gives the paper's P = K [I | 0],
#   as in its published code.
image_size: [720, 480]   # [width, height] px the calibration was made at
K:
  - [1356.29847, 0.0, 360.59406]
  - [0.0, 1437.35719, 245.234035]
  - [0.0, 0.0, 1.0]
dist: [0.0, 0.0, 0.0, 0.0, 0.0]
rvec: [0.0, 0.0, 0.0]
tvec: [0.0, 0.0, 0.0]
