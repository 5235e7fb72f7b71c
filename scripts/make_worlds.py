#!/usr/bin/env python3
"""Write generated floor plans (dronesem.sim.worldgen) in configs/world.yaml's format.

    python scripts/make_worlds.py --out runs/worlds --count 200 --seed 0

writes world_0000.yaml ... (seeds seed .. seed + count - 1). Fly one with
``dronesem up --set sim.world=runs/worlds/world_0000.yaml``. The paper's house
(configs/world.yaml) is never among them: it is held out for evaluation.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from dronesem.sim import worldgen  # noqa: E402
from dronesem.sim.world import load_floor_plan  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/worlds", help="folder for the world files")
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="seed of the first world")
    args = ap.parse_args(argv)
    out = Path(args.out)
    for s in range(args.seed, args.seed + args.count):
        path = worldgen.write(s, out / f"world_{s:04d}.yaml")
        plan = load_floor_plan(path)  # what it wrote reads back
        print(f"{path}: {len(plan.rooms)} rooms, {len(plan.doors)} doors, {len(plan.objects)} objects")
    return 0


if __name__ == "__main__":
    sys.exit(main())
