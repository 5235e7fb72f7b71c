"""Per-message time of the shield's depth-map work and of its near memory:

- in the depth process, per metric map of 320x240 (the simulator's frame): the
  level points (perception/corridor.py ``level_points``), the corridor ahead,
  the free profile (5° steps) and the level range scan (2.5° bins);
- in the orchestrator: the near memory taking in one scan (decide/near_memory.py
  ``observe``, with N points already kept), the four horizontal ToF readings
  (``observe_beams``, with N beam hits kept), handing out its points (``near``),
  and the slow zone over them (decide/shield.py ``slow_near_points``, a decision
  with a turn).

The map is a room: a wall 3 m ahead, the floor 1.2 m below, a jamb 0.6 m ahead
on the right. Run: .venv/bin/python bench/shield.py [--json]. Times are the
median over repeated runs (and the 90th percentile).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table, stats, timeit

from dronesem.decide import shield
from dronesem.decide.near_memory import NearMemory
from dronesem.perception import corridor

H, W = 240, 320
F = 120 / math.tan(math.radians(30))
CX, CY, PITCH = 160.0, 120.0, 10.0


def room() -> np.ndarray:
    v = (np.arange(H)[:, None] - CY) / F
    u = (np.arange(W)[None, :] - CX) / F
    p = math.radians(PITCH)
    fwd = np.cos(p) - v * np.sin(p)
    down = np.sin(p) + v * np.cos(p)
    z = np.where(fwd > 0, 3.0 / fwd, np.inf) * np.ones((1, W))
    z = np.minimum(z, np.where(down > 1e-6, 1.2 / np.maximum(down, 1e-6), np.inf))
    zj = (0.6 / fwd) * np.ones((1, W))
    right = u * zj
    return np.where((right >= 0.12) & (right <= 0.5) & (zj < z), zj, z).astype(np.float32)


def memory_with(points: int, beams: bool = False) -> NearMemory:
    """A memory holding ``points`` kept points around the drone (out of the view):
    the camera's, or with ``beams`` the ToF beams' (a 27° cone)."""
    mem = NearMemory(keep_s=8.0, camera_offset_fwd_m=0.12, beam_fov_deg=27.0 if beams else 0.0)
    mem.track(0.0, (0.0, 0.0, 0.0))
    cells = mem._beam_cells if beams else mem._cells
    rng = np.random.default_rng(0)
    for i in range(points):
        a = rng.uniform(math.radians(60), math.radians(300))  # beside and behind: out of the view
        r = rng.uniform(0.3, 1.4)
        cells[(i, 0)] = (r * math.cos(a), r * math.sin(a), 0.0, mem.moving_s)  # north, east, seen, seen moving
    return mem


def take_beams(mem: NearMemory) -> None:
    mem._beams_at = -math.inf  # every call is taken (the orchestrator takes one per 50 ms)
    mem.observe_beams({"front": 600, "right": 400, "back": None, "left": 1200}, 0.0)


def main() -> int:
    args = parser(__doc__.splitlines()[0]).parse_args()
    z = room()
    half = corridor.half_view_deg(W, F, CX)
    pts = corridor.level_points(z, F, F, CX, CY, PITCH)
    scan = [None if m is None else int(m * 1000) for m in corridor.scan_in(pts, half, 0.3, 2.5)]
    rows, figures = [], {}

    def row(name: str, ms: list[float]) -> None:
        s = stats(ms)
        figures[name] = s
        rows.append([name, f"{s['median_ms']:.3f}", f"{s['p90_ms']:.3f}"])

    row("level points (320x240, stride 2)", timeit(lambda: corridor.level_points(z, F, F, CX, CY, PITCH), 50))
    row("corridor ahead", timeit(lambda: corridor.nearest_in(pts, 0.4, 0.3), 50))
    row("free profile, 5° steps", timeit(lambda: corridor.profile_in(pts, half, 0.4, 0.3, 5.0), 30))
    row("level scan, 2.5° bins", timeit(lambda: corridor.scan_in(pts, half, 0.3, 2.5), 50))
    for n in (100, 400):
        mem = memory_with(n)
        row(f"memory: take in a scan, {n} kept", timeit(lambda: mem.observe(scan, 2.5, 0.0, 0.0), 50))
        mem = memory_with(n)
        row(f"memory: points out, {n} kept", timeit(lambda: mem.near(0.0), 200))
        near = mem.near(0.0)
        row(f"slow zone over {n} points, with a turn",
            timeit(lambda: shield.slow_near_points(0.5, 0.1, 0.3, near, 0.16, 90, 30, 150), 200))
        mem = memory_with(n, beams=True)
        row(f"memory: take in the four beams, {n} beam hits kept", timeit(lambda: take_beams(mem), 50))
    print_table("shield: depth-map corridor, profile, scan; near memory", ["stage", "median ms", "p90 ms"],
                rows, {"map": f"{W}x{H} (wall 3 m, floor 1.2 m below, a jamb 0.6 m ahead)"})
    if args.json:
        emit_json({"inputs": {"map": f"{W}x{H}", "scan_step_deg": 2.5}, "figures": figures})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
