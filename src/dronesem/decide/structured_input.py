"""J_k, the LLM's input, in the paper's structured form (Approach for
Structured Inputting).

The paper found that raw values make a small model vague, so every value has a
human-readable key::

    {"detections": [{"Name of the detected object": "sofa",
                     "How much further is the object": 3.6,    # m
                     "dimensions": [0.5, 0.5, 0.5],            # m, [h, w, l]
                     "orientation": 105,                       # deg
                     "direction": "ahead"}],                   # ours: where it is
     "response": {"Context where the detected objects are": "<VLM text>",
                  "depth_ahead_m": [left, centre, right],    # when metric depth is there
                  "IMU": {"accel_mps2": [...], "gyro_rps": [...]},
                  "sensor_data": {"Up Clearance": 1733, ..., "Back Clearance": 1281}}}  # mm

The fast-changing ToF clearances come last (see ``build``), so the model's
prompt cache keeps everything before them.

Clearances are in mm after the shield offsets (layer 1). The text is compact
JSON with rounded numbers (0.1 m, whole degrees, 0.1 m/s2): every character is prompt tokens the model pays for
on each decision.
"""

from __future__ import annotations

import json
import math
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..messages import Depth, DetectedObject, Detections, Scene, Sensors
from ..perception import corridor
from . import shield

# The paper's key for each ToF side. Up and Bottom first: altitude hold keeps
# them the steadiest, and everything after the first changed value is
# re-evaluated by the model (its KV cache keeps only the common prefix).
CLEARANCE_KEYS = (
    ("up", "Up Clearance"),
    ("down", "Bottom Clearance"),
    ("left", "Left Clearance"),
    ("right", "Right Clearance"),
    ("front", "Front Clearance"),
    ("back", "Back Clearance"),
)
NAME = "Name of the detected object"
DISTANCE = "How much further is the object"
CONTEXT = "Context where the detected objects are"


def object_distance_m(obj: DetectedObject) -> float | None:
    if obj.distance_m is not None and math.isfinite(obj.distance_m):
        return float(obj.distance_m)
    c = obj.center_m
    if len(c) == 3 and all(math.isfinite(v) for v in c) and any(c):
        return float(math.sqrt(c[0] ** 2 + c[1] ** 2 + c[2] ** 2))
    return None


def bearing_deg(obj: DetectedObject) -> float | None:
    """Angle of the object's centre from the optical axis, positive to the right."""
    x, _, z = (obj.center_m + [0.0, 0.0, 0.0])[:3]
    if z <= 0 and x == 0:
        return None
    return math.degrees(math.atan2(x, z))


def direction_word(obj: DetectedObject, ahead_deg: float = 15.0) -> str:
    b = bearing_deg(obj)
    if b is None:
        return "unknown"
    if abs(b) <= ahead_deg:
        return "ahead"
    side = "right" if b > 0 else "left"
    return f"ahead {side}" if abs(b) <= 45.0 else side


def _r(v: float | None, nd: int) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    r = round(float(v), nd)
    return int(r) if nd == 0 else (r + 0.0)  # +0.0 turns -0.0 into 0.0


def detection_entry(obj: DetectedObject) -> dict:
    d = object_distance_m(obj)
    # Decimetres and whole degrees: finer digits are below what the detector
    # measures, cost a token each, and change between frames, which breaks the
    # model's prompt cache from that point on.
    return {
        NAME: obj.class_name,
        DISTANCE: _r(d, 1),
        "dimensions": [_r(v, 1) for v in obj.dims_m],
        "orientation": _r(math.degrees(obj.yaw_rad), 0),
        "direction": direction_word(obj),
    }


def depth_ahead_m(depth: Depth | None) -> list[float | None] | None:
    """Median metric depth in the left, centre and right thirds of the middle
    band of the image, or None when the map is not metric."""
    if depth is None or depth.kind != "metric" or not depth.data:
        return None
    try:
        a = np.frombuffer(depth.data, dtype=np.dtype(depth.dtype)).reshape(depth.height, depth.width)
    except (TypeError, ValueError):
        return None
    return thirds_ahead_m(a.astype(np.float32) * float(depth.scale))


def thirds_ahead_m(metres: np.ndarray) -> list[float | None]:
    """The medians of J_k's depth line on a map of metres (``depth_ahead_m``)."""
    h, w = metres.shape
    band = metres[h // 3: max(h // 3 + 1, 2 * h // 3)]
    out: list[float | None] = []
    for i in range(3):
        part = band[:, i * w // 3:(i + 1) * w // 3]
        good = part[np.isfinite(part) & (part > 0)]
        out.append(_r(float(np.median(good)), 2) if good.size else None)
    return out


@dataclass
class StructuredInput:
    data: dict
    text: str
    adjusted: dict[str, int | None]
    src_stamps: list[float] = field(default_factory=list)
    # the depth map's corridor ahead (perception/corridor.py): (forward mm counted as the
    # adjusted front is, right mm across), or None
    ahead: tuple[int, int] | None = None

    @property
    def oldest_src_stamp(self) -> float | None:
        return min(self.src_stamps) if self.src_stamps else None


def build(
    sensors: Sensors | None,
    detections: Detections | None,
    scene: Scene | None,
    depth: Depth | None,
    config: dict,
    memory: str | None = None,
) -> StructuredInput:
    """J_k from the newest messages (any may be None: the key stays, empty).

    ``memory`` (``llm.memory: rule``) is the exploration state the rule policy
    tracks from decision to decision (``RulePolicy.memory``): where in its wall
    following the drone is, which the readings of one moment do not show. It is
    J_k's ``memory`` key (the compact form's ``mode`` line). The frontier map's
    way (``llm.memory: frontier``) is added by ``with_way``."""
    oc = config["orchestrator"]
    offsets = config["shield"]["offsets_mm"]
    stamps: list[float] = []

    adjusted: dict[str, int | None] = {s: None for s in ("front", "back", "right", "left", "up", "down")}
    accel: list | None = None
    gyro: list | None = None
    if sensors is not None:
        adjusted = shield.adjust(sensors.tof_mm, offsets)
        accel = [_r(v, 1) for v in sensors.accel_mps2]  # the MPU-6050's noise is ~0.05 m/s2
        gyro = [_r(v, 2) for v in sensors.gyro_rps]
        if sensors.src_stamp:
            stamps.append(sensors.src_stamp)

    objs: list[DetectedObject] = []
    if detections is not None:
        objs = list(detections.objects)
        if detections.src_stamp:
            stamps.append(detections.src_stamp)
    objs.sort(key=lambda o: (object_distance_m(o) is None, object_distance_m(o) or 0.0))
    objs = objs[: int(oc["max_detections"])]

    context = ""
    if scene is not None:
        context = " ".join(scene.description.split())[: int(oc["context_max_chars"])]
        if scene.src_stamp:
            stamps.append(scene.src_stamp)

    # Slowest-changing first (scene text, depth summary, rounded IMU), the ToF
    # clearances last, right before the chat suffix: a decision then
    # re-evaluates only the tail from the first changed value on.
    response: dict = {CONTEXT: context}
    ahead = depth_ahead_m(depth)
    if ahead is not None:
        response["depth_ahead_m"] = ahead
        if depth.src_stamp:
            stamps.append(depth.src_stamp)
    response["IMU"] = {"accel_mps2": accel, "gyro_rps": gyro}
    response["sensor_data"] = {key: adjusted[side] for side, key in CLEARANCE_KEYS}
    data = {"detections": [detection_entry(o) for o in objs], "response": response}
    if memory:
        data[MEMORY] = memory
    text = render(data, config["llm"].get("input", "paper"))
    return StructuredInput(data=data, text=text, adjusted=adjusted, src_stamps=stamps,
                           ahead=corridor.adjusted_ahead(depth, config) if ahead is not None else None)


def with_way(j: StructuredInput, way: str, config: dict) -> StructuredInput:
    """``j`` with the frontier map's way (``llm.memory: frontier``, ``FrontierPolicy.way``):
    J_k's ``way`` key and line, which no reading of one moment holds either. It is
    known only once the frontier policy has read ``j``'s clearances."""
    data = {**j.data, WAY: way}
    return dataclasses.replace(j, data=data, text=render(data, config["llm"].get("input", "paper")))


def dumps(data: dict) -> str:
    return json.dumps(data, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


# ``llm.input``: how J_k is written for the model. ``paper`` is the paper's
# JSON with its long keys; ``compact`` is the same scene in few tokens, because
# every token after the first changed value costs ~8 ms of one core per
# decision (README, "LLM backends").
INPUT_FORMS = ("compact", "paper")


MEMORY = "memory"
WAY = "way"
# llm.memory: none (the paper's J_k) | rule (the rule policy's exploration state as J_k's memory)
# | frontier (the way to the nearest unexplored place on the frontier map, J_k's way)
MEMORY_FORMS = ("none", "rule", "frontier")


def _dm(metres: float | None) -> str:
    """Decimetres as a whole number, '-' when unknown (two tokens at most)."""
    if metres is None or not isinstance(metres, (int, float)) or not math.isfinite(metres):
        return "-"
    return str(max(0, int(round(float(metres) * 10))))


def compact(data: dict) -> str:
    """J_k's data (``build``'s ``data``, or the paper's JSON read back) in the
    compact form; distances in decimetres, the slowest-changing line first::

        scene: A living room with a sofa, a chair and a table.
        mode: follow right
        seen: table 20 ahead, sofa 36 ahead left
        depth: 35 35 33
        way: turn right 40 12
        clear: 18 16 12 19 36 15
        mid: 1

    (``clear`` lists the sides in CLEARANCE_KEYS' order: up, down, left, right, front, back;
    ``mid`` is how far the middle between floor and ceiling is above the drone,
    ``(up - down) / 2``, signed, ``-`` without both readings: a small model
    reads the one number the height rule needs instead of subtracting two;
    ``mode``, only with a ``memory`` key, is the exploration state: it changes
    less often than what follows it; ``way``, only with a ``way`` key, is the
    way to the nearest unexplored place: turn or fly, its side, degrees off the
    heading and decimetres to the point flown to, ``FrontierPolicy.way``.)
    The IMU is left out: near hover it is gravity and sensor noise, it changes
    every frame (which would re-evaluate the lines after it), and nothing in
    the teacher's labels depends on it (docs/architecture.md §12)."""
    response = data.get("response") or {}
    lines = [f"scene: {response.get(CONTEXT) or 'none'}"]
    if data.get(MEMORY):
        lines.append(f"mode: {data[MEMORY]}")
    seen = [f"{d.get(NAME, '?')} {_dm(d.get(DISTANCE))} {d.get('direction', 'unknown')}"
            for d in data.get("detections") or []]
    lines.append("seen: " + (", ".join(seen) if seen else "none"))
    ahead = response.get("depth_ahead_m")
    if ahead:
        lines.append("depth: " + " ".join(_dm(v) for v in ahead))
    if data.get(WAY):  # it changes with every turn: late, with the readings
        lines.append(f"way: {data[WAY]}")
    clear = response.get("sensor_data") or {}
    # The sides' names are in the instructions, not here: the line is re-evaluated on every decision.
    lines.append("clear: " + " ".join(_dm(None if clear.get(key) is None else clear[key] / 1000.0)
                                      for _, key in CLEARANCE_KEYS))
    side = dict(CLEARANCE_KEYS)
    lines.append("mid: " + _mid_dm(clear.get(side["up"]), clear.get(side["down"])))
    return "\n".join(lines)


def _mid_dm(up_mm, down_mm) -> str:
    """(up - down) / 2 in whole decimetres, signed; '-' when a reading is missing."""
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (up_mm, down_mm)):
        return "-"
    return str(int(round((float(up_mm) - float(down_mm)) / 200.0)))


def render(data: dict, form: str) -> str:
    """J_k's text in ``llm.input``'s form."""
    if form == "paper":
        return dumps(data)
    if form == "compact":
        return compact(data)
    raise ValueError(f"llm.input must be one of {', '.join(INPUT_FORMS)}, got {form!r}")


def render_text(paper_text: str, form: str) -> str:
    """A J_k written in the paper's form (the scene files) in ``form``."""
    return paper_text if form == "paper" else render(json.loads(paper_text), form)
