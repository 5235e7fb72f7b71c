"""Training and evaluation data rendered by the simulator (docs/architecture.md §8, §11).

Frames are rendered with the simulator's own camera (``sim.camera.Camera``:
RGB, depth in metres along the optical axis, a segmentation mask of body uids)
from the poses the drone flies: 0.6-1.4 m high (lower over the pad), the
camera pitched a few degrees around its mounting angle, any yaw, in the open,
near walls, in doorways, looking at furniture and at the pad. Each frame is
written in the layouts the trainers read:

    <root>/images/<split>/<name>.jpg    JPEG at the camera node's quality (80)
    <root>/labels/<split>/<name>.txt    YOLO: class cx cy w h (normalised), from the mask
    <root>/depth/<split>/<name>.png     16-bit PNG, millimetres (0: no surface)
    <root>/surface/<split>/<name>.png   8-bit PNG, what each pixel shows (SURFACES: floor, wall, ...)
    <root>/meta/<split>.jsonl           one line per frame: world, pose, K, front/down ToF,
                                        the true [h, w, l] of each labelled object
    <root>/data.yaml                    class names for ultralytics

Labels come from the segmentation mask: every object of the detector's classes
(``worldgen.CLASSES``, the priors' classes plus the landing pad) with at least
``MIN_PIXELS`` visible pixels and a visible extent of ``MIN_SIDE_PX`` both ways
gets the box around its visible pixels.

``check_split`` reads a split back and reports every image, label or depth
file that is corrupt by its name, so trainers skip it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import worldgen

JPEG_QUALITY = 80  # the camera node's camera.jpeg_quality
MIN_PIXELS = 40
MIN_SIDE_PX = 5
# A box whose visible extent covers less than this share of the object's whole
# projected extent (clipped to the image) is a sliver behind an occluder: no label.
MIN_VISIBLE = 0.2
# What each pixel of a frame shows, by the world body's kind (sim/world.py ``Body.kind``):
# surface/<split>/<name>.png holds the index, for the depth error per surface of
# ``eval perception``. 0: nothing (beyond the far plane).
SURFACES = ("none", "floor", "ceiling", "wall", "object", "pad")
DRONE_CLEARANCE_M = 0.3  # how close to walls and furniture a pose may be


@dataclass
class Pose:
    """Where the drone (its centre) is: x, y, z (m), yaw (rad); and the camera pitch (deg, down)."""

    x: float
    y: float
    z: float
    yaw: float
    pitch_deg: float
    mode: str = "free"

    @property
    def pos(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])


@dataclass
class Item:
    """One frame of a split on disk."""

    name: str
    image: Path
    label: Path | None
    depth: Path | None
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # class cx cy w h
    surface: Path | None = None  # the SURFACES index per pixel (8-bit PNG), where rendered


# --- poses -----------------------------------------------------------------------------------------
def _footprints(plan) -> list[tuple[float, float, float]]:
    """(x, y, radius) of every object: a circle around its footprint."""
    return [(o.x, o.y, math.hypot(o.dims[1], o.dims[2]) / 2) for o in plan.objects]


def is_free(plan, x: float, y: float, clearance: float = DRONE_CLEARANCE_M, circles=None) -> bool:
    """A drone at (x, y) touches no wall (it is in a room, clear of its walls, or in
    a doorway) and no object."""
    inside = False
    m = clearance + plan.wall_thickness / 2
    for r in plan.rooms:
        if r.x0 + m <= x <= r.x1 - m and r.y0 + m <= y <= r.y1 - m:
            inside = True
            break
    if not inside:
        for d in plan.doors:
            along, across = (y, x) if d.axis == "x" else (x, y)
            if abs(across - d.line) <= m + 0.05 and abs(along - d.center) <= d.width / 2 - clearance:
                inside = True
                break
    if not inside:
        return False
    for ox, oy, r in circles if circles is not None else _footprints(plan):
        if math.hypot(x - ox, y - oy) < r + clearance:
            return False
    return True


def _height(rng: np.random.Generator, low: bool = False) -> float:
    return float(rng.uniform(0.3, 0.8) if low else rng.uniform(0.6, 1.4))


def _pitch(rng: np.random.Generator, base: float) -> float:
    return float(base + rng.uniform(-5.0, 5.0))


def sample_poses(plan, rng: np.random.Generator, n: int, pitch_deg: float = 10.0,
                 tries: int = 200, pad_share: float = 0.2, pad_max_m: float = 3.5) -> list[Pose]:
    """n poses a flying drone takes in this plan: free (any room, any yaw), near a
    wall, in a doorway, facing an object, facing the pad (``pad_share`` of them,
    from 0.6 m to ``pad_max_m``; the other modes keep their proportions)."""
    if not 0.0 <= pad_share < 1.0:
        raise ValueError(f"pad_share {pad_share}: must be in [0, 1)")
    circles = _footprints(plan)
    modes = ["free", "wall", "door", "object", "pad"]
    others = np.array([0.3, 0.15, 0.15, 0.2]) / 0.8 * (1.0 - pad_share)
    weights = np.append(others, pad_share if plan.pad is not None else 0.0)
    out: list[Pose] = []
    guard = 0
    while len(out) < n and guard < n * tries:
        guard += 1
        mode = modes[int(rng.choice(len(modes), p=weights / weights.sum()))]
        pose = _one_pose(plan, rng, mode, pitch_deg, circles, pad_max_m)
        if pose is not None:
            out.append(pose)
    return out


def _one_pose(plan, rng, mode: str, pitch_deg: float, circles, pad_max_m: float = 3.5) -> Pose | None:
    yaw = float(rng.uniform(-math.pi, math.pi))
    low = False
    if mode == "free" or mode == "wall":
        r = plan.rooms[int(rng.integers(len(plan.rooms)))]
        if mode == "wall":
            side = int(rng.integers(4))
            off = plan.wall_thickness / 2 + rng.uniform(DRONE_CLEARANCE_M, 0.7)
            x = rng.uniform(r.x0, r.x1) if side < 2 else (r.x0 + off if side == 2 else r.x1 - off)
            y = rng.uniform(r.y0, r.y1) if side >= 2 else (r.y0 + off if side == 0 else r.y1 - off)
        else:
            x, y = rng.uniform(r.x0, r.x1), rng.uniform(r.y0, r.y1)
    elif mode == "door":
        if not plan.doors:
            return None
        d = plan.doors[int(rng.integers(len(plan.doors)))]
        along = d.center + rng.uniform(-0.2, 0.2) * d.width
        across = d.line + rng.uniform(-1.0, 1.0)
        x, y = (across, along) if d.axis == "x" else (along, across)
        normal = 0.0 if d.axis == "x" else math.pi / 2
        yaw = normal + (math.pi if rng.random() < 0.5 else 0.0) + rng.uniform(-1.0, 1.0)
    else:
        if mode == "pad":
            tx, ty = plan.pad.x, plan.pad.y
            dist = rng.uniform(0.6, pad_max_m)
            low = rng.random() < 0.3
        else:
            if not plan.objects:
                return None
            o = plan.objects[int(rng.integers(len(plan.objects)))]
            tx, ty = o.x, o.y
            dist = rng.uniform(0.8, 4.0)
        a = rng.uniform(-math.pi, math.pi)
        x, y = tx + dist * math.cos(a), ty + dist * math.sin(a)
        yaw = math.atan2(ty - y, tx - x) + rng.uniform(-0.45, 0.45)
    if not is_free(plan, x, y, circles=circles):
        return None
    z = _height(rng, low)
    pitch = _pitch(rng, pitch_deg + (8.0 if low and mode == "pad" else 0.0))
    return Pose(float(x), float(y), z, (yaw + math.pi) % (2 * math.pi) - math.pi, pitch, mode)


def walk_poses(plan, rng: np.random.Generator, length: int, step_m: float = 0.12, pitch_deg: float = 10.0,
               start: Pose | None = None) -> list[Pose]:
    """A flight: ``length`` consecutive poses (a 4 Hz depth rate at ~0.5 m/s), straight
    ahead with a slow turn, turning away from walls and furniture."""
    circles = _footprints(plan)
    if start is None:
        first = sample_poses(plan, rng, 1, pitch_deg)
        if not first:
            return []
        start = first[0]
    x, y, z, yaw = start.x, start.y, start.z, start.yaw
    rate = rng.uniform(-0.15, 0.15)
    out = []
    for _ in range(length):
        out.append(Pose(x, y, z, yaw, pitch_deg, "walk"))
        for _try in range(12):
            nx, ny = x + step_m * math.cos(yaw), y + step_m * math.sin(yaw)
            if is_free(plan, nx, ny, circles=circles) and is_free(plan, nx + 0.5 * math.cos(yaw),
                                                                  ny + 0.5 * math.sin(yaw), 0.15, circles):
                x, y = nx, ny
                break
            yaw += rng.choice([-1, 1]) * rng.uniform(0.5, 1.2)
            rate = -rate
        yaw = (yaw + rate + math.pi) % (2 * math.pi) - math.pi
        z = float(np.clip(z + rng.normal(0, 0.02), 0.6, 1.4))
    return out


# --- rendering -------------------------------------------------------------------------------------
def boxes_from_seg(seg: np.ndarray, classes_by_uid: dict[int, int], min_pixels: int = MIN_PIXELS,
                   min_side: int = MIN_SIDE_PX, full: dict[int, tuple] | None = None,
                   min_visible: float = MIN_VISIBLE, uids_out: list | None = None) -> np.ndarray:
    """(N, 5) [class, cx, cy, w, h] normalised, around each labelled uid's visible pixels.
    ``full``: uid -> the object's whole projected box (x1, y1, x2, y2) px, for the
    visible-share test. ``uids_out``: a list that receives each row's uid."""
    h, w = seg.shape
    uids, counts = np.unique(seg, return_counts=True)
    rows = []
    for uid, n in zip(uids.tolist(), counts.tolist()):
        cls = classes_by_uid.get(uid)
        if cls is None or n < min_pixels:
            continue
        ys, xs = np.nonzero(seg == uid)
        x1, x2, y1, y2 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        if min(x2 - x1, y2 - y1) < min_side:
            continue
        fb = (full or {}).get(uid)
        if fb is not None:
            fa = max(fb[2] - fb[0], 0.0) * max(fb[3] - fb[1], 0.0)
            if fa > 0 and (x2 - x1) * (y2 - y1) < min_visible * fa:
                continue
        rows.append([cls, (x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h])
        if uids_out is not None:
            uids_out.append(int(uid))
    return np.array(rows, dtype=np.float64).reshape(-1, 5)


class Renderer:
    """A floor plan built in its own pybullet client, its camera and its ToF model."""

    def __init__(self, plan, width: int = 320, height: int = 240, fov_deg: float = 60.0, seed: int = 0,
                 tof_noise_mm: float = 10.0, tof_noise_per_m: float = 5.0, tof_fov_deg: float = 25.0):
        import pybullet as p

        from .camera import Camera
        from .receiver import TofModel
        from .world import World

        self.p = p
        self.client = p.connect(p.DIRECT)
        self.world = World(plan, self.client)
        self.world.build()
        self.camera = Camera(self.world, width, height, fov_deg)
        self.tof = TofModel(self.client, np.random.default_rng(seed), tof_noise_mm, tof_noise_per_m, tof_fov_deg)
        self.classes_by_uid = {}
        for b in self.world.objects():
            k = worldgen.class_index(b.class_name)
            if k is not None:
                self.classes_by_uid[b.uid] = k

    def projected_boxes(self, pose: Pose) -> dict[int, tuple[float, float, float, float]]:
        """uid -> the whole projected box of each labelled object (its 3D box's 8
        corners, clipped to the image); objects reaching behind the camera are left out."""
        cam = self.camera
        cam.pitch = math.radians(pose.pitch_deg)
        eye, target, _up = cam.pose(pose.pos, pose.yaw)
        eye = np.asarray(eye)
        fwd = np.asarray(target) - eye
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        right = np.array([s, -c, 0.0])
        down = np.cross(fwd, right)
        fx, fy, cx, cy = cam.K
        out = {}
        signs = np.array([[a, b, d] for a in (-1, 1) for b in (-1, 1) for d in (-1, 1)], float)
        for uid in self.classes_by_uid:
            body = self.world.bodies[uid]
            hh, ww, ll = body.dims
            cyaw, syaw = math.cos(body.yaw_rad), math.sin(body.yaw_rad)
            local = signs * np.array([ll / 2, ww / 2, hh / 2])
            pts = np.stack([local[:, 0] * cyaw - local[:, 1] * syaw, local[:, 0] * syaw + local[:, 1] * cyaw,
                            local[:, 2]], 1) + np.asarray(body.center)
            rel = pts - eye
            z = rel @ fwd
            if (z < 0.05).any():
                continue
            u = cx + fx * (rel @ right) / z
            v = cy + fy * (rel @ down) / z
            out[uid] = (max(float(u.min()), 0.0), max(float(v.min()), 0.0),
                        min(float(u.max()), float(cam.width)), min(float(v.max()), float(cam.height)))
        return out

    def render(self, pose: Pose):
        self.camera.pitch = math.radians(pose.pitch_deg)
        rgb, depth, seg, _ = self.camera.render(pose.pos, pose.yaw)
        raw, truth = self.tof.read(pose.pos, pose.yaw)
        return rgb, depth, seg, raw, truth

    def close(self) -> None:
        self.world.close()
        self.p.disconnect(self.client)


def write_data_yaml(root: Path, splits: Iterable[str]) -> Path:
    import yaml

    data = {"names": {i: n for i, n in enumerate(worldgen.CLASSES)}, "nc": len(worldgen.CLASSES)}
    for s in splits:
        data[s] = f"images/{s}"
    path = root / "data.yaml"
    text = ("# Rendered by scripts/make_dataset.py (dronesem.sim.dataset). ultralytics resolves\n"
            "# the splits against this file's folder when it is given by its absolute path.\n")
    path.write_text(text + yaml.safe_dump(data, sort_keys=False))
    return path


def surface_map(seg: np.ndarray, kinds: dict[int, str]) -> np.ndarray:
    """The SURFACES index of each pixel of a segmentation mask, from each body's kind."""
    out = np.zeros(seg.shape, np.uint8)
    for uid in np.unique(seg):
        kind = kinds.get(int(uid))
        if kind in SURFACES:
            out[seg == uid] = SURFACES.index(kind)
    return out


def read_surface(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    """A frame's surface map, or None where it does not decode or does not fit the frame."""
    import cv2

    s = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if s is None or s.dtype != np.uint8 or s.shape[:2] != tuple(shape) or int(s.max()) >= len(SURFACES):
        return None
    return s


def write_frame(root: Path, split: str, name: str, rgb: np.ndarray, depth_m: np.ndarray, boxes: np.ndarray,
                meta: dict, surface: np.ndarray | None = None) -> None:
    import cv2

    for sub in ("images", "labels", "depth") + (("surface",) if surface is not None else ()):
        (root / sub / split).mkdir(parents=True, exist_ok=True)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "images" / split / f"{name}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    mm = np.where(np.isfinite(depth_m), np.clip(np.round(depth_m * 1000.0), 0, 65535), 0).astype(np.uint16)
    cv2.imwrite(str(root / "depth" / split / f"{name}.png"), mm)
    if surface is not None:
        cv2.imwrite(str(root / "surface" / split / f"{name}.png"), surface)
    (root / "labels" / split / f"{name}.txt").write_text(
        "".join(f"{int(b[0])} {b[1]:.6f} {b[2]:.6f} {b[3]:.6f} {b[4]:.6f}\n" for b in boxes))
    with open(root / "meta" / f"{split}.jsonl", "a") as f:
        f.write(json.dumps({"name": name, **meta}) + "\n")


def _visible_depth_m(depth_m: np.ndarray, seg: np.ndarray, uid: int) -> float | None:
    z = depth_m[(seg == uid) & np.isfinite(depth_m)]
    return round(float(np.median(z)), 4) if z.size else None


def render_plan(plan, root: Path, split: str, prefix: str, poses: list[Pose], seed: int = 0,
                sequence: int | None = None, width: int = 320, height: int = 240, fov_deg: float = 60.0) -> int:
    """Render the poses in the plan and write them; returns the number of frames."""
    from ..link import codec

    r = Renderer(plan, width, height, fov_deg, seed)
    kinds = {uid: b.kind for uid, b in r.world.bodies.items()}
    try:
        for i, pose in enumerate(poses):
            rgb, depth, seg, raw, truth = r.render(pose)
            uids: list[int] = []
            boxes = boxes_from_seg(seg, r.classes_by_uid, full=r.projected_boxes(pose), uids_out=uids)
            front = raw[0] if raw[0] not in (codec.TOF_OUT_OF_RANGE,) and 30 <= raw[0] <= 4000 else None
            down = raw[5] if 30 <= raw[5] <= 4000 else None
            meta = {
                "world": Path(plan.source).name, "mode": pose.mode, "frame": i,
                "pose": [round(pose.x, 4), round(pose.y, 4), round(pose.z, 4), round(pose.yaw, 5)],
                "pitch_deg": round(pose.pitch_deg, 3), "K": [round(v, 4) for v in r.camera.K],
                "offset_fwd_m": r.camera.offset_fwd, "offset_up_m": r.camera.offset_up,
                "tof_front_m": None if front is None else front / 1000.0,
                "tof_front_true_m": None if not math.isfinite(truth[0]) else round(float(truth[0]), 4),
                "tof_down_m": None if down is None else down / 1000.0,
            }
            # Each labelled object, line by line: its true size (for the 3D size error) and the
            # median depth of its visible pixels, the distance its box should be placed at.
            meta["objects"] = [{"class": r.world.bodies[u].class_name,
                                "dims": [round(float(v), 4) for v in r.world.bodies[u].dims],
                                "z_m": _visible_depth_m(depth, seg, u)} for u in uids]
            if sequence is not None:
                meta["sequence"] = sequence
            write_frame(root, split, f"{prefix}_{i:04d}", rgb, depth, boxes, meta, surface_map(seg, kinds))
        return len(poses)
    finally:
        r.close()


# --- reading back ----------------------------------------------------------------------------------
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp")


def _check_label(path: Path, nc: int) -> np.ndarray:
    rows = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 5:
            raise ValueError(f"line {k}: {len(parts)} values, expected 5 (class cx cy w h)")
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise ValueError(f"line {k}: not numbers: {line.strip()!r}") from None
        c = vals[0]
        if c != int(c) or not 0 <= c < nc:
            raise ValueError(f"line {k}: class {parts[0]} is not one of 0..{nc - 1}")
        if not all(0.0 <= v <= 1.0 for v in vals[1:]) or vals[3] <= 0 or vals[4] <= 0:
            raise ValueError(f"line {k}: box {parts[1:]} is not normalised to 0..1")
        rows.append(vals)
    return np.array(rows, dtype=np.float64).reshape(-1, 5)


def check_split(root: str | Path, split: str, nc: int | None = None, need_depth: bool = False,
                log=print) -> tuple[list[Item], list[tuple[Path, str]]]:
    """Every readable frame of a split, and (path, why) for every corrupt file, each
    reported through ``log`` by its name and skipped. A missing label file means no
    objects (as ultralytics reads it); a missing depth map skips the frame only when
    ``need_depth``."""
    import cv2

    root = Path(root)
    nc = len(worldgen.CLASSES) if nc is None else nc
    img_dir = root / "images" / split
    if not img_dir.is_dir():
        raise FileNotFoundError(f"{img_dir}: no such folder (a dataset has images/<split>/)")
    good, bad = [], []
    for img in sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_EXT):
        name = img.stem
        arr = cv2.imread(str(img), cv2.IMREAD_COLOR)
        if arr is None or arr.size == 0:
            bad.append((img, "image does not decode"))
            log(f"skipped {img}: image does not decode")
            continue
        label = root / "labels" / split / f"{name}.txt"
        boxes = np.zeros((0, 5))
        if label.exists():
            try:
                boxes = _check_label(label, nc)
            except (ValueError, UnicodeDecodeError) as e:
                bad.append((label, str(e)))
                log(f"skipped {label}: {e}")
                continue
        depth = root / "depth" / split / f"{name}.png"
        if depth.exists():
            d = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
            why = ""
            if d is None:
                why = "depth map does not decode"
            elif d.dtype != np.uint16 or d.shape[:2] != arr.shape[:2]:
                why = f"depth map is {d.dtype} {d.shape}, expected uint16 {arr.shape[:2]}"
            if why:
                bad.append((depth, why))
                log(f"skipped {depth}: {why}")
                continue
        elif need_depth:
            bad.append((depth, "no depth map"))
            log(f"skipped {img}: no depth map {depth}")
            continue
        surface = root / "surface" / split / f"{name}.png"
        good.append(Item(name, img, label if label.exists() else None, depth if depth.exists() else None, boxes,
                         surface if surface.exists() else None))
    return good, bad


def read_meta(root: str | Path, split: str) -> dict[str, dict]:
    path = Path(root) / "meta" / f"{split}.jsonl"
    out = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                m = json.loads(line)
                out[m["name"]] = m
    return out


def read_depth_mm(path: Path) -> np.ndarray:
    """A 16-bit millimetre PNG -> float32 metres (0 stays 0: no surface)."""
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise ValueError(f"{path}: depth map does not decode")
    return d.astype(np.float32) / 1000.0


def iter_sequences(items: list[Item], meta: dict[str, dict]) -> Iterator[list[Item]]:
    """Items grouped by their meta ``sequence`` (in frame order); items without one
    are one sequence each."""
    groups: dict = {}
    for it in items:
        m = meta.get(it.name, {})
        key = (m.get("world"), m.get("sequence")) if m.get("sequence") is not None else ("", it.name)
        groups.setdefault(key, []).append(it)
    for key in sorted(groups, key=str):
        yield sorted(groups[key], key=lambda it: meta.get(it.name, {}).get("frame", 0))
