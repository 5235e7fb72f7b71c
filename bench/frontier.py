"""Per-call time of the frontier policy's map (decide/frontier_map.py), on the paper's house:

- taking in one depth scan (31 bins of 2.5°, each freeing its width) and the four
  horizontal ToF beams;
- planning to the nearest frontier (Dijkstra over the free cells) with the house
  mapped from N poses: the orchestrator plans once a decision (2 Hz; up to three
  tries, wary first), in the thread that also runs the reflex.

The scans are cast in the simulator's world (pybullet rays against the walls and
furniture of configs/world.yaml) at the camera's level, 1 m up. Run:
.venv/bin/python bench/frontier.py [--json] [--poses N]. Times are the median
over repeated runs (and the 90th percentile).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table, stats, timeit

from dronesem.config import load_config, resolve_path
from dronesem.decide.frontier_map import FrontierMap
from dronesem.decide.near_memory import BEAM_BEARING_RAD
from dronesem.perception.corridor import profile_bearings_deg

BEARINGS = profile_bearings_deg(31, 2.5)
HEIGHT_M = 1.0


def caster(world_path: str):
    """A function (north, east, headings) -> ranges (m, None beyond 8 m) in the built world."""
    import pybullet as pb

    from dronesem.sim.world import World, load_floor_plan

    client = pb.connect(pb.DIRECT)
    World(load_floor_plan(world_path), client).build()

    def cast(north: float, east: float, headings: list[float]) -> list[float | None]:
        start = [east, north, HEIGHT_M]
        ends = [[east + 8 * math.sin(h), north + 8 * math.cos(h), HEIGHT_M] for h in headings]
        hits = pb.rayTestBatch([start] * len(ends), ends, physicsClientId=client)
        return [None if h[0] < 0 else 8.0 * h[2] for h in hits]

    return cast


def main() -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--poses", type=int, default=60, help="poses the house is mapped from before planning")
    args = p.parse_args()
    world = str(resolve_path(load_config(None, [])["sim"]["world"]))
    cast = caster(world)
    rng = np.random.default_rng(0)
    # Poses over rooms 1-5 (x 0..12, y 0..8 without the guest room at x 8..12, y 4..8).
    poses = []
    while len(poses) < args.poses:
        e, n = rng.uniform(0.5, 11.5), rng.uniform(0.5, 7.5)
        if not (e > 8.0 and n > 4.0):
            poses.append((n, e, rng.uniform(0, math.tau)))
    m = FrontierMap()
    scans = []
    for n, e, h in poses:
        r = cast(n, e, [h + math.radians(b) for b in BEARINGS])
        s = [None if v is None else int(v * 1000) for v in r]
        scans.append(s)
        m.observe_scan((n, e, h), s, BEARINGS, 0.0)
        m.mark_body(n, e)
    rows, figures = [], {}

    def row(name: str, ms: list[float]) -> None:
        s = stats(ms)
        figures[name] = s
        rows.append([name, f"{s['median_ms']:.3f}", f"{s['p90_ms']:.3f}"])

    fresh = FrontierMap()
    n0, e0, h0 = poses[0]
    row("take in a scan (31 bins)", timeit(lambda: fresh.observe_scan((n0, e0, h0), scans[0], BEARINGS, 0.0), 50))
    beams = {"front": 1800, "right": 600, "back": None, "left": 2400}
    row("take in the four beams", timeit(lambda: fresh.observe_beams((n0, e0, h0), beams, BEAM_BEARING_RAD,
                                                                     ("back",)), 50))
    plan = m.plan(2.0, 2.0, 0.3, 0.7)
    row(f"plan from the porch, house mapped from {args.poses} poses",
        timeit(lambda: m.plan(2.0, 2.0, 0.3, 0.7), 20))
    row("... wary (clearance from every cell a range ended in: the policy's first try)",
        timeit(lambda: m.plan(2.0, 2.0, 0.3, 0.7, wary=True), 20))
    print_table("frontier map: scans in, plan out", ["stage", "median ms", "p90 ms"], rows,
                {"world": Path(world).name, "poses": args.poses, "cell": f"{m.cell} m",
                 "explored": f"{m.explored_m2():.0f} m²",
                 "plan": "none" if plan is None else f"{plan.length_m:.1f} m to a frontier of {plan.frontier_cells} cells"})
    if args.json:
        emit_json({"inputs": {"world": Path(world).name, "poses": args.poses, "cell_m": m.cell,
                              "explored_m2": round(m.explored_m2(), 1)}, "figures": figures})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
