"""Perception: camera, depth and detector processes, and the 3D maths they share.

- ``geometry``: back-projection, size and yaw rules, corners and projection (docs/architecture.md §5)
- ``kalman``: one Kalman filter per track (paper's state, Q and R)
- ``calibration``: K, distortion, pose and P from ``configs/calibration.yaml``
- ``priors``: class size priors from ``configs/priors.yaml``
- ``depth_metric``: the paper's region depth and the one conversion to metres (docs/architecture.md §6)
"""
