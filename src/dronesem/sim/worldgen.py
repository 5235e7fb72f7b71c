"""Floor plans for training: seeded random houses in ``configs/world.yaml``'s format.

``generate(seed)`` returns the mapping a world file holds (``dump`` writes it);
``load_floor_plan`` reads what it writes. Each house is a grid of rooms of
varied sizes (some cells merged into larger rooms, some left out), joined by
doorways of varied width and position along the shared walls (a spanning tree,
so every room is reachable, plus a few extra doors for loops). Rooms get a
type (living room, bedroom, kitchen, bathroom, office, hall) and furniture of
the priors' classes (``configs/priors.yaml``) at true sizes, jittered around
the prior, placed against the walls or free-standing, never in front of a
doorway; people stand anywhere; the "H" landing pad lies in one room with a
clear margin around it. Walls, floor, ceiling and every object take varied
colours (each class from its own palette: plants green, refrigerators white or
steel, people in skin and clothing tones), and the renderer's light (direction,
colour, ambient/diffuse/specular) varies per house (``lighting``; a third of the
houses keep pybullet's default light, which is what the paper's house uses).

The paper's house (``configs/world.yaml``) is never generated and never used
for training: it is held out for evaluation (docs/architecture.md §8, §11).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml


@dataclass(frozen=True)
class Kind:
    """A class the generator places: size ranges [min, max] in metres for h, w, l,
    its shape and colour palette (HSV ranges)."""

    name: str
    h: tuple[float, float]
    w: tuple[float, float]
    l: tuple[float, float]  # noqa: E741 (the priors' name)
    shape: str = "box"
    hue: tuple[float, float] = (0.0, 1.0)
    sat: tuple[float, float] = (0.0, 1.0)
    val: tuple[float, float] = (0.2, 0.9)
    wall: float = 0.7  # probability of standing against a wall


# Sizes bracket the priors (configs/priors.yaml: SUN RGB-D / NYU Depth V2 means);
# plants and people have no size prior (they are sized by rule from the image).
KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("bed", (0.45, 0.7), (0.9, 1.8), (1.9, 2.15), hue=(0.0, 1.0), sat=(0.0, 0.4), val=(0.55, 0.95), wall=0.95),
    Kind("chair", (0.78, 1.0), (0.42, 0.6), (0.42, 0.62), hue=(0.0, 1.0), sat=(0.0, 0.7), val=(0.12, 0.7), wall=0.25),
    Kind("sofa", (0.72, 0.95), (0.8, 1.0), (1.5, 2.3), hue=(0.0, 1.0), sat=(0.1, 0.7), val=(0.2, 0.75), wall=0.8),
    Kind("table", (0.4, 0.8), (0.55, 1.0), (0.85, 1.8), hue=(0.04, 0.12), sat=(0.2, 0.7), val=(0.25, 0.8), wall=0.2),
    Kind("bookshelf", (1.4, 2.0), (0.28, 0.45), (0.7, 1.3), hue=(0.0, 1.0), sat=(0.0, 0.6), val=(0.2, 0.9), wall=1.0),
    Kind("refrigerator", (1.55, 1.95), (0.6, 0.8), (0.6, 0.8), hue=(0.0, 1.0), sat=(0.0, 0.06), val=(0.25, 0.97),
         wall=1.0),
    Kind("toilet", (0.7, 0.82), (0.38, 0.5), (0.62, 0.75), hue=(0.0, 1.0), sat=(0.0, 0.04), val=(0.88, 1.0),
         wall=1.0),
    Kind("bathtub", (0.42, 0.58), (0.7, 0.82), (1.4, 1.75), hue=(0.0, 1.0), sat=(0.0, 0.05), val=(0.85, 1.0),
         wall=1.0),
    Kind("potted plant", (0.45, 1.4), (0.28, 0.6), (0.28, 0.6), shape="cylinder", hue=(0.22, 0.42), sat=(0.4, 0.85),
         val=(0.25, 0.7), wall=0.6),
    Kind("person", (1.45, 1.92), (0.4, 0.55), (0.24, 0.36), hue=(0.02, 0.09), sat=(0.25, 0.65), val=(0.3, 0.9),
         wall=0.0),
)}

# What each room type holds: (class, weight).
ROOM_TYPES: dict[str, list[tuple[str, float]]] = {
    "living room": [("sofa", 3), ("table", 3), ("chair", 3), ("potted plant", 2), ("bookshelf", 1.5)],
    "bedroom": [("bed", 4), ("chair", 1), ("potted plant", 1), ("bookshelf", 1), ("table", 0.7)],
    "kitchen": [("table", 3), ("chair", 4), ("refrigerator", 2.5), ("potted plant", 0.7)],
    "bathroom": [("toilet", 3), ("bathtub", 2), ("potted plant", 0.5)],
    "office": [("table", 3), ("chair", 3), ("bookshelf", 2.5), ("potted plant", 1.5), ("sofa", 0.5)],
    "hall": [("potted plant", 3), ("chair", 1.5), ("bookshelf", 1), ("sofa", 0.5), ("table", 0.5)],
}
# At most one of these per room.
SINGLE = {"bed", "bathtub", "refrigerator", "toilet"}

# The detector's classes, in label order: every class the generator places, then the pad.
PAD_CLASS = "landing_pad"  # the simulator's body name and mission.pad_class
CLASSES: list[str] = ["bed", "chair", "sofa", "table", "bookshelf", "refrigerator", "toilet", "bathtub",
                      "potted plant", "person", PAD_CLASS]


def class_index(name: str) -> int | None:
    """The label index of a world's class name (the pad body's "landing_pad" too), or None."""
    from ..perception.priors import normalise_name

    n = normalise_name(name)
    for i, c in enumerate(CLASSES):
        if normalise_name(c) == n:
            return i
    return None


def _hsv(rng: np.random.Generator, hue, sat, val) -> list[float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(*hue) % 1.0, rng.uniform(*sat), rng.uniform(*val))
    return [round(float(min(max(v, 0.0), 1.0)), 3) for v in (r, g, b)]


def _person_color(rng: np.random.Generator) -> list[float]:
    if rng.random() < 0.6:  # skin tones, as the paper's house draws its people
        return _hsv(rng, (0.02, 0.09), (0.25, 0.65), (0.3, 0.92))
    return _hsv(rng, (0.0, 1.0), (0.1, 0.8), (0.15, 0.75))  # clothing


def _fridge_color(rng: np.random.Generator) -> list[float]:
    if rng.random() < 0.7:
        return _hsv(rng, (0.0, 1.0), (0.0, 0.03), (0.82, 0.97))  # white
    return _hsv(rng, (0.55, 0.65), (0.0, 0.08), (0.25, 0.7))  # steel, graphite


def object_color(kind: Kind, rng: np.random.Generator) -> list[float]:
    if kind.name == "person":
        return _person_color(rng)
    if kind.name == "refrigerator":
        return _fridge_color(rng)
    if kind.name == "table" and rng.random() < 0.3:
        return _hsv(rng, (0.0, 1.0), (0.0, 0.15), (0.15, 0.95))  # painted, glass-grey, white
    if kind.name == "chair" and rng.random() < 0.5:
        return _hsv(rng, (0.04, 0.12), (0.3, 0.8), (0.15, 0.6))  # wood
    return _hsv(rng, kind.hue, kind.sat, kind.val)


# --- layout ----------------------------------------------------------------------------------------
@dataclass
class _Room:
    id: int
    name: str
    x0: float
    x1: float
    y0: float
    y1: float

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)


def _shared(a: _Room, b: _Room) -> tuple[str, float, float, float] | None:
    for la, lb in ((a.x1, b.x0), (a.x0, b.x1)):
        if abs(la - lb) < 1e-6:
            lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
            if hi - lo > 1e-6:
                return ("x", la, lo, hi)
    for la, lb in ((a.y1, b.y0), (a.y0, b.y1)):
        if abs(la - lb) < 1e-6:
            lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
            if hi - lo > 1e-6:
                return ("y", la, lo, hi)
    return None


def _connected(cells: set[tuple[int, int]]) -> bool:
    if not cells:
        return False
    start = next(iter(cells))
    seen, todo = {start}, [start]
    while todo:
        r, c = todo.pop()
        for n in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if n in cells and n not in seen:
                seen.add(n)
                todo.append(n)
    return len(seen) == len(cells)


def _layout(rng: np.random.Generator) -> list[_Room]:
    ncols = int(rng.choice([2, 3, 3, 4]))
    nrows = int(rng.choice([1, 2, 2, 3]))
    if ncols * nrows < 3:
        nrows = 2
    widths = rng.uniform(2.8, 5.5, ncols)
    heights = rng.uniform(2.8, 5.0, nrows)
    xs = np.concatenate([[0.0], np.cumsum(widths)]).round(2)
    ys = np.concatenate([[0.0], np.cumsum(heights)]).round(2)
    cells = {(r, c) for r in range(nrows) for c in range(ncols)}
    # Leave out a cell or two (L- and U-shaped houses) while all stay connected.
    for _ in range(int(rng.integers(0, 3)) if len(cells) >= 5 else 0):
        cand = sorted(cells)[int(rng.integers(len(cells)))]
        if _connected(cells - {cand}):
            cells.discard(cand)
    # Merge some horizontally adjacent cells into one larger room.
    groups: list[list[tuple[int, int]]] = []
    used: set[tuple[int, int]] = set()
    for r in range(nrows):
        c = 0
        while c < ncols:
            if (r, c) not in cells:
                c += 1
                continue
            g = [(r, c)]
            if (r, c + 1) in cells and rng.random() < 0.2:
                g.append((r, c + 1))
            groups.append(g)
            used.update(g)
            c += len(g)
    rooms = []
    for i, g in enumerate(groups):
        r = g[0][0]
        c0, c1 = g[0][1], g[-1][1]
        rooms.append(_Room(i + 1, "", float(xs[c0]), float(xs[c1 + 1]), float(ys[r]), float(ys[r + 1])))
    return rooms


def _doors(rooms: list[_Room], rng: np.random.Generator) -> list[dict]:
    pairs = []
    for i, a in enumerate(rooms):
        for b in rooms[i + 1:]:
            e = _shared(a, b)
            if e is not None and e[3] - e[2] >= 1.3:
                pairs.append((a.id, b.id, e))
    order = [pairs[k] for k in rng.permutation(len(pairs))]
    parent = {r.id: r.id for r in rooms}

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    doors = []
    for a, b, (_, _, lo, hi) in order:
        tree = find(a) != find(b)
        if not tree and rng.random() > 0.3:
            continue
        parent[find(a)] = find(b)
        span = hi - lo
        width = float(min(rng.uniform(0.75, 1.3), span - 0.4))
        doors.append({"rooms": [a, b], "width": round(width, 2), "at": round(float(rng.uniform(0.15, 0.85)), 2)})
    return doors


def _door_geometry(rooms: list[_Room], doors: list[dict]) -> list[tuple[str, float, float, float]]:
    """(axis, line, centre, width) per door, placed as world.py places it."""
    by_id = {r.id: r for r in rooms}
    out = []
    for d in doors:
        axis, line, lo, hi = _shared(by_id[d["rooms"][0]], by_id[d["rooms"][1]])
        w = d["width"]
        c = min(max(lo + d["at"] * (hi - lo), lo + w / 2), hi - w / 2)
        out.append((axis, line, c, w))
    return out


class _Free:
    """Footprints taken so far (oriented rectangles as polygons) and keep-out zones."""

    def __init__(self):
        self.polys: list[np.ndarray] = []

    @staticmethod
    def rect(x: float, y: float, l: float, w: float, yaw: float) -> np.ndarray:  # noqa: E741
        c, s = math.cos(yaw), math.sin(yaw)
        pts = np.array([[l / 2, w / 2], [-l / 2, w / 2], [-l / 2, -w / 2], [l / 2, -w / 2]])
        return pts @ np.array([[c, s], [-s, c]]) + np.array([x, y])

    @staticmethod
    def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
        # Separating axis test for two convex quads.
        for poly in (a, b):
            for i in range(4):
                e = poly[(i + 1) % 4] - poly[i]
                n = np.array([-e[1], e[0]])
                pa, pb = a @ n, b @ n
                if pa.max() < pb.min() or pb.max() < pa.min():
                    return False
        return True

    def fits(self, poly: np.ndarray) -> bool:
        return not any(self._overlap(poly, q) for q in self.polys)

    def add(self, poly: np.ndarray) -> None:
        self.polys.append(poly)


def _keepouts(doors_geo, free: _Free, depth: float = 0.9) -> None:
    for axis, line, c, w in doors_geo:
        half_w = w / 2 + 0.25
        if axis == "x":
            poly = np.array([[line - depth, c - half_w], [line + depth, c - half_w],
                             [line + depth, c + half_w], [line - depth, c + half_w]])
        else:
            poly = np.array([[c - half_w, line - depth], [c + half_w, line - depth],
                             [c + half_w, line + depth], [c - half_w, line + depth]])
        free.add(poly)


def _inside(poly: np.ndarray, room: _Room, margin: float) -> bool:
    return bool((poly[:, 0] >= room.x0 + margin).all() and (poly[:, 0] <= room.x1 - margin).all()
                and (poly[:, 1] >= room.y0 + margin).all() and (poly[:, 1] <= room.y1 - margin).all())


def _place(rng, room: _Room, free: _Free, l: float, w: float, against_wall: bool, margin: float,  # noqa: E741
           gap: float = 0.12, tries: int = 40, any_yaw: bool = False) -> tuple[float, float, float] | None:
    """A free position and yaw (rad) for an l x w footprint in the room, or None."""
    wall_off = 0.05 + 0.06  # half the wall thickness and a little air
    for _ in range(tries):
        if against_wall:
            side = int(rng.integers(4))
            # l runs along the wall; the object's back (its w) faces it.
            if side in (0, 1):  # south / north wall: l along x
                yaw = 0.0
                x = rng.uniform(room.x0 + l / 2 + wall_off, room.x1 - l / 2 - wall_off) if room.x1 - room.x0 > l + 2 * wall_off else None
                y = room.y0 + wall_off + w / 2 if side == 0 else room.y1 - wall_off - w / 2
            else:
                yaw = math.pi / 2
                y = rng.uniform(room.y0 + l / 2 + wall_off, room.y1 - l / 2 - wall_off) if room.y1 - room.y0 > l + 2 * wall_off else None
                x = room.x0 + wall_off + w / 2 if side == 2 else room.x1 - wall_off - w / 2
            if x is None or y is None:
                continue
            if rng.random() < 0.5:
                yaw += math.pi  # facing the other way: same footprint
        else:
            yaw = rng.uniform(-math.pi, math.pi) if any_yaw or rng.random() < 0.35 else \
                float(rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2]))
            x = rng.uniform(room.x0 + margin, room.x1 - margin)
            y = rng.uniform(room.y0 + margin, room.y1 - margin)
        poly = _Free.rect(x, y, l, w, yaw)
        if not _inside(poly, room, wall_off - 1e-6):
            continue
        if free.fits(_Free.rect(x, y, l + 2 * gap, w + 2 * gap, yaw)):
            free.add(poly)
            return float(x), float(y), float(yaw)
    return None


def _cover_pad(rng: np.random.Generator, share: float, pad: dict, pad_poly: np.ndarray, room: _Room,
               free: _Free) -> dict | None:
    """With probability ``share``, a piece of furniture squared with the pad and
    reaching 0.1-0.4 m over one of its edges (short of its centre), inside the
    room and clear of the rest (``free`` less ``pad_poly``, the pad's footprint);
    None when not drawn or nothing fits."""
    if rng.random() >= share:
        return None
    others = _Free()
    others.polys = [q for q in free.polys if not (q.shape == pad_poly.shape and np.allclose(q, pad_poly))]
    half = pad["size"] / 2
    base = math.radians(pad["yaw"])
    for _ in range(30):
        kind = KINDS[COVER_CLASSES[int(rng.integers(len(COVER_CLASSES)))]]
        h, w, l = _dims(kind, rng)  # noqa: E741
        side = int(rng.integers(4))  # which pad edge: +x, +y, -x, -y in the pad's frame
        along_x = bool(rng.integers(2))  # the object's length across or along that edge
        yaw = base + (0.0 if along_x else math.pi / 2)
        ext = (l if along_x else w) / 2 if side % 2 == 0 else (w if along_x else l) / 2
        reach = half + ext - rng.uniform(0.1, min(0.4, half - 0.1))  # never over the pad's centre
        lateral = rng.uniform(-half, half)
        dx, dy = (reach, lateral) if side % 2 == 0 else (lateral, reach)
        if side >= 2:
            dx, dy = -dx, -dy
        c, s_ = math.cos(base), math.sin(base)
        x, y = pad["x"] + c * dx - s_ * dy, pad["y"] + s_ * dx + c * dy
        poly = _Free.rect(x, y, l, w, yaw)
        if _inside(poly, room, 0.11) and others.fits(_Free.rect(x, y, l + 0.24, w + 0.24, yaw)):
            free.add(poly)
            return {"class": kind.name, "room": room.id, "x": round(x, 3), "y": round(y, 3),
                    "yaw": round(math.degrees(yaw), 1), "dims": [h, w, l], "shape": kind.shape,
                    "color": object_color(kind, rng)}
    return None


def _dims(kind: Kind, rng: np.random.Generator) -> list[float]:
    h = rng.uniform(*kind.h)
    w = rng.uniform(*kind.w)
    l = w if kind.shape == "cylinder" else rng.uniform(*kind.l)  # noqa: E741
    if kind.shape == "box" and l < w and kind.name != "person":
        l, w = w, l  # noqa: E741  (the priors' w is the shorter side; a person's w is across the shoulders)
    return [round(float(h), 3), round(float(w), 3), round(float(l), 3)]


def _neutral(rng, light=(0.55, 0.95), sat=(0.0, 0.3)) -> list[float]:
    return _hsv(rng, (0.0, 1.0), sat, light)


def _lighting(rng: np.random.Generator) -> dict | None:
    if rng.random() < 1 / 3:
        return None  # pybullet's default light
    az, el = rng.uniform(-math.pi, math.pi), rng.uniform(0.35, 1.45)
    d = [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    warm = rng.uniform(-0.12, 0.12)
    color = [1.0, 1.0 - abs(warm) * 0.5, 1.0 - max(warm, 0) - max(-warm, 0) * 0.2]
    return {
        "direction": [round(v, 3) for v in d],
        "color": [round(float(min(max(v, 0.0), 1.0)), 3) for v in color],
        "ambient": round(float(rng.uniform(0.35, 0.8)), 3),
        "diffuse": round(float(rng.uniform(0.2, 0.7)), 3),
        "specular": round(float(rng.uniform(0.0, 0.25)), 3),
    }


# Furniture that may stand over the pad's edge (pad_cover): low and wide, as the
# paper's house has its bed over a corner of the pad.
COVER_CLASSES = ("bed", "sofa", "table", "chair")


def generate(seed: int, pad_cover: float = 0.0) -> dict:
    """One random house as a world-file mapping (configs/world.yaml's format).

    ``pad_cover``: the share of houses with a piece of furniture standing over one
    edge of the pad, so the camera sees the pad cut by it (drawn from a random
    stream of its own: a house with ``pad_cover`` 0 is the same as before)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x57A7]))
    rooms = _layout(rng)
    doors = _doors(rooms, rng)
    geo = _door_geometry(rooms, doors)
    types = list(ROOM_TYPES)
    for r in rooms:
        r.name = types[int(rng.integers(len(types)))] if r.area > 6 else str(rng.choice(["bathroom", "hall"]))
    wall_height = round(float(rng.uniform(2.4, 3.0)), 2)
    door_height = round(float(min(rng.uniform(1.95, 2.2), wall_height - 0.25)), 2)
    free = _Free()
    _keepouts(geo, free)
    objects: list[dict] = []

    # The pad first, with a clear margin, in any room big enough for it.
    pad = pad_poly = None
    pad_rooms = [r for r in rooms if min(r.x1 - r.x0, r.y1 - r.y0) >= 2.4] or rooms
    size = float(rng.uniform(0.8, 1.2))
    for k in rng.permutation(len(pad_rooms)).tolist() * 2:
        pr = pad_rooms[k]
        spot = _place(rng, pr, free, size + 0.4, size + 0.4, False, size / 2 + 0.3, tries=80, any_yaw=True)
        if spot is not None:
            pad_poly = _Free.rect(spot[0], spot[1], size + 0.4, size + 0.4, spot[2])  # as _place added it
            pad = {"room": pr.id, "x": round(spot[0], 3), "y": round(spot[1], 3), "size": round(size, 3),
                   "yaw": round(math.degrees(spot[2]) % 90.0, 1)}
            break
        size = 0.8  # a smaller pad on the second round
    cover = None
    if pad is not None and pad_cover > 0:
        cover = _cover_pad(np.random.default_rng(np.random.SeedSequence([int(seed), 0xC0BE])), pad_cover,
                           pad, pad_poly, next(r for r in rooms if r.id == pad["room"]), free)
    if cover is not None:
        objects.append(cover)

    for r in rooms:
        choices = ROOM_TYPES[r.name]
        names = [c for c, _ in choices]
        weights = np.array([wt for _, wt in choices], float)
        n = int(rng.integers(1, max(2, min(7, int(r.area / 2.5)) + 1)))
        placed_single: set[str] = set()
        for _ in range(n):
            name = names[int(rng.choice(len(names), p=weights / weights.sum()))]
            if name in SINGLE and name in placed_single:
                continue
            kind = KINDS[name]
            dims = _dims(kind, rng)
            h, w, l = dims  # noqa: E741
            spot = _place(rng, r, free, l, w, rng.random() < kind.wall, max(l, w) / 2 + 0.15)
            if spot is None:
                continue
            placed_single.add(name)
            objects.append({"class": name, "room": r.id, "x": round(spot[0], 3), "y": round(spot[1], 3),
                            "yaw": round(math.degrees(spot[2]), 1), "dims": dims, "shape": kind.shape,
                            "color": object_color(kind, rng)})
            # Chairs come with tables, sometimes.
            if name == "table" and rng.random() < 0.6:
                for _k in range(int(rng.integers(1, 4))):
                    ck = KINDS["chair"]
                    cd = _dims(ck, rng)
                    cs = _place(rng, r, free, cd[2], cd[1], False, 0.4, tries=15)
                    if cs is not None:
                        objects.append({"class": "chair", "room": r.id, "x": round(cs[0], 3), "y": round(cs[1], 3),
                                        "yaw": round(math.degrees(cs[2]), 1), "dims": cd, "shape": "box",
                                        "color": object_color(ck, rng)})

    # People, anywhere there is room.
    for _ in range(int(rng.choice([0, 1, 1, 2, 2, 3]))):
        r = rooms[int(rng.integers(len(rooms)))]
        kind = KINDS["person"]
        dims = _dims(kind, rng)
        spot = _place(rng, r, free, dims[2], dims[1], False, 0.4, any_yaw=True)
        if spot is not None:
            objects.append({"class": "person", "room": r.id, "x": round(spot[0], 3), "y": round(spot[1], 3),
                            "yaw": round(math.degrees(spot[2]), 1), "dims": dims, "shape": "box",
                            "color": object_color(kind, rng)})

    # The start: a free spot, preferably not in the pad's room.
    order = [r for r in rooms if pad is None or r.id != pad["room"]] or rooms
    start = None
    for r in [order[int(rng.integers(len(order)))]] + rooms:
        spot = _place(rng, r, free, 0.6, 0.6, False, 0.5, tries=60)
        if spot is not None:
            start = {"room": r.id, "x": round(spot[0], 3), "y": round(spot[1], 3),
                     "yaw": round(float(rng.uniform(-180, 180)), 1)}
            break
    if start is None:  # every room is full: the centre of the first
        r = rooms[0]
        start = {"room": r.id, "x": round((r.x0 + r.x1) / 2, 3), "y": round((r.y0 + r.y1) / 2, 3), "yaw": 0.0}

    floor = _hsv(rng, (0.04, 0.11), (0.25, 0.7), (0.25, 0.7)) if rng.random() < 0.5 else \
        _neutral(rng, (0.2, 0.85), (0.0, 0.35))
    out = {
        "generated": {"seed": int(seed), "by": "dronesem.sim.worldgen"},
        "wall_height": wall_height,
        "wall_thickness": 0.1,
        "door_height": door_height,
        "colors": {"floor": floor, "ceiling": _neutral(rng, (0.8, 0.98), (0.0, 0.08)),
                   "walls": _neutral(rng, (0.5, 0.97), (0.0, 0.35))},
        "rooms": [{"id": r.id, "name": r.name, "x": [r.x0, r.x1], "y": [r.y0, r.y1]} for r in rooms],
        "doors": doors,
        "start": start,
        "objects": objects,
    }
    light = _lighting(rng)
    if light is not None:
        out["lighting"] = light
    if pad is not None:
        out["landing_pad"] = pad
    return out


class _Flow(yaml.SafeDumper):
    pass


def _flow_dict(dumper, data):
    return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=True)


def dump(world: dict) -> str:
    """The world as YAML: one line per room, door and object, as configs/world.yaml is written."""
    head = {k: v for k, v in world.items() if k not in ("rooms", "doors", "objects", "start", "landing_pad")}
    text = f"# A generated floor plan (dronesem.sim.worldgen, seed {world.get('generated', {}).get('seed')}).\n"
    text += yaml.safe_dump(head, sort_keys=False, default_flow_style=None)
    _Flow.add_representer(dict, _flow_dict)
    for key in ("rooms", "doors", "objects"):
        text += f"{key}:\n"
        for item in world.get(key, []):
            text += "  - " + yaml.dump(item, Dumper=_Flow, sort_keys=False, width=1000).strip() + "\n"
    for key in ("start", "landing_pad"):
        if key in world:
            text += f"{key}: " + yaml.dump(world[key], Dumper=_Flow, sort_keys=False, width=1000).strip() + "\n"
    return text


def write(seed: int, path: str | Path, pad_cover: float = 0.0) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump(generate(seed, pad_cover=pad_cover)))
    return path
