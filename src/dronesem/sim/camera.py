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
import os
import time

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
        # The floor plan's light (generated worlds vary it); none: pybullet's default.
        self.light = dict(getattr(getattr(world, "plan", None), "lighting", None) or {})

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
            physicsClientId=self.world.client, **self.light,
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


# --- rendering in a process of its own ------------------------------------------------------------
class RenderProcess:
    """Renders in a child process with its own copy of the (static) world, so a
    slow render never holds up physics, sensors or MAVLink. The parent writes
    the drone's pose and the simulated time into shared memory; the child
    renders whenever a camera period of simulated time has passed and publishes
    the SimFrame on ``sim_camera`` itself."""

    def __init__(self, config: dict, fps: float):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.shared = ctx.Array("d", 6)  # x, y, z, yaw, sim t, valid
        self.stats = ctx.Array("d", 3)  # frames, render seconds, ready
        self.stop_event = ctx.Event()
        self.proc = ctx.Process(target=_render_main, name="sim-render", daemon=True,
                                args=(config, fps, self.shared, self.stats, self.stop_event, os.getpid()))
        self.proc.start()

    def update(self, pos, yaw: float, t: float) -> None:
        with self.shared.get_lock():
            self.shared[:] = [float(pos[0]), float(pos[1]), float(pos[2]), float(yaw), float(t), 1.0]

    @property
    def frames(self) -> int:
        return int(self.stats[0])

    @property
    def render_s(self) -> float:
        return float(self.stats[1])

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def close(self, timeout: float = 5.0) -> None:
        self.stop_event.set()
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)


def _render_main(config: dict, fps: float, shared, stats, stop_event, parent_pid: int) -> None:
    import logging
    import signal

    import pybullet as p

    from ..bus import Publisher
    from .world import World, load_floor_plan

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops it through stop_event
    log = logging.getLogger("dronesem.sim.render")
    client = p.connect(p.DIRECT)
    world = World(load_floor_plan(config["sim"]["world"]), client)
    world.build()
    sc, cam_cfg = config["sim"], config["camera"]
    cam = Camera(world, cam_cfg["width"], cam_cfg["height"], sc["camera_fov_deg"], sc["camera_pitch_deg"],
                 offset_fwd_m=sc["camera_offset_fwd_m"])
    pub = Publisher("sim_camera", config)
    period = 1.0 / fps
    next_t = 0.0
    stats[2] = 1.0
    try:
        while not stop_event.is_set():
            if os.getppid() != parent_pid:
                break  # the simulator died without stopping us
            with shared.get_lock():
                x, y, z, yaw, t, valid = shared[:]
            if not valid or t + 1e-9 < next_t:
                time.sleep(0.002)
                continue
            # Render the newest pose; frames that fell due meanwhile are dropped.
            next_t = max(next_t + period, t)
            t0 = time.perf_counter()
            frame = cam.frame(np.array([x, y, z]), yaw, time.time())
            stats[1] += time.perf_counter() - t0
            stats[0] += 1
            pub.send(frame)
    except Exception as e:  # say why in the log; the simulator reports the dead child
        log.exception("render process failed: %s", type(e).__name__)
    finally:
        pub.close()
        world.close()
        p.disconnect(client)
