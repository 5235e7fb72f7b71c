"""The simulated FPV camera: pybullet's TinyRenderer from the drone's camera pose.

Each render gives rgb, the depth buffer (linearised here to metres along the
optical axis) and the segmentation mask (pybullet object uid per pixel, -1 for
none). The intrinsics follow from the projection matrix: a vertical field of
view ``fov`` over ``height`` pixels gives ``fy = (height / 2) / tan(fov / 2)``;
pixels are square (the aspect ratio is width / height), so ``fx = fy``, and
the principal point is the image centre.
"""

from __future__ import annotations

import math

import numpy as np

from ..messages import SimFrame, SimObject
from .world import World

NEAR_M = 0.05
FAR_M = 30.0


def intrinsics(width: int, height: int, fov_deg: float) -> list[float]:
    fy = (height / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return [fy, fy, width / 2.0, height / 2.0]


def linearise_depth(buf: np.ndarray, near: float = NEAR_M, far: float = FAR_M) -> np.ndarray:
    """OpenGL depth buffer (0..1) -> metres along the optical axis."""
    buf = buf.astype(np.float64)
    return (far * near / (far - (far - near) * buf)).astype(np.float32)


class Camera:
    def __init__(self, world: World, width: int, height: int, fov_deg: float = 60.0, pitch_deg: float = 10.0,
                 offset_fwd_m: float = 0.12, offset_up_m: float = 0.04, min_pixels: int = 20):
        import pybullet as p

        self.p = p
        self.world = world
        self.width = int(width)
        self.height = int(height)
        self.fov_deg = fov_deg
        self.pitch = math.radians(pitch_deg)
        self.offset_fwd = offset_fwd_m
        self.offset_up = offset_up_m
        self.min_pixels = min_pixels
        self.K = intrinsics(self.width, self.height, fov_deg)
        self.proj = p.computeProjectionMatrixFOV(fov_deg, self.width / self.height, NEAR_M, FAR_M)
        self.frame_id = 0
        self._objects = {b.uid: b for b in world.objects()}

    def pose(self, pos: np.ndarray, yaw: float) -> tuple[list[float], list[float], list[float]]:
        c, s = math.cos(yaw), math.sin(yaw)
        eye = [pos[0] + c * self.offset_fwd, pos[1] + s * self.offset_fwd, pos[2] + self.offset_up]
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        fwd = [c * cp, s * cp, -sp]
        up = [c * sp, s * sp, cp]
        target = [eye[0] + fwd[0], eye[1] + fwd[1], eye[2] + fwd[2]]
        return eye, target, up

    def render(self, pos: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
        eye, target, up = self.pose(pos, yaw)
        view = self.p.computeViewMatrix(eye, target, up)
        _, _, rgba, depth, seg = self.p.getCameraImage(
            self.width, self.height, view, self.proj, renderer=self.p.ER_TINY_RENDERER,
            physicsClientId=self.world.client,
        )
        rgba = np.asarray(rgba, np.uint8).reshape(self.height, self.width, 4)
        depth = linearise_depth(np.asarray(depth, np.float32).reshape(self.height, self.width))
        seg = np.asarray(seg, np.int32).reshape(self.height, self.width)
        return np.ascontiguousarray(rgba[:, :, :3]), depth, seg, [float(v) for v in (*eye, yaw)]

    def frame(self, pos: np.ndarray, yaw: float, stamp: float, hide_uid: int | None = None) -> SimFrame:
        rgb, depth, seg, pose = self.render(pos, yaw)
        if hide_uid is not None:
            seg = np.where(seg == hide_uid, -1, seg).astype(np.int32)
        uids, counts = np.unique(seg, return_counts=True)
        objects = []
        for uid, n in zip(uids.tolist(), counts.tolist()):
            b = self._objects.get(uid)
            if b is None or n < self.min_pixels:
                continue
            objects.append(SimObject(uid=int(uid), class_name=b.class_name, dims_m=[float(v) for v in b.dims],
                                     center_world=[float(v) for v in b.center], yaw_world=float(b.yaw_rad)))
        self.frame_id += 1
        return SimFrame(
            frame_id=self.frame_id, width=self.width, height=self.height, intrinsics=list(self.K),
            pose_world=pose, objects=objects, src_stamp=stamp,
            rgb=rgb.tobytes(), depth=depth.tobytes(), seg=seg.tobytes(),
        )
