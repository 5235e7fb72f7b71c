"""LLM scenes: J_k exactly as the pipeline builds it, with the teacher's label
(docs/architecture.md §12).

A :class:`SceneMaker` holds one floor plan in its own pybullet client and
observes a pose the way the running system does in the simulator:

- the six ToF readings from the simulator's ``TofModel`` (cone, noise,
  range) become a ``Sensors`` message as the ``sensors`` process makes it
  (``codec.tof_valid``: out of range is None);
- the camera's render (``sim.camera.Camera``) goes through the depth stand-in
  (``depth_metric.from_ground_truth``, the ``depth.dtype`` map), the detector
  stand-in (``SimBoxes``, then ``Lifter``: 3D boxes and a Kalman filter per
  track) and the VLM stand-in (``vlm.standin.describe``);
- ``decide.structured_input.build`` turns them into J_k with the config's
  shield offsets, as the orchestrator does.

Poses come from short teacher-led flights (:meth:`SceneMaker.rollouts`): a
random start in a random room (a share of them close to a wall, so the
shield's cases appear), then every decision period the pose moves by the
teacher's command, with noise injected on some steps so the set also holds
the off-route states a student visits. The kinematics are simple (the command
is applied for one period, turns included); the IMU reads the commanded
accelerations and turn rate with the simulator's noise.

With ``teacher="rule"`` the rule policy leads and labels the flights instead,
and J_k carries its exploration state before each decision (``llm.memory:
rule``, the ``memory`` key; the compact form's ``mode`` line): the data for a
student that explores the way the rule policy does.

One scene is one JSON line: ``input`` (J_k text), ``label`` (the teacher's
``{vx, vy, vz, yaw}``), ``why`` (which rule gave it), ``objects`` (the
detections, for the rule policy), ``world``, ``pose`` [x, y, altitude,
yaw_deg] and ``room``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import msgspec
import numpy as np

from ..decide.structured_input import StructuredInput, build, dumps
from ..link import codec
from ..messages import Depth, DetectedObject, Detections, Scene, Sensors, Tof
from ..sim.world import FloorPlan
from .teacher import Label, Teacher, TeacherParams, round_label, wrap_pi

GRAVITY = 9.81
TEACHERS = ("planner", "rule")
# The fields of a detection the rule policy reads; the Kalman state and the
# projected corners are left out of the file.
OBJECT_FIELDS = ("bbox", "score", "class_id", "class_name", "track_id", "center_m", "dims_m", "yaw_rad",
                 "distance_m")


@dataclass
class Observation:
    sensors: Sensors
    detections: Detections
    scene: Scene
    depth: Depth
    j: StructuredInput


def object_record(o: DetectedObject) -> dict:
    d = msgspec.to_builtins(o)
    return {k: d[k] for k in OBJECT_FIELDS}


def rule_label(d, decimals: tuple, mode: str, teacher: str = "rule") -> Label:
    """The label of a decision ``d`` (a ``RuleDecision``) of the rule policy made from
    the state ``mode``, or of the frontier policy (``teacher="frontier"``) from the way."""
    vx, vy, vz, yaw = round_label(d.vx, d.vy, d.vz, d.yaw, decimals)
    return Label(vx, vy, vz, yaw, f"{teacher} {mode}")


def scene_line(j: StructuredInput, label: Label, objects, world: str, plan: FloorPlan, x: float, y: float,
               alt: float, yaw: float) -> dict:
    """One scene line: J_k, its label and where it was (``yaw``: world, rad), and
    the depth map's corridor ahead (``j.ahead``, null without a depth map), which
    the rule policy reads beside J_k's clearances."""
    return {
        "input": dumps(j.data), "label": label.as_dict(), "why": label.why,
        "objects": [object_record(o) for o in objects],
        "ahead": list(j.ahead) if j.ahead is not None else None,
        "world": world, "pose": [round(x, 3), round(y, 3), round(alt, 3), round(math.degrees(yaw), 1)],
        "room": plan.room_at(x, y),
    }


def objects_from_record(items: list[dict]) -> list[DetectedObject]:
    return [msgspec.convert(o, DetectedObject) for o in items]


def ahead_from_record(scene: dict) -> tuple[int, int] | None:
    """A scene line's corridor ahead; None in files written before it was kept."""
    a = scene.get("ahead")
    return (int(a[0]), int(a[1])) if a else None


class SceneMaker:
    """One floor plan in a pybullet client of its own: ``observe`` a pose,
    ``rollouts`` for scenes. ``close()`` when done."""

    def __init__(self, config: dict, plan: FloorPlan, seed: int = 0, world_name: str = "",
                 params: TeacherParams | None = None):
        import pybullet as p

        from ..perception.calibration import load_camera
        from ..perception.detector_node import Lifter, SimBoxes
        from ..perception.priors import Priors
        from ..sim.camera import Camera
        from ..sim.receiver import TofModel
        from ..sim.world import World

        self.p = p
        self.config = config
        self.plan = plan
        self.world_name = world_name or plan.source
        self.rng = np.random.default_rng(seed)
        sc, cam = config["sim"], config["camera"]
        self.client = p.connect(p.DIRECT)
        try:
            self.world = World(plan, self.client)
            self.world.build()
            self.tof = TofModel(self.client, self.rng, sc["tof_noise_mm"], sc["tof_noise_per_m"], sc["tof_fov_deg"])
            self.camera = Camera(self.world, cam["width"], cam["height"], sc["camera_fov_deg"],
                                 sc["camera_pitch_deg"], offset_fwd_m=sc["camera_offset_fwd_m"])
        except BaseException:
            p.disconnect(self.client)
            raise
        self.teacher = Teacher(plan, config, params)
        self.priors = Priors.load(config["calibration"]["priors"])
        self.boxes = SimBoxes(self.priors.names())
        self.cal = load_camera(config, self.camera.width, self.camera.height, self.camera.K)
        self._lifter_cls = Lifter
        self.new_flight()
        self.half_height = float(sc["vehicle"]["height_m"]) / 2

    def new_flight(self) -> None:
        """A fresh detector state (Kalman tracks), as after a take-off."""
        self.lifter = self._lifter_cls(self.priors, self.config["depth"]["region"],
                                       float(self.config["detector"]["track_max_age_s"]))

    def close(self) -> None:
        self.world.close()
        try:
            self.p.disconnect(self.client)
        except Exception:  # already disconnected
            pass

    # --- one observation ------------------------------------------------------------------------
    def observe(self, x: float, y: float, alt: float, yaw: float, t: float,
                accel=(0.0, 0.0, GRAVITY), gyro=(0.0, 0.0, 0.0), memory: str | None = None) -> Observation:
        """The inputs the orchestrator would hold at this pose (``yaw``: world,
        rad, counter-clockwise), and J_k built from them."""
        from ..perception import depth_metric
        from ..perception.detector_node import depth_map  # the detector's own decoding of the map
        from ..vlm import standin

        cfg, sc = self.config, self.config["sim"]
        pos = np.array([x, y, alt + self.half_height])
        raw, _ = self.tof.read(pos, yaw)
        acc = [float(a + self.rng.normal(0.0, sc["accel_noise"])) for a in accel]
        gyr = [float(g + self.rng.normal(0.0, sc["gyro_noise"])) for g in gyro]
        sensors = Sensors(tof_mm=Tof(**{s: codec.tof_valid(v) for s, v in zip(codec.TOF_ORDER, raw)}),
                          accel_mps2=acc, gyro_rps=gyr, src_stamp=t)
        frame = self.camera.frame(pos, yaw, t)
        gt = np.frombuffer(frame.depth, np.float32).reshape(frame.height, frame.width)
        md = depth_metric.from_ground_truth(gt)
        data = np.ascontiguousarray(md.metres, dtype=cfg["depth"]["dtype"])
        depth = Depth(frame_id=frame.frame_id, width=data.shape[1], height=data.shape[0],
                      dtype=cfg["depth"]["dtype"], scale=1.0, kind=md.kind, conversion=md.conversion,
                      standin=True, data=data.tobytes(), src_stamp=t)
        boxes = self.boxes(frame, frame.width, frame.height)
        objects = self.lifter.objects(boxes, depth_map(depth) if boxes else None, self.cal, t)
        det = Detections(frame_id=frame.frame_id, objects=objects, depth_frame_id=frame.frame_id,
                         width=frame.width, height=frame.height, standin=True, src_stamp=t)
        scene = Scene(description=standin.describe(det, depth), frame_id=frame.frame_id, objects=objects,
                      standin=True, src_stamp=t)
        return Observation(sensors, det, scene, depth, build(sensors, det, scene, depth, cfg, memory=memory))

    def record(self, obs: Observation, x: float, y: float, alt: float, yaw: float, rule=None
               ) -> tuple[dict, object]:
        """The scene line of an observation, labelled by the planner, or with ``rule``
        (a :class:`RulePolicy` that has followed this flight) by the rule policy."""
        if rule is None:
            lab = self.teacher.label(x, y, yaw, obs.j.adjusted)
        else:
            mode = rule.memory()
            lab = rule_label(rule.decide(obs.j.adjusted, list(obs.detections.objects), self.config,
                                         ahead=obs.j.ahead),  # as the orchestrator decides
                             self.teacher.decimals, mode)
        return scene_line(obs.j, lab, obs.detections.objects, self.world_name, self.plan, x, y, alt, yaw), lab

    # --- poses ---------------------------------------------------------------------------------
    def random_pose(self, near_wall: bool = False) -> tuple[float, float, float, float]:
        """A free pose in a random room: at least 0.3 m from any obstacle, or
        0.17-0.3 m from one with ``near_wall``; altitude 0.8-1.6 m."""
        route = self.teacher.route
        lo, hi = (0.17, 0.3) if near_wall else (0.3, 99.0)
        for _ in range(2000):
            room = self.plan.rooms[int(self.rng.integers(len(self.plan.rooms)))]
            x = float(self.rng.uniform(room.x0, room.x1))
            y = float(self.rng.uniform(room.y0, room.y1))
            c = route.clearance_m(x, y)
            if lo <= c < hi and route.start_cell(x, y) is not None:
                return x, y, float(self.rng.uniform(0.8, 1.6)), float(self.rng.uniform(-math.pi, math.pi))
        raise RuntimeError(f"{self.world_name}: found no free pose to start from")

    def rollouts(self, n_scenes: int, steps: int = 20, noise_p: float = 0.3, near_wall_p: float = 0.15,
                 teacher: str = "planner") -> Iterator[dict]:
        """``n_scenes`` scenes from teacher-led flights of at most ``steps``
        decisions each (decision period ``1 / orchestrator.decision_hz``).

        ``teacher``: ``planner`` (the floor plan's route, :mod:`.teacher`) or
        ``rule``: the rule policy flies and labels, and J_k carries its
        exploration state (``llm.memory: rule``) as the orchestrator builds it,
        the state before each decision; a disturbance moves the drone without
        telling the policy, as a student's different answer does in flight."""
        from ..decide.rule_policy import RulePolicy

        if teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {', '.join(TEACHERS)}, got {teacher!r}")
        dt = 1.0 / float(self.config["orchestrator"]["decision_hz"])
        route = self.teacher.route
        made = 0
        while made < n_scenes:
            self.new_flight()
            rule = RulePolicy(self.config) if teacher == "rule" else None
            x, y, alt, yaw = self.random_pose(near_wall=bool(self.rng.random() < near_wall_p))
            t = float(self.rng.uniform(0, 1000))
            v_last = v_before = np.zeros(3)  # body-frame commands of the last two periods
            rate = 0.0
            for _ in range(steps):
                a = np.clip((v_last - v_before) / dt, -3.0, 3.0)  # sim.vehicle.accel_max
                accel = (a[0], a[1], GRAVITY + a[2])
                obs = self.observe(x, y, alt, yaw, t, accel=accel, gyro=(0.0, 0.0, rate),
                                   memory=rule.memory() if rule is not None else None)
                rec, lab = self.record(obs, x, y, alt, yaw, rule)
                yield rec
                made += 1
                if made >= n_scenes or lab.why in ("pad", "unreachable"):
                    break
                # Fly the command for one period (body: vx forward, vy right; yaw + is clockwise).
                turn = -lab.yaw
                mid = yaw + turn / 2
                dx = lab.vx * math.cos(mid) + lab.vy * math.sin(mid)
                dy = lab.vx * math.sin(mid) - lab.vy * math.cos(mid)
                nx, ny = x + dx * dt, y + dy * dt
                nyaw = wrap_pi(yaw + turn)
                if self.rng.random() < noise_p:  # a disturbance: the student will be off the route
                    nyaw = wrap_pi(nyaw + float(self.rng.normal(0.0, 0.5)))
                    nx += float(self.rng.normal(0.0, 0.12))
                    ny += float(self.rng.normal(0.0, 0.12))
                if route.clearance_m(nx, ny) < 0.15:
                    break  # would touch something: end this flight
                rate = -turn / dt  # the gyro's z, positive to the right
                v_before, v_last = v_last, np.array([lab.vx, lab.vy, lab.vz])
                x, y, yaw = nx, ny, nyaw
                alt = float(np.clip(alt + lab.vz * dt, 0.4, self.plan.wall_height - 0.4))
                t += dt


# --- files ----------------------------------------------------------------------------------------
def write_jsonl(records, path: str | Path) -> int:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with path.open("w") as f:
        for r in records:
            f.write(json.dumps(r, separators=(",", ":"), ensure_ascii=False) + "\n")
            n += 1
    return n


class BadLine(ValueError):
    pass


def check_record(r) -> dict:
    """A scene line's fields, or BadLine saying what is wrong."""
    if not isinstance(r, dict):
        raise BadLine("not a JSON object")
    if not isinstance(r.get("input"), str) or not r["input"]:
        raise BadLine("no 'input' text (J_k)")
    lab = r.get("label")
    if not isinstance(lab, dict):
        raise BadLine("no 'label' object")
    for k in ("vx", "vy", "vz", "yaw"):
        v = lab.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise BadLine(f"label.{k} is not a number: {v!r}"[:80])
    return r


def read_jsonl(path: str | Path, on_bad=None) -> list[dict]:
    """Scene lines of a file. A malformed line is reported as
    ``on_bad(line_number, why)`` (1-based) and skipped."""
    out = []
    with Path(path).open(encoding="utf-8", errors="replace") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                out.append(check_record(json.loads(line)))
            except (ValueError, BadLine) as e:
                why = e.msg if isinstance(e, json.JSONDecodeError) else str(e)
                if on_bad is not None:
                    on_bad(n, why)
    return out


def memory_of(records: list[dict]) -> str:
    """The ``llm.memory`` a set of scenes was made for: ``rule`` when their J_k
    carries the rule policy's state (``make_llm_dataset.py --teacher rule``),
    ``frontier`` when it carries the frontier map's way (``dagger_llm.py --memory
    frontier``), else ``none``; ValueError for a set that mixes them."""
    from ..decide.structured_input import MEMORY, WAY

    kinds: dict[str, int] = {}
    for r in records:
        j = json.loads(r["input"])
        kind = "frontier" if j.get(WAY) else "rule" if j.get(MEMORY) else "none"
        kinds[kind] = kinds.get(kind, 0) + 1
    if len(kinds) > 1:
        mix = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
        raise ValueError(f"the scenes mix J_k forms ({mix}; rule: the rule policy's state, frontier: the "
                         "frontier map's way): make the set with one teacher")
    return next(iter(kinds), "none")


# --- the paper's worked example -----------------------------------------------------------------
PAPER_LABEL = {"vx": 0.0, "vy": 0.5, "vz": 0.0, "yaw": -0.14}  # -8.02 deg: slightly counter-clockwise


def paper_example(config: dict) -> dict:
    """The paper's worked example (its figure of J_k) as a scene with the
    paper's own label: left 1243, right 1911, front 3592 mm after the shield,
    a table 2 m ahead and a sofa 3.6 m ahead on the left. The messages are
    built so that ``build`` gives the J_k of the prompt's example
    (``decide.llm.prompt.EXAMPLE_INPUT``)."""
    off = config["shield"]["offsets_mm"]
    seen = {"left": 1243, "right": 1911, "front": 3592, "back": 1531, "up": 1833, "down": 1627}
    sensors = Sensors(tof_mm=Tof(**{s: v + int(off[s]) for s, v in seen.items()}),
                      accel_mps2=[-0.1, 0.1, 9.8], gyro_rps=[-0.02, -0.19, -0.09])
    sofa_b = math.radians(-30.0)  # ahead left
    objects = [
        DetectedObject(bbox=[130.0, 100.0, 190.0, 170.0], score=0.9, class_id=0, class_name="table", track_id=1,
                       center_m=[0.0, 0.2, 2.0], dims_m=[1.3, 0.7, 1.8], yaw_rad=math.radians(102),
                       distance_m=2.0),
        DetectedObject(bbox=[40.0, 110.0, 90.0, 150.0], score=0.8, class_id=1, class_name="sofa", track_id=2,
                       center_m=[3.6 * math.sin(sofa_b), 0.0, 3.6 * math.cos(sofa_b)], dims_m=[0.5, 0.5, 0.5],
                       yaw_rad=math.radians(105), distance_m=3.6),
    ]
    det = Detections(frame_id=1, objects=objects)
    scene = Scene(description="A living room with a sofa, a chair and a table.", objects=objects)
    j = build(sensors, det, scene, None, config)
    return {"input": dumps(j.data), "label": dict(PAPER_LABEL), "why": "paper",
            "objects": [object_record(o) for o in objects], "world": "paper example", "pose": None, "room": None}
