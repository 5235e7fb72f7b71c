"""Per-frame time of each perception stage, with the real architectures (random
weights: the time does not depend on them):

- JPEG decode (cv2.imdecode) of a 320x240 and a 640x480 frame at quality 80;
- YOLO11n (ultralytics, built from yolo11n.yaml) predict at imgsz 320 and 640;
- Depth Anything V2-Small (transformers, DINOv2-small backbone) at 266 and 518 px;
- the conversion to metres of a 320x240 metric map (perception/depth_metric.py
  ``Converter``): the network's own metres (``model``), rescaled by the front
  ToF near the beam (``tof-local``, the default for a metric network) and a
  per-frame ToF fit (``tof-fit``);
- depth by geometry (perception/surface_geometry.py): the surface U-Net at 160x120
  and the floor and upright geometry on a 320x240 map;
- 3D boxes + Kalman tracking as the detector process runs them
  (dronesem.perception.detector_node.Lifter: median depth of each box in a
  metric depth map, back-projection, size and yaw rules, one filter per track,
  corners projected with P, DetectedObject messages) for 1, 10 and 50 objects,
  beside the same work with filterpy's generic predict/update per track for
  reference. Target: under 0.5 ms per frame for 10 objects.

Run: .venv/bin/python bench/perception.py [--quick] [--only decode,yolo,depth,convert,geometry,3d] [--json]
Times are the median over repeated runs (and the 90th percentile); the machine
runs other work too, so the median is the figure to compare.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

# ultralytics reads these at import: no downloads, no pip, settings in a temp folder.
os.environ["YOLO_OFFLINE"] = "1"
os.environ["YOLO_AUTOINSTALL"] = "0"
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("YOLO_VERBOSE", "False")
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="dronesem-bench-yolo-"))

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table, stats, timeit


ROOT = Path(__file__).resolve().parents[1]
SIZES = {320: (320, 240), 640: (640, 480)}
THREADS = os.cpu_count() or 1  # torch threads for the model stages (--threads)
CLASSES = [
    "chair",
    "couch",
    "person",
    "potted plant",
    "bed",
    "dining table",
    "tv",
    "bottle",
    "door",
    "fire extinguisher",
]


def scene(width: int, height: int) -> np.ndarray:
    """A recorded test frame of the project when there is one, else a synthetic room."""
    frame = ROOT / "tests" / "data" / "frames" / "frame_000.jpg"
    img = cv2.imread(str(frame)) if frame.exists() else None
    if img is None:
        rng = np.random.default_rng(0)
        img = np.zeros((480, 640, 3), np.uint8)
        img[:] = np.linspace(40, 200, 640, dtype=np.uint8)[None, :, None]
        for _ in range(30):
            x, y = int(rng.integers(0, 580)), int(rng.integers(0, 420))
            cv2.rectangle(img, (x, y), (x + 60, y + 50), rng.integers(0, 255, 3).tolist(), -1)
        img = cv2.add(img, rng.integers(0, 20, img.shape, dtype=np.uint8))
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


def bench_decode(quick: bool) -> list[dict]:
    rows = []
    for size, (w, h) in SIZES.items():
        jpeg = cv2.imencode(".jpg", scene(w, h), [cv2.IMWRITE_JPEG_QUALITY, 80])[1]
        buf = np.frombuffer(jpeg.tobytes(), np.uint8)
        ms = timeit(lambda: cv2.imdecode(buf, cv2.IMREAD_COLOR), 50 if quick else 300, warmup=5)
        rows.append(
            {"stage": "JPEG decode", "input": f"{w}x{h} q80 ({len(buf) // 1024} KiB)", **stats(ms)}
        )
    return rows


def bench_yolo(quick: bool) -> list[dict]:
    import torch
    from ultralytics import YOLO

    torch.manual_seed(0)
    model = YOLO("yolo11n.yaml")  # the architecture, random weights, nothing downloaded
    rows = []
    for size, (w, h) in SIZES.items():
        img = scene(w, h)

        def run(img=img, size=size):
            return model.predict(img, imgsz=size, conf=0.25, iou=0.45, device="cpu", verbose=False)

        run()
        # ultralytics sets torch's threads to cores - 1 when it picks the CPU (1 on a
        # 2-core machine); time it with the same threads as the other stages.
        torch.set_num_threads(THREADS)
        ms = timeit(run, 5 if quick else 20, warmup=1)
        rows.append(
            {
                "stage": "YOLO11n predict",
                "input": f"{w}x{h} frame, imgsz {size}",
                "threads": torch.get_num_threads(),
                **stats(ms),
            }
        )
    return rows


def bench_depth(quick: bool) -> list[dict]:
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    torch.set_num_threads(THREADS)
    torch.manual_seed(0)
    # Depth-Anything-V2-Small's sizes: DINOv2-small backbone, DPT neck and head.
    backbone = Dinov2Config(
        hidden_size=384,
        num_hidden_layers=12,
        num_attention_heads=6,
        intermediate_size=1536,
        patch_size=14,
        image_size=518,
        out_indices=[3, 6, 9, 12],
        reshape_hidden_states=False,
    )
    config = DepthAnythingConfig(
        backbone_config=backbone,
        patch_size=14,
        fusion_hidden_size=64,
        head_hidden_size=32,
        neck_hidden_sizes=[48, 96, 192, 384],
        reassemble_factors=[4, 2, 1, 0.5],
        depth_estimation_type="relative",
    )
    model = DepthAnythingForDepthEstimation(config).eval()
    params = sum(p.numel() for p in model.parameters()) / 1e6
    rows = []
    for side, n in ((266, 3 if quick else 10), (518, 2 if quick else 5)):
        x = torch.randn(1, 3, side, side)

        def run():
            with torch.inference_mode():
                model(pixel_values=x).predicted_depth

        ms = timeit(run, n, warmup=2)  # oneDNN builds its kernels on the first calls
        rows.append(
            {
                "stage": "Depth Anything V2-Small",
                "input": f"{side}x{side} ({params:.1f} M params)",
                "threads": torch.get_num_threads(),
                **stats(ms),
            }
        )
    return rows


def bench_convert(quick: bool) -> list[dict]:
    from dronesem.config import defaults
    from dronesem.perception import depth_metric

    dcfg = dict(defaults()["depth"])
    w, h = SIZES[320]
    metres = np.tile(np.linspace(0.5, 4.0, w, dtype=np.float32), (h, 1))
    K = np.array([[207.8, 0, w / 2], [0, 207.8, h / 2], [0, 0, 1.0]])
    box = depth_metric.tof_beam_box(K, w, h, float(dcfg["tof_fov_deg"]), 10.0, float(dcfg["tof_vfov_deg"]))
    rows = []
    for conversion in ("model", "tof-local", "tof-fit"):
        conv = depth_metric.Converter(dict(dcfg, conversion=conversion), metric=True)
        ms = timeit(lambda conv=conv: conv.convert(metres, box, 1.8, 0.0), 50 if quick else 300, warmup=5)
        rows.append({"stage": f"metres ({conversion})", "input": f"{w}x{h} metric map, ToF 1.8 m", **stats(ms)})
    return rows


def shipped_surface() -> Path:
    """The surface network the depth process loads in mode sim (models.py's role)."""
    from dronesem import models
    from dronesem.config import defaults

    return ROOT / models.configured_path(defaults(), "depth_surface", mode="sim")


def bench_geometry(quick: bool) -> list[dict]:
    """The surface network (the shipped one, models/surface-unet-sim.pt, or the default
    widths untrained without it) at 160 x 120 and the floor and upright geometry on a
    320 x 240 map, as the depth process runs them after the network."""
    import math

    import torch

    from dronesem.perception import surface_geometry, surface_net
    from dronesem.perception.ground import FloorView

    torch.manual_seed(0)
    shipped = shipped_surface()
    net = surface_net.SurfaceNet(shipped).net if shipped.is_file() else surface_net.build().eval()
    params = sum(p.numel() for p in net.parameters()) / 1e6
    img = scene(320, 240)

    def run_net():
        with torch.inference_mode():
            net(torch.from_numpy(surface_net.to_input(img))[None])

    ms = timeit(run_net, 10 if quick else 50, warmup=3)
    rows = [{"stage": "surface U-Net", "input": f"160x120 ({params:.2f} M params)",
             "threads": torch.get_num_threads(), **stats(ms)}]
    w, h = SIZES[320]
    labels = np.full((h, w), surface_geometry.WALL, np.uint8)
    labels[150:] = surface_geometry.FLOOR
    labels[110:170, 100:160] = surface_geometry.OBJECT
    metres = np.full((h, w), 2.0, np.float32)
    view = FloorView(1.0, math.radians(10.0))
    ms = timeit(lambda: surface_geometry.floor_and_walls(metres, labels, 207.8, 207.8, w / 2, h / 2, view),
                20 if quick else 100, warmup=3)
    rows.append({"stage": "geometry (upright)", "input": f"{w}x{h} map, floor, walls and a box", **stats(ms)})
    return rows


def _frames(n: int, width: int, height: int, count: int, seed: int = 0):
    """count frames of n tracked objects (Box2D lists) moving about in a width x
    height image, and a metric depth map of that size (0.5 to 5 m, noisy)."""
    from dronesem.perception.detector_node import Box2D

    rng = np.random.default_rng(seed)
    x1 = rng.uniform(0, 0.8 * width, n)
    y1 = rng.uniform(0, 0.75 * height, n)
    wh = np.stack([rng.uniform(0.03, 0.2, n) * width, rng.uniform(0.04, 0.25, n) * height], 1)
    swing = rng.uniform(2, 12, (n, 2))  # px: each box sways about its place, never leaves the image
    phase = rng.uniform(0, 2 * np.pi, (n, 2))
    names = [CLASSES[i % len(CLASSES)] for i in range(n)]
    out = []
    for k in range(count):
        xy = np.stack([x1, y1], 1) + swing * np.sin(k / 15.0 + phase) + rng.normal(0, 0.5, (n, 2))
        bboxes = np.concatenate([xy, xy + wh], 1).tolist()
        out.append([Box2D(bboxes[i], 0.8, i % len(CLASSES), names[i], i) for i in range(n)])
    u = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :]
    v = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
    depth = 0.5 + 4.5 * (0.5 * u + 0.5 * v) + rng.normal(0, 0.02, (height, width)).astype(np.float32)
    return out, depth.astype(np.float32)


def bench_3d(quick: bool, count: int | None = None) -> list[dict]:
    from filterpy.kalman import KalmanFilter

    from dronesem.perception import depth_metric, kalman
    from dronesem.perception.calibration import Calibration
    from dronesem.perception.detector_node import Lifter
    from dronesem.perception.geometry import estimate_box, project
    from dronesem.perception.priors import Priors

    priors = Priors.load(ROOT / "configs" / "priors.yaml")
    base = Calibration.load(ROOT / "configs" / "calibration.yaml")
    count = count or (300 if quick else 2000)
    rows = []
    for size, (w, h) in SIZES.items():
        cal = base.scaled(w, h)
        for n in (1, 10, 50):
            frames, depth = _frames(n, w, h, count + 1)
            lifter = Lifter(priors, "median", 1.0)
            lifter.objects(frames[0], depth, cal, 0.0)
            it = iter(enumerate(frames[1:], 1))

            def run():
                k, boxes = next(it)
                lifter.objects(boxes, depth, cal, k / 30.0)

            ms = timeit(run, count, warmup=0)
            rows.append(
                {
                    "stage": "3D boxes + Kalman (detector's Lifter)",
                    "input": f"{n} objects, {w}x{h} depth map and K",
                    "objects": n,
                    "image": size,
                    **stats(ms),
                }
            )
    # Reference: the same work with the per-box estimator and filterpy's generic
    # KalmanFilter.predict/update per track (shared F per dt, Q, R, H), at 320.
    cal = base.scaled(*SIZES[320])
    for n in (1, 10, 50):
        frames, depth = _frames(n, *SIZES[320], (count // 4) + 1)
        filters = []
        for b2 in frames[0]:
            z = depth_metric.region_value(depth, b2.bbox, "median")
            b = estimate_box(b2.bbox, b2.class_name, z, cal.K, priors)
            kf = KalmanFilter(dim_x=11, dim_z=7)
            kf.x = np.concatenate([kalman.measurement(b), np.zeros(4)])
            kf.P, kf.Q, kf.R, kf.H = kalman.P0.copy(), kalman.Q, kalman.R, kalman.H
            filters.append(kf)
        F = np.eye(11)
        F[[0, 1, 2, 6], [7, 8, 9, 10]] = 1 / 30.0
        it = iter(frames[1:])

        def run_ref():
            boxes = next(it)
            for b2, kf in zip(boxes, filters):
                z = depth_metric.region_value(depth, b2.bbox, "median")
                b = estimate_box(b2.bbox, b2.class_name, z, cal.K, priors)
                kf.predict(F=F)
                kf.update(kalman.measurement(b))
                project(b.corners(), cal.P)

        ms = timeit(run_ref, count // 4, warmup=0)
        rows.append(
            {
                "stage": "  reference: per box, filterpy predict/update per track",
                "input": f"{n} objects, 320x240 depth map and K",
                "objects": n,
                "image": 320,
                "reference": "filterpy",
                **stats(ms),
            }
        )
    return rows


def main() -> int:
    global THREADS
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    p.add_argument(
        "--threads",
        type=int,
        default=THREADS,
        help="torch threads for YOLO and depth (default: cores)",
    )
    p.add_argument(
        "--only",
        default="decode,yolo,depth,convert,geometry,3d",
        help="comma-separated stages: decode, yolo, depth, convert, geometry, 3d (default all)",
    )
    args = p.parse_args()
    import torch

    THREADS = max(1, args.threads)
    torch.set_num_threads(THREADS)
    load_start = os.getloadavg()[0]

    stages = {"decode": bench_decode, "yolo": bench_yolo, "depth": bench_depth, "convert": bench_convert,
              "geometry": bench_geometry, "3d": bench_3d}
    chosen = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in chosen if s not in stages]
    if bad:
        print(
            f"bench/perception.py: unknown stage {bad[0]!r}; choose from {', '.join(stages)}",
            file=sys.stderr,
        )
        return 2
    rows = []
    for s in chosen:
        rows += stages[s](args.quick)
    inputs = {
        "torch_threads": THREADS,
        "load_avg_1min": f"{load_start:.1f} at start, {os.getloadavg()[0]:.1f} at end",
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "weights": "random (timing only)" + ("; the surface U-Net the shipped one"
                                              if "geometry" in chosen and shipped_surface().is_file() else ""),
        "repetitions": "quick" if args.quick else "full",
    }
    print_table(
        "dronesem perception, per frame",
        ["stage", "input", "threads", "median ms", "p90 ms", "runs"],
        [
            [
                r["stage"],
                r["input"],
                r.get("threads", 1),
                f"{r['median_ms']:.3f}",
                f"{r['p90_ms']:.3f}",
                r["runs"],
            ]
            for r in rows
        ],
        inputs,
    )
    target = next(
        (
            r
            for r in rows
            if r["stage"].startswith("3D boxes + Kalman")
            and r.get("objects") == 10
            and r.get("image") == 320
        ),
        None,
    )
    if target is not None:
        ok = target["median_ms"] < 0.5
        print(
            f"target: 3D boxes + Kalman for 10 objects under 0.5 ms per frame: "
            f"{target['median_ms']:.3f} ms, {'met' if ok else 'NOT met'}"
        )
    if args.json:
        emit_json(
            {
                "inputs": inputs,
                "results": rows,
                "target_3d_10_objects_ms": 0.5,
                "target_met": None if target is None else target["median_ms"] < 0.5,
            }
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
