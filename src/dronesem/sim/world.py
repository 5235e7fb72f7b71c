"""The simulated world: a floor plan from a YAML file, built as pybullet bodies.

The floor plan (``configs/world.yaml``, documented there) is parsed into plain
dataclasses first (``load_floor_plan``), so it can be checked and drawn without
pybullet; ``World.build`` then creates the static bodies: floor, ceiling, walls
with their doorways cut out, furniture and people as boxes and cylinders of
their true sizes, and the "H" landing pad as a textured panel on the floor.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..config import ConfigError, resolve_path

SHAPES = ("box", "cylinder")


class WorldError(ConfigError):
    """A floor plan that cannot be built; the message names the entry and the fix."""


@dataclass(frozen=True)
class Room:
    id: int
    name: str
    x0: float
    x1: float
    y0: float
    y1: float

    def contains(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)


@dataclass(frozen=True)
class Door:
    rooms: tuple[int, int]
    width: float
    # The wall line it cuts: axis "x" means a wall at constant x (running along y).
    axis: str
    line: float
    center: float  # coordinate along the wall


@dataclass(frozen=True)
class Wall:
    """A wall segment: from (x0, y0) to (x1, y1), axis-aligned."""

    x0: float
    y0: float
    x1: float
    y1: float
    z0: float  # bottom (0, or the top of a doorway for a lintel)
    z1: float


@dataclass(frozen=True)
class ObjectSpec:
    class_name: str
    room: int
    x: float
    y: float
    yaw_deg: float
    dims: tuple[float, float, float]  # h, w, l
    shape: str
    color: tuple[float, float, float]

    @property
    def height(self) -> float:
        return self.dims[0]


@dataclass(frozen=True)
class Pad:
    room: int
    x: float
    y: float
    size: float
    yaw_deg: float

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        # In the pad's own frame, so a rotated pad is checked correctly.
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        dx, dy = x - self.x, y - self.y
        u, v = c * dx + s * dy, -s * dx + c * dy
        half = self.size / 2 + margin
        return abs(u) <= half and abs(v) <= half


@dataclass
class FloorPlan:
    rooms: list[Room]
    doors: list[Door]
    objects: list[ObjectSpec]
    pad: Pad | None
    start: tuple[float, float, float]  # x, y, yaw_deg
    start_room: int
    wall_height: float = 2.6
    wall_thickness: float = 0.1
    door_height: float = 2.0
    colors: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    # The renderer's light as pybullet getCameraImage keywords; empty: pybullet's default light.
    lighting: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def room_at(self, x: float, y: float) -> int | None:
        for r in self.rooms:
            if r.contains(x, y):
                return r.id
        return None

    def room(self, rid: int) -> Room:
        for r in self.rooms:
            if r.id == rid:
                return r
        raise KeyError(rid)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (
            min(r.x0 for r in self.rooms), max(r.x1 for r in self.rooms),
            min(r.y0 for r in self.rooms), max(r.y1 for r in self.rooms),
        )

    def walls(self) -> list[Wall]:
        return build_walls(self)


# --- parsing ---------------------------------------------------------------------------------------
def _num(entry: dict, key: str, where: str, default: Any = None) -> float:
    v = entry.get(key, default)
    if v is None:
        raise WorldError(f"{where}: missing {key!r}")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WorldError(f"{where}: {key!r} must be a number, got {v!r}")
    return float(v)


def _pair(entry: dict, key: str, where: str) -> tuple[float, float]:
    v = entry.get(key)
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(a, (int, float)) for a in v)):
        raise WorldError(f"{where}: {key!r} must be [min, max] in metres, got {v!r}")
    a, b = float(v[0]), float(v[1])
    if b <= a:
        raise WorldError(f"{where}: {key!r} must be [min, max] with min < max, got {v!r}")
    return a, b


def _color(v: Any, where: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
    if v is None:
        return default
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(a, (int, float)) and 0 <= a <= 1 for a in v)):
        raise WorldError(f"{where}: color must be [r, g, b] with values 0..1, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _shared_edge(a: Room, b: Room, eps: float = 1e-6) -> tuple[str, float, float, float] | None:
    """(axis, line, lo, hi) of the edge two rooms share, or None."""
    for line_a, line_b in ((a.x1, b.x0), (a.x0, b.x1)):
        if abs(line_a - line_b) < eps:
            lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
            if hi - lo > eps:
                return ("x", line_a, lo, hi)
    for line_a, line_b in ((a.y1, b.y0), (a.y0, b.y1)):
        if abs(line_a - line_b) < eps:
            lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
            if hi - lo > eps:
                return ("y", line_a, lo, hi)
    return None


def parse_floor_plan(data: dict, source: str = "") -> FloorPlan:
    where = source or "world"
    if not isinstance(data, dict):
        raise WorldError(f"{where}: the floor plan must be a mapping with rooms, doors, start, objects")
    raw_rooms = data.get("rooms")
    if not isinstance(raw_rooms, list) or not raw_rooms:
        raise WorldError(f"{where}: 'rooms' must be a non-empty list of {{id, name, x: [x0, x1], y: [y0, y1]}}")
    rooms: list[Room] = []
    for i, r in enumerate(raw_rooms):
        w = f"{where}: rooms[{i}]"
        if not isinstance(r, dict) or not isinstance(r.get("id"), int):
            raise WorldError(f"{w}: each room needs an integer 'id'")
        x0, x1 = _pair(r, "x", w)
        y0, y1 = _pair(r, "y", w)
        if any(o.id == r["id"] for o in rooms):
            raise WorldError(f"{w}: room id {r['id']} is used twice")
        rooms.append(Room(r["id"], str(r.get("name", f"room {r['id']}")), x0, x1, y0, y1))
    for i, a in enumerate(rooms):
        for b in rooms[i + 1:]:
            if min(a.x1, b.x1) - max(a.x0, b.x0) > 1e-6 and min(a.y1, b.y1) - max(a.y0, b.y0) > 1e-6:
                raise WorldError(f"{where}: rooms {a.id} and {b.id} overlap; rooms may only share edges")
    by_id = {r.id: r for r in rooms}

    doors: list[Door] = []
    for i, d in enumerate(data.get("doors") or []):
        w = f"{where}: doors[{i}]"
        ids = d.get("rooms") if isinstance(d, dict) else None
        if not (isinstance(ids, list) and len(ids) == 2 and all(k in by_id for k in ids)):
            raise WorldError(f"{w}: 'rooms' must name two room ids of this plan, got {ids!r}")
        edge = _shared_edge(by_id[ids[0]], by_id[ids[1]])
        if edge is None:
            raise WorldError(f"{w}: rooms {ids[0]} and {ids[1]} share no wall; a door joins two rooms that touch")
        axis, line, lo, hi = edge
        width = _num(d, "width", w, 0.9)
        at = _num(d, "at", w, 0.5)
        if not 0.0 <= at <= 1.0:
            raise WorldError(f"{w}: 'at' must be between 0 and 1 (where along the shared wall), got {at}")
        if width <= 0 or width > hi - lo:
            raise WorldError(f"{w}: width {width} m does not fit in the shared wall of {hi - lo:.2f} m")
        center = lo + at * (hi - lo)
        center = min(max(center, lo + width / 2), hi - width / 2)
        doors.append(Door((ids[0], ids[1]), width, axis, line, center))

    objects: list[ObjectSpec] = []
    for i, o in enumerate(data.get("objects") or []):
        w = f"{where}: objects[{i}]"
        if not isinstance(o, dict) or not isinstance(o.get("class"), str):
            raise WorldError(f"{w}: each object needs a 'class' (the detector's class name)")
        dims = o.get("dims")
        if not (isinstance(dims, list) and len(dims) == 3 and all(isinstance(v, (int, float)) and v > 0 for v in dims)):
            raise WorldError(f"{w}: 'dims' must be [h, w, l] in metres (all > 0), got {dims!r}")
        shape = o.get("shape", "box")
        if shape not in SHAPES:
            raise WorldError(f"{w}: shape must be one of {', '.join(SHAPES)}, got {shape!r}")
        if shape == "cylinder" and abs(dims[1] - dims[2]) > 1e-6:
            raise WorldError(f"{w}: a cylinder is round: its w and l must be equal (got {dims[1]} and {dims[2]}); "
                             "use shape: box for other footprints")
        room = o.get("room")
        x, y = _num(o, "x", w), _num(o, "y", w)
        if room is None:
            room = next((r.id for r in rooms if r.contains(x, y)), None)
        if room not in by_id:
            raise WorldError(f"{w}: 'room' {room!r} is not a room of this plan")
        objects.append(ObjectSpec(
            o["class"], int(room), x, y, _num(o, "yaw", w, 0.0),
            (float(dims[0]), float(dims[1]), float(dims[2])), shape,
            _color(o.get("color"), w, (0.6, 0.6, 0.6)),
        ))

    pad = None
    if data.get("landing_pad") is not None:
        p = data["landing_pad"]
        w = f"{where}: landing_pad"
        if not isinstance(p, dict):
            raise WorldError(f"{w}: must be {{room, x, y, size, yaw}}")
        pad = Pad(int(p.get("room", 0)), _num(p, "x", w), _num(p, "y", w), _num(p, "size", w, 1.0), _num(p, "yaw", w, 0.0))
        if pad.room not in by_id:
            raise WorldError(f"{w}: 'room' {pad.room!r} is not a room of this plan")

    s = data.get("start")
    if not isinstance(s, dict):
        raise WorldError(f"{where}: 'start' must be {{room, x, y, yaw}} (where the drone sits at the start)")
    sx, sy = _num(s, "x", f"{where}: start"), _num(s, "y", f"{where}: start")
    start_room = next((r.id for r in rooms if r.contains(sx, sy)), None)
    if start_room is None:
        raise WorldError(f"{where}: start ({sx}, {sy}) is inside no room")
    colors = data.get("colors") or {}
    lighting = _lighting(data.get("lighting"), f"{where}: lighting")
    plan = FloorPlan(
        rooms=rooms, doors=doors, objects=objects, pad=pad,
        start=(sx, sy, _num(s, "yaw", f"{where}: start", 0.0)), start_room=start_room,
        wall_height=_num(data, "wall_height", where, 2.6),
        wall_thickness=_num(data, "wall_thickness", where, 0.1),
        door_height=_num(data, "door_height", where, 2.0),
        colors={
            "floor": _color(colors.get("floor"), f"{where}: colors.floor", (0.55, 0.5, 0.45)),
            "ceiling": _color(colors.get("ceiling"), f"{where}: colors.ceiling", (0.92, 0.92, 0.9)),
            "walls": _color(colors.get("walls"), f"{where}: colors.walls", (0.85, 0.83, 0.78)),
        },
        lighting=lighting,
        source=source,
    )
    if plan.door_height >= plan.wall_height:
        raise WorldError(f"{where}: door_height must be below wall_height")
    return plan


LIGHT_KEYS = {"direction": "lightDirection", "color": "lightColor", "ambient": "lightAmbientCoeff",
              "diffuse": "lightDiffuseCoeff", "specular": "lightSpecularCoeff"}


def _lighting(v: Any, where: str) -> dict[str, Any]:
    """``lighting: {direction: [x, y, z], color: [r, g, b], ambient, diffuse, specular}`` (any of them)
    -> getCameraImage keywords. Absent: pybullet's default light."""
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise WorldError(f"{where}: must be a mapping with keys {', '.join(LIGHT_KEYS)}")
    unknown = set(v) - set(LIGHT_KEYS)
    if unknown:
        raise WorldError(f"{where}: unknown key {min(unknown)!r}; known keys: {', '.join(LIGHT_KEYS)}")
    out: dict[str, Any] = {}
    if "direction" in v:
        d = v["direction"]
        if not (isinstance(d, list) and len(d) == 3 and all(isinstance(a, (int, float)) for a in d)
                and any(abs(a) > 1e-9 for a in d)):
            raise WorldError(f"{where}: direction must be [x, y, z] (toward the light, not all zero), got {d!r}")
        out["lightDirection"] = [float(a) for a in d]
    if "color" in v:
        out["lightColor"] = list(_color(v["color"], f"{where}.color", (1.0, 1.0, 1.0)))
    for key in ("ambient", "diffuse", "specular"):
        if key in v:
            c = _num(v, key, where)
            if not 0.0 <= c <= 2.0:
                raise WorldError(f"{where}: {key} must be between 0 and 2, got {c}")
            out[LIGHT_KEYS[key]] = c
    return out


def load_floor_plan(path: str | Path) -> FloorPlan:
    p = resolve_path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise WorldError(f"world file {str(path)!r} not found; set sim.world to a floor plan such as configs/world.yaml") from None
    except yaml.YAMLError as e:
        raise WorldError(f"world file {str(path)!r} is not valid YAML: {e}") from None
    return parse_floor_plan(data, str(path))


# --- walls ------------------------------------------------------------------------------------------
def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1] + 1e-9:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(a, b) for a, b in out]


def _subtract(intervals: list[tuple[float, float]], gaps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out = intervals
    for g0, g1 in gaps:
        nxt = []
        for lo, hi in out:
            if g1 <= lo or g0 >= hi:
                nxt.append((lo, hi))
                continue
            if g0 > lo:
                nxt.append((lo, g0))
            if g1 < hi:
                nxt.append((g1, hi))
        out = nxt
    return [(a, b) for a, b in out if b - a > 1e-6]


def build_walls(plan: FloorPlan) -> list[Wall]:
    """Every room edge as a wall; shared edges merged; doorways cut out, with a
    lintel above each doorway up to the ceiling."""
    lines: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for r in plan.rooms:
        lines.setdefault(("x", round(r.x0, 6)), []).append((r.y0, r.y1))
        lines.setdefault(("x", round(r.x1, 6)), []).append((r.y0, r.y1))
        lines.setdefault(("y", round(r.y0, 6)), []).append((r.x0, r.x1))
        lines.setdefault(("y", round(r.y1, 6)), []).append((r.x0, r.x1))
    walls: list[Wall] = []
    h, dh = plan.wall_height, plan.door_height
    for (axis, line), spans in sorted(lines.items()):
        gaps = [(d.center - d.width / 2, d.center + d.width / 2) for d in plan.doors
                if d.axis == axis and abs(d.line - line) < 1e-6]
        for lo, hi in _subtract(_union(spans), gaps):
            walls.append(Wall(line, lo, line, hi, 0.0, h) if axis == "x" else Wall(lo, line, hi, line, 0.0, h))
        for g0, g1 in gaps:
            walls.append(Wall(line, g0, line, g1, dh, h) if axis == "x" else Wall(g0, line, g1, line, dh, h))
    return walls


# --- pybullet bodies ------------------------------------------------------------------------------
@dataclass
class Body:
    uid: int
    kind: str  # "floor", "ceiling", "wall", "object", "pad"
    class_name: str
    dims: tuple[float, float, float]  # h, w, l
    center: tuple[float, float, float]
    yaw_rad: float = 0.0
    room: int | None = None


def _pad_texture(path: Path, px: int = 256) -> None:
    """A white square with a black "H" on a blue ring, as helipad posters look."""
    import numpy as np
    from PIL import Image

    img = np.full((px, px, 3), 245, np.uint8)
    yy, xx = np.mgrid[0:px, 0:px]
    r = np.hypot(xx - px / 2, yy - px / 2)
    img[(r > px * 0.40) & (r < px * 0.47)] = (30, 60, 170)
    bar = px // 9
    left, right = int(px * 0.30), int(px * 0.70)
    top, bottom = int(px * 0.25), int(px * 0.75)
    img[top:bottom, left:left + bar] = 15
    img[top:bottom, right - bar:right] = 15
    img[px // 2 - bar // 2:px // 2 + bar // 2, left:right] = 15
    Image.fromarray(img).save(path)


class World:
    """The floor plan as pybullet bodies in the client ``client``."""

    def __init__(self, plan: FloorPlan, client: int):
        self.plan = plan
        self.client = client
        self.bodies: dict[int, Body] = {}
        self._tmp = tempfile.TemporaryDirectory(prefix="dronesem-world-")

    @classmethod
    def from_config(cls, config: dict, client: int) -> "World":
        w = cls(load_floor_plan(config["sim"]["world"]), client)
        w.build()
        return w

    def _box(self, half, pos, yaw, color, kind, class_name, dims, room=None, collide=True) -> int:
        import pybullet as p

        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c) if collide else -1
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[*color, 1.0], physicsClientId=c)
        orn = p.getQuaternionFromEuler([0, 0, yaw])
        uid = p.createMultiBody(0, col, vis, pos, orn, physicsClientId=c)
        self.bodies[uid] = Body(uid, kind, class_name, dims, tuple(pos), yaw, room)
        return uid

    def build(self) -> None:
        import pybullet as p

        c, plan = self.client, self.plan
        x0, x1, y0, y1 = plan.bounds
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hx, hy = (x1 - x0) / 2 + 0.5, (y1 - y0) / 2 + 0.5
        self.floor = self._box([hx, hy, 0.05], [cx, cy, -0.05], 0.0, plan.colors["floor"], "floor", "floor",
                               (0.1, 2 * hy, 2 * hx))
        self.ceiling = self._box([hx, hy, 0.05], [cx, cy, plan.wall_height + 0.05], 0.0, plan.colors["ceiling"],
                                 "ceiling", "ceiling", (0.1, 2 * hy, 2 * hx))
        t = plan.wall_thickness / 2
        for i, wl in enumerate(plan.walls()):
            length = math.hypot(wl.x1 - wl.x0, wl.y1 - wl.y0)
            along_x = abs(wl.y1 - wl.y0) < 1e-9
            half = [length / 2 + (t if along_x else 0), t, (wl.z1 - wl.z0) / 2]
            yaw = 0.0 if along_x else math.pi / 2
            # Room walls take a slightly different shade each so the camera sees edges.
            shade = 0.94 + 0.06 * ((i * 37) % 7) / 6
            col = tuple(min(1.0, v * shade) for v in plan.colors["walls"])
            self._box(half, [(wl.x0 + wl.x1) / 2, (wl.y0 + wl.y1) / 2, (wl.z0 + wl.z1) / 2], yaw, col,
                      "wall", "wall", (wl.z1 - wl.z0, plan.wall_thickness, length))
        for o in plan.objects:
            h, w, l = o.dims
            yaw = math.radians(o.yaw_deg)
            if o.shape == "cylinder":
                col = p.createCollisionShape(p.GEOM_CYLINDER, radius=w / 2, height=h, physicsClientId=c)
                vis = p.createVisualShape(p.GEOM_CYLINDER, radius=w / 2, length=h, rgbaColor=[*o.color, 1.0],
                                          physicsClientId=c)
                uid = p.createMultiBody(0, col, vis, [o.x, o.y, h / 2], p.getQuaternionFromEuler([0, 0, yaw]),
                                        physicsClientId=c)
                self.bodies[uid] = Body(uid, "object", o.class_name, o.dims, (o.x, o.y, h / 2), yaw, o.room)
            else:
                self._box([l / 2, w / 2, h / 2], [o.x, o.y, h / 2], yaw, o.color, "object", o.class_name, o.dims,
                          o.room)
        self.pad_uid = None
        if plan.pad is not None:
            self.pad_uid = self._build_pad(plan.pad)

    def _build_pad(self, pad: Pad) -> int:
        import pybullet as p

        c = self.client
        s = pad.size / 2
        # A flat quad with its own texture coordinates, so the "H" maps once onto it.
        verts = [[-s, -s, 0.0], [s, -s, 0.0], [s, s, 0.0], [-s, s, 0.0]]
        uvs = [[0, 1], [1, 1], [1, 0], [0, 0]]
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=[0, 1, 2, 0, 2, 3], uvs=uvs,
                                  normals=[[0, 0, 1]] * 4, physicsClientId=c)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[s, s, 0.002], physicsClientId=c)
        yaw = math.radians(pad.yaw_deg)
        uid = p.createMultiBody(0, col, vis, [pad.x, pad.y, 0.003], p.getQuaternionFromEuler([0, 0, yaw]),
                                physicsClientId=c)
        tex_path = Path(self._tmp.name) / "pad_H.png"
        _pad_texture(tex_path)
        tex = p.loadTexture(str(tex_path), physicsClientId=c)
        p.changeVisualShape(uid, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=c)
        self.bodies[uid] = Body(uid, "pad", "landing_pad", (0.005, pad.size, pad.size), (pad.x, pad.y, 0.003), yaw,
                                pad.room)
        return uid

    # --- queries --------------------------------------------------------------------------------
    def objects(self) -> list[Body]:
        return [b for b in self.bodies.values() if b.kind in ("object", "pad")]

    def is_structure(self, uid: int) -> bool:
        b = self.bodies.get(uid)
        return b is not None and b.kind in ("floor", "ceiling", "wall")

    def name_of(self, uid: int) -> str:
        b = self.bodies.get(uid)
        if b is None:
            return f"body {uid}"
        return b.class_name if b.room is None else f"{b.class_name} (room {b.room})"

    def close(self) -> None:
        self._tmp.cleanup()
