"""The `depth` process: Depth Anything V2 on the newest frame, in metres.

Paper §Depth Estimation: the model's relative inverse depth is min-max
normalised to [0, 1] for display; docs/architecture.md §6: metres come from one
place (``depth_metric.Converter``): scale and shift of the disparity fitted to the
front ToF over a window of recent frames (``depth_metric.TofFit``, default), an
affine map from the config, or a metric model's own metres, and the message says
which (``kind``, ``conversion``). The map is published at the frame's size so a bounding box in
frame pixels indexes it directly.

Stand-in (docs/architecture.md §9): with no weights and ``mode: sim``, the simulator's
depth buffer for the same frame_id, marked ``standin`` and
``conversion="ground-truth"``. Outside the simulator a missing model stops the
process at start with one line naming the path and how to get it.
"""

from __future__ import annotations

import collections
import os
import time
from pathlib import Path

import cv2
import numpy as np

from .. import models
from ..blobs import decode_jpeg, sim_depth
from ..bus import Publisher, SubMaster, Subscriber
from ..messages import Depth, Frame, SimFrame
from ..node import Node
from . import corridor, depth_metric, ground, surface_geometry
from .surface_net import SurfaceLoadError, SurfaceNet
from .calibration import FrameCameras, camera_pitch_deg

DTYPES = ("float16", "float32")


def pick_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def set_threads(n: int, device: str = "cpu") -> None:
    """torch's CPU threads for this process (``depth.threads``, ``detector.threads``;
    0 leaves torch's default). On a loaded 2-core machine two threads wait for
    each other in spin loops and a frame takes 10-50 times as long as with one."""
    n = int(n)
    if n < 0:
        raise ValueError(f"threads must be 0 (torch's default) or more, not {n}")
    if n > 0 and not str(device).startswith("cuda"):
        import torch

        torch.set_num_threads(n)


def _to_mm(metres: list[float | None]) -> list[int | None]:
    """A per-bearing list in m as the Depth message carries it: whole mm, None kept."""
    return [None if m is None else int(round(m * 1000)) for m in metres]


class DepthAnything:
    """Depth Anything V2 from a transformers save_pretrained folder."""

    def __init__(self, path: str | Path, input_size: int, device: str = "cpu", threads: int = 0):
        # A local folder only: never let a missing file turn into a hub download.
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        import torch

        set_threads(threads, device)
        from transformers import AutoImageProcessor, DepthAnythingForDepthEstimation

        self.torch = torch
        self.path = Path(path)
        self.device = device
        self.input_size = int(input_size)
        try:
            self.processor = AutoImageProcessor.from_pretrained(str(self.path))
            self.model = (
                DepthAnythingForDepthEstimation.from_pretrained(str(self.path)).to(device).eval()
            )
            # A metric head (sigmoid x max_depth) gives metres; a relative one disparity.
            self.metric = self.model.config.depth_estimation_type == "metric"
        except (
            Exception
        ) as e:  # transformers raises OSError, ValueError, KeyError... for a bad folder
            first = str(e).splitlines()[0] if str(e) else ""
            raise models.ModelLoadError(
                "depth",
                f"depth model {self.path} cannot be loaded as Depth Anything: "
                f"{type(e).__name__}: {first}",
            ) from e

    def __call__(self, bgr: np.ndarray) -> np.ndarray:
        """The raw map, float32, at the image's size: relative inverse depth (larger =
        nearer), or metres for a metric model (``self.metric``)."""
        torch = self.torch
        h, w = bgr.shape[:2]
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        s = self.input_size
        # The processor keeps the aspect ratio and rounds to multiples of the
        # patch size; ``size`` sets the short side (the paper's 518 by default).
        inputs = self.processor(images=rgb, return_tensors="pt", size={"height": s, "width": s})
        pixel_values = inputs["pixel_values"].to(self.device)
        with torch.inference_mode():
            pred = self.model(pixel_values=pixel_values).predicted_depth  # (1, h', w')
            pred = torch.nn.functional.interpolate(
                pred[:, None], size=(h, w), mode="bilinear", align_corners=False
            )[0, 0]
        return pred.float().cpu().numpy()


class DepthNode(Node):
    name = "depth"

    def __init__(
        self,
        config: dict,
        *,
        depth: Publisher | None = None,
        sm: SubMaster | None = None,
        sim_sub: Subscriber | None = None,
        **kw,
    ):
        self.rate_hz = float(config["depth"]["rate_hz"])
        super().__init__(config, **kw)
        d = config["depth"]
        self.cfg = d
        if d["dtype"] not in DTYPES:
            raise ValueError(f"depth.dtype {d['dtype']!r} is not one of {', '.join(DTYPES)}")
        if int(d["threads"]) < 0:
            raise ValueError(f"depth.threads {d['threads']}: use 0 (torch's default) or a number of threads")
        self._depth_pub, self._sm, self._sim_sub = depth, sm, sim_sub
        self.model: DepthAnything | None = None
        self.standin = False
        self.sim_frames: collections.OrderedDict[int, SimFrame] = collections.OrderedDict()
        self.last_key: tuple | None = None
        self.processed = 0
        self.last_ms = 0.0
        self.last_conversion = ""
        self.last_scale = 1.0  # tof-local: the last frame's ToF to map ratio at the beam
        self._cams = FrameCameras(config, keep=1)
        self.conv = depth_metric.Converter(d)  # set_metric once the model is loaded
        self.pitch_deg = camera_pitch_deg(config)  # the camera's tilt against the ToF beam
        self.tof_history: collections.deque[tuple[float, int | None]] = collections.deque(maxlen=256)
        self.floor = ground.FloorWindow.from_config(config)
        self.floor_cut: float | None = None  # the share of the last map cut to the floor (None: not applied)
        self.geometry = surface_geometry.mode_for(str(d["geometry"]), config.get("mode") == "sim")
        self.min_prob = float(d["surface_min_prob"])
        if not 0.0 <= self.min_prob < 1.0:
            raise ValueError(f"depth.surface_min_prob {self.min_prob}: use a share in [0, 1) (0.5 by default)")
        self.surface: SurfaceNet | None = None
        self.last_geometry: dict | None = None  # the shares of the last map put by geometry
        self.last_range: tuple[float, float] | None = None

    # --- setup -----------------------------------------------------------------------------
    def setup(self) -> None:
        st = models.status(self.config, "depth")
        if st.in_use == "model":
            device = pick_device(self.cfg["device"])
            self.log.info("loading depth model %s on %s", st.path, device)
            self.model = DepthAnything(st.path, self.cfg["input_size"], device, int(self.cfg["threads"]))
            try:
                self.conv.set_metric(self.model.metric)
            except ValueError as e:
                raise models.ModelLoadError("depth", f"{st.path}: {e}") from e
            self.info["model"] = {
                "role": "depth",
                "path": st.path,
                "standin": False,
                "device": device,
                "threads": int(self.cfg["threads"]),
                "head": "metric" if self.model.metric else "relative",
            }
            self._load_surface()
        elif st.in_use == "standin":
            self.standin = True
            self.log.warning("%s", st.line)
            self.info["model"] = {"role": "depth", "path": st.path, "standin": True, "why": st.line}
        else:
            models.stop_on_missing(self, "depth")
        self.pub = self.publisher("depth", self._depth_pub)
        topics = ["frames", "sensors"]
        self.sm = self.submaster(topics, self._sm)
        if self.standin:
            self.sim_sub = self.subscriber("sim_camera", self._sim_sub)

    def _load_surface(self) -> None:
        """The surface network for depth.geometry; without its file the depth network's
        map is used as it is (said once, and in info)."""
        if self.geometry == "none":
            return
        st = models.status(self.config, "depth_surface")
        if st.in_use != "model":
            self.log.warning("depth.geometry %s but no surface network: %s (%s)", self.geometry, st.note or
                             f"{st.path} missing", st.how_to_get)
            self.geometry = "none"
            self.info["geometry"] = {"mode": "none", "why": f"no surface network at {st.path}"}
            return
        try:
            self.surface = SurfaceNet(st.path, int(self.cfg["threads"]))
        except SurfaceLoadError as e:
            raise models.ModelLoadError("depth_surface", str(e)) from e
        self.info["geometry"] = {"mode": self.geometry, "surface_model": st.path}

    # --- metres, in one place -------------------------------------------------------------
    def _take_sensors(self) -> None:
        msgs = self.sm.msgs.get("sensors", [])
        for m in msgs:
            t = m.src_stamp if m.src_stamp is not None else m.stamp
            self.tof_history.append((float(t), m.tof_mm.front))
        self.floor.add_sensors(msgs)

    def front_tof_m(self, at: float | None = None) -> float | None:
        """The front ToF reading (m) taken nearest to ``at`` (the frame's capture time),
        if at most depth.tof_max_age_s from it; else (no ``at``, or stamps from
        another clock) the newest reading if it arrived at most that long ago."""
        max_age = float(self.cfg["tof_max_age_s"])
        if at is not None:
            best = min(self.tof_history, key=lambda r: abs(r[0] - at), default=None)
            if best is not None and abs(best[0] - at) <= max_age:
                return None if best[1] is None else best[1] / 1000.0
        sub = self.sm.subs["sensors"]
        msg, age = sub.latest, sub.age_s()
        if msg is None or age is None or age > max_age:
            return None
        mm = msg.tof_mm.front
        return None if mm is None else mm / 1000.0

    def beam_box(self, frame: Frame, w: int, h: int) -> tuple[float, float, float, float]:
        return depth_metric.tof_beam_box(self.camera_for(frame).K, w, h, float(self.cfg["tof_fov_deg"]),
                                         self.pitch_deg, float(self.cfg["tof_vfov_deg"]))

    def to_metres(self, raw: np.ndarray, frame: Frame) -> depth_metric.MetricDepth:
        """The model's raw map -> metres through ``depth_metric.Converter``: with
        tof-fit this frame's (beam disparity, 1/ToF depth) pair joins the window and
        the window's scale and shift convert the raw disparity (never the min-max
        normalised one, which is for display); with no fit yet (no recent ToF
        reading) the affine map, or a metric model's own metres. With tof-local a
        metric model's metres are rescaled by the ToF near the beam's depth, or
        kept as they are without a reading."""
        disp = self.conv.disparity(raw)
        finite = disp[np.isfinite(disp)]
        self.last_range = (float(finite.min()), float(finite.max())) if finite.size else None
        h, w = raw.shape
        t = frame.src_stamp if frame.src_stamp is not None else time.time()
        z = None
        if self.conv.conversion in ("tof-fit", "tof-local"):
            tof = self.front_tof_m(frame.src_stamp)
            if tof is not None:
                z = depth_metric.tof_camera_z(tof, float(self.cfg["tof_offset_fwd_m"]),
                                              float(self.cfg["tof_offset_up_m"]), self.pitch_deg)
        md = self.conv.convert(raw, self.beam_box(frame, w, h), z, t, disp=disp)
        if md.note and self.conv.conversion == "tof-fit":
            # tof-local without a reading near the beam is the network's own map, as it should be
            self.count_error("tof_fallback", f"depth scale not fitted ({md.note}): {md.conversion} map used")
        md.metres = self.floor_clamped(md.metres, frame)
        return md

    def floor_clamped(self, metres: np.ndarray, frame: Frame) -> np.ndarray:
        """The network's map with nothing beyond the floor (``depth.floor_clamp``,
        perception/ground.py), the camera's height from the down ToF. The
        simulator's true map (the stand-in) never needs it."""
        self.floor_cut = None
        if not self.cfg["floor_clamp"]:
            return metres
        K = self.camera_for(frame).K
        sy = metres.shape[0] / float(frame.height or metres.shape[0])
        out, self.floor_cut = ground.clamp_at_height(metres, float(K[1][1]) * sy, float(K[1][2]) * sy,
                                                     self.floor.height_m(frame.src_stamp), self.pitch_deg)
        return out

    def by_geometry(self, bgr: np.ndarray, metres: np.ndarray, frame: Frame) -> np.ndarray:
        """Floor and wall pixels where geometry puts them (``depth.geometry``,
        perception/surface_geometry.py), the camera's height from the down ToF."""
        self.last_geometry = None
        height = self.floor.height_m(frame.src_stamp)
        if self.surface is None or height is None:  # no down reading yet: the U-Net need not run
            return metres
        labels = self.surface(bgr, metres.shape, self.min_prob)
        out, self.last_geometry = surface_geometry.apply(
            metres, labels, self.camera_for(frame).K, frame.width or bgr.shape[1], frame.height or bgr.shape[0],
            height, self.pitch_deg, self.geometry)
        return out

    def _level_points(self, metres: np.ndarray, frame: Frame):
        """The map's points level from the camera (perception/corridor.py), with its
        half view in degrees: computed once a map for the corridor and the profile."""
        K = self.camera_for(frame).K
        sx = metres.shape[1] / float(frame.width or metres.shape[1])
        sy = metres.shape[0] / float(frame.height or metres.shape[0])
        fx, cx = float(K[0][0]) * sx, float(K[0][2]) * sx
        pts = corridor.level_points(metres, fx, float(K[1][1]) * sy, cx, float(K[1][2]) * sy, self.pitch_deg)
        return pts, corridor.half_view_deg(metres.shape[1], fx, cx)

    def corridor_ahead_mm(self, points) -> tuple[int, int] | None:
        """(forward, right) mm of the nearest surface in the drone's corridor ahead
        (perception/corridor.py), of the map's ``_level_points``."""
        width_mm, height_mm = corridor.corridor_mm(self.config)
        m = corridor.nearest_in(points, width_mm / 1000.0, height_mm / 1000.0)
        return None if m is None else (int(round(m[0] * 1000)), int(round(m[1] * 1000)))

    def free_profile_mm(self, points, half_deg: float) -> tuple[list[int | None], float]:
        """The map's free distance per bearing (perception/corridor.py ``profile``)
        and its step; ([], 0) when ``shield.profile_step_deg`` is 0."""
        s = self.config["shield"]
        step, width_mm = float(s["profile_step_deg"]), float(s["profile_width_mm"])
        if step <= 0 or width_mm <= 0:
            return [], 0.0
        free = corridor.profile_in(points, half_deg, width_mm / 1000.0,
                                   float(s["corridor_height_mm"]) / 1000.0, step)
        return _to_mm(free), step

    def scan_mm(self, points, half_deg: float) -> tuple[list[int | None], float]:
        """The map as a level range scan (perception/corridor.py ``scan_in``) and its
        step; ([], 0) when ``shield.scan_step_deg`` is 0."""
        s = self.config["shield"]
        step = float(s["scan_step_deg"])
        if step <= 0:
            return [], 0.0
        scan = corridor.scan_in(points, half_deg, float(s["corridor_height_mm"]) / 1000.0, step)
        return _to_mm(scan), step

    def camera_for(self, frame: Frame):
        return self._cams(frame)

    # --- loop -------------------------------------------------------------------------------
    def _take_sim(self) -> None:
        for m in self.sim_sub.drain():
            self.sim_frames[m.frame_id] = m
            while len(self.sim_frames) > 16:
                self.sim_frames.popitem(last=False)

    def step(self) -> None:
        self.sm.update(0)
        self._take_sensors()
        if self.standin:
            self._take_sim()
        frame = self.sm["frames"]
        if frame is None:
            return
        key = (frame.frame_id, frame.src_stamp)
        if key == self.last_key:
            return
        t0 = time.perf_counter()
        msg = self.standin_depth(frame) if self.standin else self.model_depth(frame)
        if msg is None:
            return
        self.last_key = key
        self.last_ms = (time.perf_counter() - t0) * 1000
        self.pub.send(msg)
        self.processed += 1
        self.info["depth"] = {
            "frames": self.processed,
            "ms": round(self.last_ms, 1),
            "kind": msg.kind,
            "conversion": msg.conversion,
            "note": self.last_conversion if self.last_conversion != msg.conversion else "",
            "floor_cut": None if self.floor_cut is None else round(self.floor_cut, 3),
            "geometry": None if self.last_geometry is None else {k: round(v, 3) for k, v in self.last_geometry.items()},
        }
        if msg.conversion == "tof-local":
            self.info["depth"]["tof_ratio"] = round(float(self.last_scale), 4)
        if msg.conversion == "tof-fit":
            fit = self.conv.fit
            self.info["depth"]["fit"] = {"scale": round(fit.scale, 6), "shift": round(fit.shift, 6),
                                         "pairs": len(fit.pairs), "inliers": fit.inliers}

    def _message(
        self, frame: Frame, metres: np.ndarray, kind: str, conversion: str, standin: bool
    ) -> Depth:
        dtype = self.cfg["dtype"]
        data = np.ascontiguousarray(metres, dtype=dtype)
        ahead, free_mm, free_step, scan, scan_step = None, [], 0.0, [], 0.0
        sh = self.config["shield"]
        wanted = any(float(sh[k]) > 0 for k in ("corridor_width_mm", "profile_step_deg", "scan_step_deg"))
        if kind == "metric" and metres.ndim == 2 and wanted:
            points, half_deg = self._level_points(metres, frame)
            ahead = self.corridor_ahead_mm(points)
            free_mm, free_step = self.free_profile_mm(points, half_deg)
            scan, scan_step = self.scan_mm(points, half_deg)
        ahead_mm, ahead_right_mm = ahead if ahead is not None else (None, None)
        return Depth(
            frame_id=frame.frame_id,
            width=data.shape[1],
            height=data.shape[0],
            dtype=dtype,
            scale=1.0,
            kind=kind,
            conversion=conversion,
            standin=standin,
            ahead_mm=ahead_mm,
            ahead_right_mm=ahead_right_mm,
            free_mm=free_mm,
            free_step_deg=free_step,
            scan_mm=scan,
            scan_step_deg=scan_step,
            data=data.tobytes(),
            src_stamp=frame.src_stamp,
        )

    def model_depth(self, frame: Frame) -> Depth | None:
        try:
            img = decode_jpeg(frame)
        except ValueError as e:
            self.count_error("decode", str(e))
            return None
        assert self.model is not None
        raw = self.model(img)
        md = self.to_metres(raw, frame)
        md.metres = self.by_geometry(img, md.metres, frame)
        self.last_conversion = md.note or md.conversion
        self.last_scale = md.scale
        return self._message(frame, md.metres, md.kind, md.conversion, False)

    def standin_depth(self, frame: Frame) -> Depth | None:
        sim = self.sim_frames.get(frame.frame_id)
        if sim is None:
            return None  # the render for this frame has not arrived (or was dropped)
        n = sim.width * sim.height * 4
        if len(sim.depth) != n:
            self.count_error(
                "sim_depth",
                f"sim frame {sim.frame_id}: depth has {len(sim.depth)} bytes, expected {n}",
            )
            return None
        gt = sim_depth(sim)
        if (sim.width, sim.height) != (frame.width, frame.height):
            gt = cv2.resize(gt, (frame.width, frame.height), interpolation=cv2.INTER_NEAREST)
        md = depth_metric.from_ground_truth(gt)
        return self._message(frame, md.metres, md.kind, md.conversion, True)


def main(config: dict) -> int:
    node = DepthNode(config)
    try:
        return node.run()
    except (models.ModelMissing, models.ModelLoadError) as e:
        node.log.error("%s", e)
        return 2
