"""The `detector` process: YOLO with persistent track ids, 3D boxes, a Kalman
filter per track (paper §Object Detection, §3D Bounding Box Estimation).

Per frame: ultralytics ``model.track(persist=True)`` (its own tracker,
ByteTrack by default) gives boxes, scores, classes and track ids; each box is
placed in 3D at the region depth (median by default) of the depth map of the
same frame, or, when that depth does not come within ``detector.depth_wait_s``,
the depth captured nearest in time to the frame, at most
``detector.depth_max_age_s`` apart (``depth_frame_id`` says which one was
used); a Kalman filter per track id smooths it; its 8 corners are projected
with P for drawing.

Stand-in (docs/architecture.md §9): with ``detector.ground_truth: true`` (or no
weights) and ``mode: sim``, boxes come from the simulator's segmentation mask and
object list for the same frame_id (class names), marked ``standin``; the 3D and
Kalman code path is the same, sizes included (the priors and rules, not the
true sizes).
"""

from __future__ import annotations

import collections
import importlib.util
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import models
from ..blobs import decode_jpeg, depth_map
from ..bus import Publisher, SubMaster, Subscriber
from ..config import resolve_path
from ..messages import Depth, DetectedObject, Detections, Frame, SimFrame
from ..node import Node
from . import depth_metric, ground
from .calibration import Calibration, FrameCameras, camera_pitch_deg
from .depth_node import pick_device, set_threads
from .geometry import estimate_boxes, project_boxes
from .kalman import Tracks3D, measurements
from .priors import Priors


@dataclass
class Box2D:
    """One tracked 2D detection, before 3D."""

    bbox: list[float]  # [x1, y1, x2, y2] px in the frame
    score: float
    class_id: int
    class_name: str
    track_id: int | None = None
    # The true [h, w, l] when known (the simulator's ground truth), for evaluation only:
    # the 3D box is always sized by the paper's priors and rules (docs/architecture.md §5).
    dims_m: list[float] | None = None


class Lifter:
    """Tracked 2D boxes + a metric depth map -> DetectedObjects with 3D boxes, Kalman
    state and projected corners: the project's one 3D estimator
    (docs/architecture.md §5), run by the detector process and by the benchmark
    (bench/perception.py). One instance per detector: it owns the tracks.

    Per frame, all boxes at once: the region depth of each box
    (``depth_metric.region_value``), the paper's equations
    (``geometry.estimate_boxes``), one Kalman step for every tracked box (``Tracks3D.step_arrays``,
    which also drops tracks unseen for ``max_age_s``) and one projection of the
    shown boxes, the filtered one where a track has a filter, with P. Every box
    is sized by the priors and rules, the stand-in's too (its true sizes are
    not used). A box without a usable depth (none, or not > 0) stays 2D; a track id seen twice
    in one frame is filtered for its first box only."""

    def __init__(self, priors: Priors | None, region: str = "median", max_age_s: float = 1.0,
                 ground_min_ratio: float = ground.DEFAULT_MIN_RATIO):
        self.priors = priors
        self.region = region
        self.ground_min_ratio = ground_min_ratio
        self.tracks = Tracks3D(max_age_s)

    def objects(
        self, boxes: list[Box2D], depth: np.ndarray | None, cal: Calibration, t: float,
        view: ground.FloorView | None = None,
    ) -> list[DetectedObject]:
        """``view``: the camera's height and tilt over the floor; with it, a box standing
        on the floor is placed where its bottom edge meets the floor (perception/ground.py)
        unless the depth map puts it much nearer."""
        out = [
            DetectedObject(
                bbox=[float(v) for v in b.bbox],
                score=float(b.score),
                class_id=int(b.class_id),
                class_name=b.class_name,
                track_id=b.track_id,
            )
            for b in boxes
        ]
        rows: list[int] = []
        zs: list[float] = []
        sources: list[str] = []  # where each placed box's depth came from: "region" or "floor"
        if depth is not None:
            region = [depth_metric.region_value(depth, b.bbox, self.region) for b in boxes]
            fused, placed = ground.fuse_boxes(
                [b.bbox for b in boxes], [b.class_name for b in boxes], region,
                float(cal.K[1, 1]), float(cal.K[1, 2]), depth.shape[0], view, self.ground_min_ratio)
            for i, (z, src) in enumerate(zip(fused, placed)):
                if math.isfinite(z) and z > 0:
                    rows.append(i)
                    zs.append(z)
                    sources.append(src)
        if not rows:
            self.tracks.step_arrays(t, [], _NO_MEASUREMENTS)  # ages the tracks out
            return out
        centers, dims, yaws = estimate_boxes(
            np.array([boxes[i].bbox for i in rows], dtype=np.float64),
            [boxes[i].class_name for i in rows], np.array(zs), cal.K, self.priors)
        tracked, ids, seen = [], [], set()
        for j, i in enumerate(rows):
            tid = boxes[i].track_id
            if tid is not None and tid not in seen:
                seen.add(tid)
                tracked.append(j)
                ids.append(tid)
        if len(tracked) == len(rows):  # the usual frame: every box tracked
            states = self.tracks.step_arrays(t, ids, measurements(centers, dims, yaws))
            sc, sd, sy = states[:, :3], states[:, [4, 3, 5]], states[:, 6]
        else:
            Z = measurements(centers[tracked], dims[tracked], yaws[tracked]) if tracked else _NO_MEASUREMENTS
            states = self.tracks.step_arrays(t, ids, Z)
            sc, sd, sy = centers.copy(), dims.copy(), yaws.copy()
            if tracked:
                sc[tracked], sd[tracked], sy[tracked] = states[:, :3], states[:, [4, 3, 5]], states[:, 6]
        corners = project_boxes(sc, sd, sy, cal.P)
        drawable = np.isfinite(corners).all(axis=(1, 2)).tolist()  # NaN: a corner behind the camera
        state_of = dict(zip(tracked, states.tolist()))
        for j, (i, z, c, d, y, corner, ok, src) in enumerate(
                zip(rows, zs, sc.tolist(), sd.tolist(), sy.tolist(), corners.tolist(), drawable, sources)):
            obj = out[i]
            obj.center_m, obj.dims_m, obj.yaw_rad, obj.distance_m = c, d, y, float(z)
            obj.placed_by = src
            st = state_of.get(j)
            if st is not None:
                obj.state = st
            if ok:
                obj.corners_px = corner
        return out


_NO_MEASUREMENTS = np.empty((0, 7))


class YoloTracker:
    """ultralytics YOLO (any YOLO .pt) with its persistent tracker."""

    def __init__(
        self, path: str | Path, conf: float, iou: float, imgsz: int, tracker: str, device: str,
        threads: int = 0,
    ):
        # Never reach for the network at run time (asset downloads, pip installs).
        os.environ.setdefault("YOLO_OFFLINE", "1")
        os.environ.setdefault("YOLO_AUTOINSTALL", "0")
        if importlib.util.find_spec("lap") is None:
            # ultralytics' trackers import it on the first frame and would try to pip install it.
            raise models.ModelLoadError(
                "detector", "the YOLO tracker needs the lap package: pip install lap==0.5.13"
            )
        from ultralytics import YOLO

        set_threads(threads, device)
        self.path = Path(path)
        try:
            self.model = YOLO(str(self.path))
        except Exception as e:  # ultralytics raises many kinds for a bad file
            raise models.ModelLoadError(
                "detector",
                f"detector model {self.path} cannot be loaded as YOLO weights: "
                f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}",
            ) from e
        self.conf, self.iou, self.imgsz, self.device = conf, iou, imgsz, device
        t = resolve_path(tracker)
        # A tracker yaml given as a path; otherwise one of ultralytics' own names.
        self.tracker = str(t) if t.is_file() else tracker
        self.names: dict[int, str] = dict(self.model.names)

    def warm_up(self, width: int, height: int) -> None:
        """One blank frame through the tracker: ultralytics builds its predictor,
        fuses the layers and imports the tracker on the first call (2.4 s here
        against 0.04 s a frame after it; beyond the detector's watchdog on a
        loaded laptop), so that happens in setup, where startup_s allows for it.
        The tracker is reset after it: ByteTrack confirms a new track at once only
        on its first frame, which must be the camera's."""
        self(np.zeros((int(height), int(width), 3), np.uint8))
        for tracker in getattr(self.model.predictor, "trackers", None) or ():
            tracker.reset()

    def __call__(self, bgr: np.ndarray) -> list[Box2D]:
        r = self.model.track(
            bgr,
            persist=True,
            conf=self.conf,
            iou=self.iou,
            imgsz=self.imgsz,
            tracker=self.tracker,
            device=self.device,
            verbose=False,
        )[0]
        b = r.boxes
        if b is None or len(b) == 0:
            return []
        xyxy = b.xyxy.cpu().numpy()
        conf = b.conf.cpu().numpy()
        cls = b.cls.cpu().numpy().astype(int)
        ids = b.id.cpu().numpy().astype(int).tolist() if b.id is not None else [None] * len(xyxy)
        names = r.names or self.names
        return [
            Box2D(
                [float(v) for v in xyxy[i]],
                float(conf[i]),
                int(cls[i]),
                str(names.get(int(cls[i]), cls[i])),
                ids[i],
            )
            for i in range(len(xyxy))
        ]


class SimBoxes:
    """Stand-in detector: boxes from the simulator's segmentation mask, with the
    true class names and sizes, the object uid as the track id."""

    def __init__(self, class_names: list[str], min_pixels: int = 20, min_side_px: float = 3.0):
        self.class_ids = {n: i for i, n in enumerate(class_names)}
        self.min_pixels = min_pixels
        # A detector does not see a sliver of an occluded object a pixel or two wide.
        self.min_side_px = min_side_px

    def class_id(self, name: str) -> int:
        if name not in self.class_ids:
            self.class_ids[name] = len(self.class_ids)
        return self.class_ids[name]

    def __call__(self, sim: SimFrame, width: int, height: int) -> list[Box2D]:
        n = sim.width * sim.height
        if len(sim.seg) != n * 4:
            raise ValueError(
                f"sim frame {sim.frame_id}: seg has {len(sim.seg)} bytes, expected {n * 4}"
            )
        seg = np.frombuffer(sim.seg, np.int32).reshape(sim.height, sim.width)
        sx, sy = width / sim.width, height / sim.height
        out = []
        for obj in sim.objects:
            ys, xs = np.nonzero(seg == obj.uid)
            if len(xs) < self.min_pixels:
                continue  # not in view, or a sliver
            if min(xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()) < self.min_side_px:
                continue  # measured in rendered pixels, before scaling to the frame
            x1, x2 = float(xs.min()) * sx, float(xs.max() + 1) * sx
            y1, y2 = float(ys.min()) * sy, float(ys.max() + 1) * sy
            out.append(
                Box2D(
                    [x1, y1, x2, y2],
                    1.0,
                    self.class_id(obj.class_name),
                    obj.class_name,
                    int(obj.uid),
                    dims_m=[float(v) for v in obj.dims_m],
                )
            )
        return out


def _key(msg) -> tuple:
    return (msg.frame_id, msg.src_stamp)


class DetectorNode(Node):
    name = "detector"

    def __init__(
        self,
        config: dict,
        *,
        detections: Publisher | None = None,
        sm: SubMaster | None = None,
        sim_sub: Subscriber | None = None,
        depth_sub: Subscriber | None = None,
        **kw,
    ):
        self.rate_hz = float(config["detector"]["rate_hz"])
        super().__init__(config, **kw)
        self.cfg = config["detector"]
        if int(self.cfg["threads"]) < 0:
            raise ValueError(f"detector.threads {self.cfg['threads']}: use 0 (torch's default) or a number of threads")
        if self.cfg["ground_contact"] not in ground.MODES:
            raise ValueError(f"detector.ground_contact {self.cfg['ground_contact']!r}: use one of "
                             f"{', '.join(ground.MODES)}")
        if not 0.0 <= float(self.cfg["ground_min_ratio"]) <= 1.0:
            raise ValueError(f"detector.ground_min_ratio {self.cfg['ground_min_ratio']}: use a share from 0 to 1")
        self._pub, self._sm, self._sim_sub, self._depth_sub = detections, sm, sim_sub, depth_sub
        self.detector: YoloTracker | None = None
        self.sim_boxes: SimBoxes | None = None
        self.standin = False
        self.depths: collections.deque[Depth] = collections.deque(maxlen=8)
        self.sim_frames: collections.OrderedDict[int, SimFrame] = collections.OrderedDict()
        self._cams = FrameCameras(config, keep=9)
        self.last_key: tuple | None = None
        self.processed = 0
        self.floor = ground.FloorWindow.from_config(config)

    def setup(self) -> None:
        priors = Priors.load(self.config["calibration"]["priors"])
        self.lifter = Lifter(
            priors, self.config["depth"]["region"], float(self.cfg["track_max_age_s"]),
            float(self.cfg["ground_min_ratio"]),
        )
        self._down_rad = math.radians(camera_pitch_deg(self.config))
        st = models.status(self.config, "detector")
        if st.in_use == "model":
            device = pick_device(self.cfg["device"])
            self.log.info("loading detector %s on %s", st.path, device)
            self.detector = YoloTracker(
                st.path,
                float(self.cfg["conf"]),
                float(self.cfg["iou"]),
                int(self.cfg["imgsz"]),
                self.cfg["tracker"],
                device,
                int(self.cfg["threads"]),
            )
            self.detector.warm_up(self.config["camera"]["width"], self.config["camera"]["height"])
            self.info["model"] = {
                "role": "detector",
                "path": st.path,
                "standin": False,
                "device": device,
                "threads": int(self.cfg["threads"]),
                "classes": len(self.detector.names),
            }
        elif st.in_use == "standin":
            self.standin = True
            self.sim_boxes = SimBoxes(priors.names())
            self.log.warning("%s", st.line)
            self.info["model"] = {
                "role": "detector",
                "path": st.path,
                "standin": True,
                "why": st.line,
            }
        else:
            models.stop_on_missing(self, "detector")
        self.pub = self.publisher("detections", self._pub)
        self.sm = self.submaster(["frames", "sensors"], self._sm)
        # Its own subscriber, drained every step: a SubMaster keeps only the newest
        # message of a large stream, and the depth of an older frame may be the match.
        self.depth_sub = self.subscriber("depth", self._depth_sub)
        if self.standin:
            self.sim_sub = self.subscriber("sim_camera", self._sim_sub)

    # --- inputs ------------------------------------------------------------------------------
    def _take_depth(self, msgs) -> None:
        for m in msgs:
            self.depths.append(m)

    def _take_sim(self) -> None:
        for m in self.sim_sub.drain():
            self.sim_frames[m.frame_id] = m
            while len(self.sim_frames) > 16:
                self.sim_frames.popitem(last=False)

    def _exact_depth(self, frame: Frame) -> Depth | None:
        key = _key(frame)
        for d in reversed(self.depths):
            if _key(d) == key:
                return d
        return None

    def depth_for(self, frame: Frame) -> Depth | None:
        """The depth of this frame, waiting up to depth_wait_s while the depth
        process is alive; else the one captured nearest in time to the frame, if
        at most depth_max_age_s apart; else None (the objects then have no 3D box)."""
        d = self._exact_depth(frame)
        if d is not None:
            return d
        sub = self.depth_sub
        wait = float(self.cfg["depth_wait_s"])
        if wait > 0 and sub.alive:
            deadline = time.monotonic() + wait
            while True:
                left_ms = int((deadline - time.monotonic()) * 1000)
                if left_ms <= 0:
                    break
                m = sub.recv(left_ms)
                if m is None:
                    break
                self.depths.append(m)
                if _key(m) == _key(frame):
                    return m
                # The depth process works on the newest frame: once it has
                # answered a frame captured at or after this one, this one's
                # depth is never coming.
                if (
                    frame.src_stamp is not None
                    and m.src_stamp is not None
                    and m.src_stamp >= frame.src_stamp
                ):
                    break
        if not self.depths:
            return None
        if frame.src_stamp is None:
            return self.depths[-1]
        # The depth captured nearest in time to this frame, if near enough.
        best = min(
            (d for d in self.depths if d.src_stamp is not None),
            key=lambda d: abs(frame.src_stamp - d.src_stamp),
            default=None,
        )
        if best is not None and abs(frame.src_stamp - best.src_stamp) <= float(
            self.cfg["depth_max_age_s"]
        ):
            return best
        return None

    def camera_for(self, frame: Frame) -> Calibration:
        return self._cams(frame)

    def floor_view(self, frame: Frame, depth_msg: Depth) -> ground.FloorView | None:
        """The camera's height over the floor at the frame's capture
        (``ground.FloorWindow``: the down ToF) and its tilt, when the boxes of this
        frame are to be placed by their floor contact; else None.
        The vehicle's own pitch is not added: the simulator's camera does not pitch
        with the vehicle, and a real one's pitch stays within a few degrees in slow flight."""
        if not ground.applies(self.cfg["ground_contact"], network_depth=not depth_msg.standin):
            return None
        height = self.floor.height_m(frame.src_stamp)
        return None if height is None else ground.FloorView(height, self._down_rad)

    # --- loop ------------------------------------------------------------------------------------
    def step(self) -> None:
        self.sm.update(0)
        self.floor.add_sensors(self.sm.msgs.get("sensors", ()))
        self._take_depth(self.depth_sub.drain())
        if self.standin:
            self._take_sim()
        frame = self.sm["frames"]
        if frame is None or _key(frame) == self.last_key:
            return
        msg = self.process(frame)
        if msg is not None:
            self.last_key = _key(frame)
            self.pub.send(msg)

    def process(self, frame: Frame) -> Detections | None:
        t0 = time.perf_counter()
        if self.standin:
            sim = self.sim_frames.get(frame.frame_id)
            if sim is None:
                return None  # its render has not arrived yet: try again next step
            try:
                boxes = self.sim_boxes(sim, frame.width, frame.height)
            except ValueError as e:
                self.count_error("sim_seg", str(e))
                self.last_key = _key(frame)
                return None
        else:
            try:
                img = decode_jpeg(frame)
            except ValueError as e:
                self.count_error("decode", str(e))
                self.last_key = _key(frame)
                return None
            boxes = self.detector(img)
        t1 = time.perf_counter()
        depth_msg = self.depth_for(frame) if boxes else None
        t_wait = time.perf_counter()
        depth = None
        if depth_msg is not None:
            if depth_msg.kind != "metric":
                self.count_error(
                    "relative_depth", "depth is relative (no metric conversion): no 3D boxes"
                )
                depth_msg = None
            else:
                try:
                    depth = depth_map(depth_msg)
                except ValueError as e:
                    self.count_error("depth_shape", str(e))
                    depth_msg = None
                if depth is not None and depth.shape != (frame.height, frame.width):
                    # A depth map of another size: scale the boxes' frame to it.
                    depth = _resize(depth, frame.width, frame.height)
        elif boxes:
            self.count_error(
                "no_depth", "no depth for this frame within depth_max_age_s: 2D boxes only"
            )
        t = frame.src_stamp if frame.src_stamp is not None else time.time()
        view = self.floor_view(frame, depth_msg) if depth is not None else None
        objects = self.lifter.objects(boxes, depth, self.camera_for(frame), t, view)
        t2 = time.perf_counter()
        self.processed += 1
        self.info["detector"] = {
            "frames": self.processed,
            "objects": len(objects),
            "tracks": len(self.lifter.tracks),
            "detect_ms": round((t1 - t0) * 1000, 1),
            "depth_wait_ms": round((t_wait - t1) * 1000, 1),
            "lift_ms": round((t2 - t_wait) * 1000, 2),
            # how many boxes were placed by their floor contact, and from what camera height
            "floor_placed": sum(o.placed_by == "floor" for o in objects),
            "camera_height_m": round(view.height_m, 3) if view is not None else None,
        }
        return Detections(
            frame_id=frame.frame_id,
            objects=objects,
            depth_frame_id=depth_msg.frame_id if depth_msg is not None else None,
            width=frame.width,
            height=frame.height,
            standin=self.standin,
            src_stamp=frame.src_stamp,
        )


def _resize(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)


def main(config: dict) -> int:
    node = DetectorNode(config)
    try:
        return node.run()
    except (models.ModelMissing, models.ModelLoadError) as e:
        node.log.error("%s", e)
        return 2
