"""The teacher: the label of a scene, from a planner that knows the floor plan
and the pad (docs/architecture.md §12). It labels the held-out LLM scenes and
the fine-tuning data; flown as a policy it is an oracle (it reads the true pose).

The rule, in the order it is applied (every constant is a field of
:class:`TeacherParams`):

1. **Shield reflex.** When any adjusted clearance of J_k is at or below
   ``shield.reflex_mm`` (30 mm) the label is the orchestrator's own reflex
   (``decide.shield.reflex``: away from that side at ``shield.reflex_speed``,
   with vertical centring) and yaw 0.
2. **Over the pad**: hover, ``(0, 0, 0, 0)``; the mission lands on it.
3. **Route.** The floor plan is rasterised on a ``cell_m`` (0.1 m) grid at
   flight height: full-height walls (doorways open; the lintels are above
   the drone) and every piece of furniture are obstacles. Each free cell costs
   its length times ``1 + near_cost * max(0, 1 - d / near_m)**2``, with ``d``
   the distance to the nearest obstacle (0.6 m), so the route keeps to the
   middle of doorways and away from walls; cells closer than ``blocked_m``
   (0.12 m) to an obstacle are not passable. Dijkstra from the pad's cell
   gives every cell its cost-to-go and its next cell; the **waypoint** is the
   point ``lookahead_m`` (1.0 m) along that route from the drone's cell.
4. **Heading.** ``b`` is the waypoint's bearing from the drone's heading,
   positive to the right (body frame: vx forward, vy right). The label's yaw
   is ``b`` limited to ±``max_yaw`` (0.8 rad): turn toward the waypoint.
5. **Speed.** ``s = limits.vxy * max(0, cos b) * f``, with
   ``f = clip((c - slow_from_mm) / (slow_full_mm - slow_from_mm), slow_min, 1)``
   and ``c`` the smallest adjusted horizontal clearance (front, left, right;
   a missing reading counts as far): slower near walls and in doorways, and
   only turning when the waypoint is beside or behind. Velocity toward the
   waypoint: ``vx = s cos b``, ``vy = s sin b``.
6. **Away from near walls.** For each horizontal side whose adjusted
   clearance ``c`` is under ``push_mm`` (300 mm), add ``push_speed * (1 - c /
   push_mm)`` (0.3 m/s at most) pointing away from that side; then clamp to
   ``limits:``.
7. **Height.** ``vz`` is the orchestrator's vertical centring
   (``decide.shield.centring_vz`` with ``orchestrator.centre_deadband_mm``):
   climb when there is more room above than below, descend otherwise.
8. **Rounding** as the model writes its numbers (``llm.max_decimals``:
   vx, vy, vz to 0.1 m/s, yaw to 0.01 rad).

Only the route and the heading use what the drone cannot see (its pose and
the floor plan); the speed, the shield and the height follow from J_k's own
clearances, so those parts of a label can be checked from the input alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..conventions import wrap_pi
from ..decide import output, shield
from ..sim.world import FloorPlan

HORIZONTAL_PUSH = (("front", (-1.0, 0.0)), ("left", (0.0, 1.0)), ("right", (0.0, -1.0)),
                   ("back", (1.0, 0.0)))


@dataclass(frozen=True)
class TeacherParams:
    cell_m: float = 0.1
    blocked_m: float = 0.12
    near_m: float = 0.6
    near_cost: float = 10.0
    lookahead_m: float = 1.0
    max_yaw: float = 0.8
    slow_from_mm: float = 100.0
    slow_full_mm: float = 600.0
    slow_min: float = 0.3
    push_mm: float = 300.0
    push_speed: float = 0.3


@dataclass
class Label:
    vx: float
    vy: float
    vz: float
    yaw: float
    why: str  # reflex | pad | route | unreachable
    waypoint: tuple[float, float] | None = None
    cost_to_go_m: float | None = None

    def as_dict(self) -> dict:
        return {"vx": self.vx, "vy": self.vy, "vz": self.vz, "yaw": self.yaw}


def decimals_of(config: dict) -> tuple:
    """``llm.max_decimals`` per key (vx, vy, vz, yaw): the rounding of a label."""
    return output.decimals_per_key(config["llm"]["max_decimals"])


def round_label(vx: float, vy: float, vz: float, yaw: float, decimals=(1, 1, 1, 2)) -> tuple:
    # +0.0 turns -0.0 into 0.0: the text "-0.0" is not what a label means.
    return tuple(round(float(v), int(d)) + 0.0 for v, d in zip((vx, vy, vz, yaw), decimals))


class RoutePlanner:
    """Cost-to-go to the pad over a grid of the floor plan (rule steps 3-4)."""

    def __init__(self, plan: FloorPlan, params: TeacherParams | None = None):
        from scipy import ndimage
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        if plan.pad is None:
            raise ValueError(f"{plan.source or 'floor plan'}: no landing_pad; the teacher routes to the pad")
        self.plan = plan
        self.p = pr = params or TeacherParams()
        x0, x1, y0, y1 = plan.bounds
        self.x0, self.y0 = x0 - 0.2, y0 - 0.2
        self.nx = int(math.ceil((x1 - x0 + 0.4) / pr.cell_m))
        self.ny = int(math.ceil((y1 - y0 + 0.4) / pr.cell_m))
        occ = self._occupancy()
        self.dist_m = ndimage.distance_transform_edt(~occ) * pr.cell_m
        free = self.dist_m >= pr.blocked_m
        pen = 1.0 + pr.near_cost * np.clip(1.0 - self.dist_m / pr.near_m, 0.0, None) ** 2
        idx = np.arange(self.nx * self.ny).reshape(self.nx, self.ny)
        rows, cols, w = [], [], []
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):  # each undirected edge once
            j0, j1 = max(0, -dy), self.ny - max(0, dy)
            a = idx[0:self.nx - dx, j0:j1]
            b = idx[dx:self.nx, j0 + dy:j1 + dy]
            a, b = a.ravel(), b.ravel()
            ok = free.ravel()[a] & free.ravel()[b]
            length = pr.cell_m * math.hypot(dx, dy)
            cost = length * (pen.ravel()[a] + pen.ravel()[b]) / 2
            rows += [a[ok], b[ok]]
            cols += [b[ok], a[ok]]
            w += [cost[ok], cost[ok]]
        n = self.nx * self.ny
        graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
        goal = self.cell(plan.pad.x, plan.pad.y)
        if not free[goal]:
            raise ValueError(f"{plan.source or 'floor plan'}: the landing pad is inside an obstacle")
        dist, pred = dijkstra(graph, directed=False, indices=int(idx[goal]), return_predecessors=True)
        self.cost = dist.reshape(self.nx, self.ny)
        self.next = pred.reshape(self.nx, self.ny)  # the neighbour one step closer to the pad
        self.free = free

    def _occupancy(self) -> np.ndarray:
        pr, plan = self.p, self.plan
        xs = self.x0 + (np.arange(self.nx) + 0.5) * pr.cell_m
        ys = self.y0 + (np.arange(self.ny) + 0.5) * pr.cell_m
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        occ = np.zeros((self.nx, self.ny), bool)
        half_t = plan.wall_thickness / 2
        for w in plan.walls():
            if w.z0 > 0:  # a lintel above a doorway: the drone flies under it
                continue
            lo_x, hi_x = min(w.x0, w.x1) - half_t, max(w.x0, w.x1) + half_t
            lo_y, hi_y = min(w.y0, w.y1) - half_t, max(w.y0, w.y1) + half_t
            occ |= (X >= lo_x) & (X <= hi_x) & (Y >= lo_y) & (Y <= hi_y)
        for o in plan.objects:
            _, wd, ln = o.dims
            if o.shape == "cylinder":
                occ |= np.hypot(X - o.x, Y - o.y) <= wd / 2
                continue
            c, s = math.cos(math.radians(o.yaw_deg)), math.sin(math.radians(o.yaw_deg))
            u = c * (X - o.x) + s * (Y - o.y)
            v = -s * (X - o.x) + c * (Y - o.y)
            occ |= (np.abs(u) <= ln / 2) & (np.abs(v) <= wd / 2)
        # Outside every room is solid too (the grid has a margin round the house).
        inside = np.zeros_like(occ)
        for r in plan.rooms:
            inside |= (X >= r.x0) & (X <= r.x1) & (Y >= r.y0) & (Y <= r.y1)
        return occ | ~inside

    def cell(self, x: float, y: float) -> tuple[int, int]:
        i = int(np.clip((x - self.x0) / self.p.cell_m, 0, self.nx - 1))
        j = int(np.clip((y - self.y0) / self.p.cell_m, 0, self.ny - 1))
        return i, j

    def centre(self, i: int, j: int) -> tuple[float, float]:
        return self.x0 + (i + 0.5) * self.p.cell_m, self.y0 + (j + 0.5) * self.p.cell_m

    def clearance_m(self, x: float, y: float) -> float:
        """Distance from (x, y) to the nearest obstacle (grid resolution)."""
        return float(self.dist_m[self.cell(x, y)])

    def start_cell(self, x: float, y: float) -> tuple[int, int] | None:
        """The drone's cell, or the nearest reachable one within 0.5 m (a drone
        pressed against a wall sits in a cell the route does not pass)."""
        i, j = self.cell(x, y)
        if math.isfinite(self.cost[i, j]):
            return i, j
        r = int(math.ceil(0.5 / self.p.cell_m))
        best = None
        for a in range(max(0, i - r), min(self.nx, i + r + 1)):
            for b in range(max(0, j - r), min(self.ny, j + r + 1)):
                if math.isfinite(self.cost[a, b]):
                    d = (a - i) ** 2 + (b - j) ** 2
                    if best is None or d < best[0]:
                        best = (d, a, b)
        return None if best is None else (best[1], best[2])

    def waypoint(self, x: float, y: float) -> tuple[tuple[float, float], float] | None:
        """The point lookahead_m along the route from (x, y) and the cost-to-go
        there from here (m, weighted), or None when the pad cannot be reached."""
        start = self.start_cell(x, y)
        if start is None:
            return None
        i, j = start
        walked = 0.0
        while walked < self.p.lookahead_m:
            k = int(self.next[i, j])
            if k < 0:  # the pad's own cell
                break
            ni, nj = divmod(k, self.ny)
            walked += self.p.cell_m * math.hypot(ni - i, nj - j)
            i, j = ni, nj
        return self.centre(i, j), float(self.cost[start])


class Teacher:
    """``label(x, y, yaw_world, adjusted)`` for one floor plan and config."""

    def __init__(self, plan: FloorPlan, config: dict, params: TeacherParams | None = None):
        self.plan = plan
        self.config = config
        self.p = params or TeacherParams()
        self.route = RoutePlanner(plan, self.p)
        self.decimals = decimals_of(config)

    def label(self, x: float, y: float, yaw_world: float, adjusted: dict[str, int | None]) -> Label:
        """``yaw_world``: the heading in the world frame (rad, counter-clockwise
        from east, as the simulator keeps it); ``adjusted``: J_k's clearances
        (mm after the shield offsets, None for no reading)."""
        cfg, pr = self.config, self.p
        lim, sc, oc = cfg["limits"], cfg["shield"], cfg["orchestrator"]
        vz_max = float(lim["vz"])
        deadband = float(oc["centre_deadband_mm"])
        r = shield.reflex(adjusted, float(sc["reflex_mm"]), float(sc["reflex_speed"]), vz_max, deadband)
        if r is not None:
            return self._out(r.vx, r.vy, r.vz, 0.0, "reflex")
        vz = shield.centring_vz(adjusted, deadband, vz_max)
        if self.plan.pad is not None and self.plan.pad.contains(x, y):
            return self._out(0.0, 0.0, 0.0, 0.0, "pad")
        wp = self.route.waypoint(x, y)
        if wp is None:
            return self._out(0.0, 0.0, vz, 0.0, "unreachable")
        (wx, wy), cost = wp
        # Bearing of the waypoint from the heading, positive to the right (clockwise).
        b = wrap_pi(yaw_world - math.atan2(wy - y, wx - x)) if (wx, wy) != (x, y) else 0.0
        yaw = max(-pr.max_yaw, min(pr.max_yaw, b))
        near = [adjusted.get(s) for s in ("front", "left", "right")]
        c = min((v for v in near if v is not None), default=None)
        f = 1.0 if c is None else min(1.0, max(pr.slow_min, (c - pr.slow_from_mm) / (pr.slow_full_mm - pr.slow_from_mm)))
        s = float(lim["vxy"]) * max(0.0, math.cos(b)) * f
        vx, vy = s * math.cos(b), s * math.sin(b)
        for side, (ax, ay) in HORIZONTAL_PUSH:
            cs = adjusted.get(side)
            if cs is not None and cs < pr.push_mm:
                k = pr.push_speed * (1.0 - cs / pr.push_mm)
                vx, vy = vx + k * ax, vy + k * ay
        lab = self._out(vx, vy, vz, yaw, "route")
        lab.waypoint, lab.cost_to_go_m = (round(wx, 2), round(wy, 2)), round(cost, 2)
        return lab

    def _out(self, vx, vy, vz, yaw, why) -> Label:
        v = output.clamp(vx, vy, vz, yaw, self.config["limits"])
        return Label(*round_label(v.vx, v.vy, v.vz, v.yaw, self.decimals), why=why)
