"""Typed payloads of every topic (docs/architecture.md §3).

Every message carries ``seq`` (per publisher), ``stamp`` (publish time, s since
epoch) and, where it derives from a camera frame or a sensor sample,
``src_stamp`` (capture time of that origin) so that any process can compute
end-to-end latency. Structs encode as msgpack maps: unknown keys from a newer
peer are ignored, a missing required key or a wrong type is a decode error.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

import msgspec


class Message(msgspec.Struct, kw_only=True):
    seq: int = 0
    stamp: float = 0.0
    src_stamp: float | None = None


# --- frames (multipart: msgpack header, JPEG bytes) ---------------------------
class Frame(Message):
    frame_id: int
    width: int
    height: int
    encoding: str = "jpeg"
    source: str = ""
    # [fx, fy, cx, cy] in px when the source knows them (the simulator does);
    # otherwise the calibration file, scaled to width x height, applies.
    intrinsics: list[float] | None = None
    # Travels as the second multipart part, never inside the msgpack header.
    jpeg: bytes = b""


# --- depth (multipart: msgpack header, raw map bytes) ------------------------
class Depth(Message):
    frame_id: int
    width: int
    height: int
    dtype: str  # numpy dtype string of the map, e.g. "float32" or "uint16"
    scale: float  # metres = value * scale (kind "metric"); 1.0 for "relative"
    kind: str  # "relative" (min-max normalised, 1 = nearest) or "metric"
    conversion: str = ""  # how metres were obtained: "tof-local", "tof-fit", "affine", "model", "ground-truth"
    standin: bool = False
    # The nearest surface in the drone's corridor ahead, mm level from the camera, in a
    # metric map (perception/corridor.py); None: off, not metric, or nothing in view there.
    ahead_mm: int | None = None
    ahead_right_mm: int | None = None  # across, + right: the side of the frame that would meet it
    # The free distance (mm, from the camera) along bearings free_step_deg apart, -n..n steps
    # (+ right), in corridors shield.profile_width_mm wide; None where nothing is seen.
    free_mm: list[int | None] = msgspec.field(default_factory=list)
    free_step_deg: float = 0.0
    # The map as a level range scan: per bearing bin scan_step_deg wide, -n..n (+ right), the
    # range (mm, from the camera) of the nearest surface at the camera's level (within
    # shield.corridor_height_mm); None where none is seen. The orchestrator's near memory.
    scan_mm: list[int | None] = msgspec.field(default_factory=list)
    scan_step_deg: float = 0.0
    data: bytes = b""  # second multipart part


# --- detections -----------------------------------------------------------------
class DetectedObject(msgspec.Struct, kw_only=True):
    bbox: list[float]  # [x1, y1, x2, y2] px
    score: float
    class_id: int
    class_name: str
    track_id: int | None = None
    center_m: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    dims_m: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])  # [h, w, l]
    yaw_rad: float = 0.0
    # Kalman state [x, y, z, w, h, l, theta, vx, vy, vz, vtheta]
    state: list[float] = msgspec.field(default_factory=list)
    corners_px: list[list[float]] = msgspec.field(default_factory=list)  # 8 projected corners
    distance_m: float | None = None  # depth used for the box (region statistic, or the floor contact)
    # "region": the depth map's statistic over the box (its visible surface, the box's centre);
    # "floor": where the box's bottom edge meets the floor (its near face; perception/ground.py)
    placed_by: str = "region"


class Detections(Message):
    frame_id: int
    objects: list[DetectedObject] = msgspec.field(default_factory=list)
    depth_frame_id: int | None = None  # frame the depth came from (may be older)
    width: int = 0
    height: int = 0
    standin: bool = False


# --- scene (VLM) -----------------------------------------------------------------
class Scene(Message):
    description: str
    frame_id: int = -1
    objects: list[DetectedObject] = msgspec.field(default_factory=list)
    standin: bool = False
    vlm_ms: float | None = None


# --- sensors (zlib(msgpack)) -----------------------------------------------------------
TOF_SIDES = ("front", "back", "right", "left", "up", "down")


# gc=False: no cycle can run through these, and at 100 Hz the garbage
# collector need not track them (msgspec: faster to build and decode).
class Tof(msgspec.Struct, kw_only=True, gc=False):
    front: int | None = None
    back: int | None = None
    right: int | None = None
    left: int | None = None
    up: int | None = None
    down: int | None = None


class Sensors(Message, gc=False):
    tof_mm: Tof
    accel_mps2: list[float]
    gyro_rps: list[float]
    sender_seq: int = 0
    sender_ms: int = 0
    # The sides whose sensor reported out of range (nothing within its 4 m; None in
    # tof_mm as a missing reading is): the near memory clears that beam's cone by it.
    tof_far: list[str] = []


# --- commands ---------------------------------------------------------------------
# Who made a command: the LLM, the rule policy on its own ("rule") or standing
# in for the LLM ("fallback"), the frontier policy ("frontier"), the shield's reflex, a failsafe or operator hover,
# a landing, the mission, or the shield sending the decision in flight again
# slowed or sliding (decide/orchestrator.py _govern). An unknown source is refused when a Command is built
# and when one is decoded.
CommandSource = Literal["llm", "reflex", "fallback", "hover", "land", "rule", "mission", "shield", "frontier"]
COMMAND_SOURCES: tuple[str, ...] = get_args(CommandSource)


def _check(field: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{field} {value!r} is not one of {', '.join(allowed)}")


class Command(Message):
    vx: float  # m/s forward (body frame)
    vy: float  # m/s right
    vz: float  # m/s up (MAVLink's z is down: the vehicle layer flips the sign)
    yaw: float  # rad, heading change, positive to the right
    source: CommandSource
    reason: str = ""
    llm_ms: float | None = None
    e2e_ms: float | None = None
    raw: str | None = None  # the model's text, for the GUI
    llm_tokens: int | None = None  # prompt tokens the model computed for this answer (the rest was cached)

    def __post_init__(self) -> None:
        _check("Command.source", self.source, COMMAND_SOURCES)


# --- health -------------------------------------------------------------------------------
class ProcessState(msgspec.Struct, kw_only=True):
    name: str
    pid: int | None
    alive: bool
    restarts: int = 0
    last_exit: int | None = None
    uptime_s: float = 0.0
    critical: bool = False
    enabled: bool = True
    last_heartbeat_age_s: float | None = None
    reason: str = ""  # why it was last restarted


class Health(Message):
    process: str
    pid: int
    alive: bool = True
    rate_hz: dict[str, float] = msgspec.field(default_factory=dict)
    errors: dict[str, int] = msgspec.field(default_factory=dict)
    lag_ms: float = 0.0
    # Free-form status: model in use or stand-in, link status, source errors...
    info: dict[str, Any] = msgspec.field(default_factory=dict)
    # Filled by the supervisor only: the process table's state.
    processes: list[ProcessState] | None = None


# --- telemetry (vehicle state as it arrives) -----------------------------------------
class Telemetry(Message):
    msg_type: str  # MAVLink message name, e.g. "HEARTBEAT"
    fields: dict[str, Any] = msgspec.field(default_factory=dict)
    raw: bytes = b""  # the MAVLink packet's bytes, for a vehicle layer on the bridge


# --- raw MAVLink bytes for the serial link (orchestrator -> sensors bridge) --------
class MavlinkBytes(Message):
    data: bytes


# --- operator control (API / GUI -> orchestrator) -------------------------------------
# "hover", "land", "resume" act on the orchestrator; "restart" on the supervisor.
ControlAction = Literal["hover", "land", "resume", "restart"]
CONTROL_ACTIONS: tuple[str, ...] = get_args(ControlAction)


class Control(Message):
    action: ControlAction
    target: str = ""  # process name for "restart"
    origin: str = ""  # "api", "gui", "cli"

    def __post_init__(self) -> None:
        _check("Control.action", self.action, CONTROL_ACTIONS)


# --- simulator camera with ground truth (sim -> camera source, stand-ins, eval) ----
class SimObject(msgspec.Struct, kw_only=True):
    uid: int  # value of this object's pixels in ``seg``
    class_name: str
    dims_m: list[float]  # true [h, w, l]
    center_world: list[float]  # [x, y, z] m in the world frame
    yaw_world: float = 0.0


class SimFrame(Message):
    """One rendered view: rgb (H x W x 3 uint8), depth (H x W float32, metres
    along the optical axis), seg (H x W int32 object uid, -1 for none)."""

    frame_id: int
    width: int
    height: int
    intrinsics: list[float]  # [fx, fy, cx, cy] px
    pose_world: list[float] = msgspec.field(default_factory=list)  # [x, y, z, yaw] of the camera
    objects: list[SimObject] = msgspec.field(default_factory=list)
    rgb: bytes = b""
    depth: bytes = b""
    seg: bytes = b""
