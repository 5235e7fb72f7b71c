"""The synchronous simulation's cost: wall seconds per simulated minute of the
paper's mission (take-off, synchronisation hover, exploring), per policy.

Each policy flies one trial of ``--sim-s`` simulated seconds (``SyncTrial``, the
same code `dronesem eval flights` runs) with the real nodes in lockstep; the
LLM row includes the model's real computing time (the simulator waits for
each answer) and reports how much of the wall time that was.

    python bench/sync.py [--sim-s 60] [--policy rule,llm] [--json]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import emit_json, parser, print_table  # noqa: E402

from dronesem.config import load_config  # noqa: E402
from dronesem.sim.sync import SyncTrial  # noqa: E402


def measure(policy: str, sim_s: float, seed: int) -> dict:
    cfg = load_config(None, [f"orchestrator.policy={policy}", f"sim.seed={seed}", "mission.sync_s=10"])
    t0 = time.perf_counter()
    trial = SyncTrial(cfg)
    t_built = time.perf_counter()
    try:
        trial.run(sim_s)
        report = trial.report()
    finally:
        trial.close()
    wall = time.perf_counter() - t_built
    return {"policy": policy, "sim_s": round(trial.sim.t, 2), "wall_s": round(wall, 2),
            "wall_s_per_sim_min": round(60.0 * wall / max(trial.sim.t, 1e-9), 2),
            "setup_s": round(t_built - t0, 2), "decisions_waited": trial.decisions_waited,
            "llm_wait_s": round(trial.wall_waiting_s, 2),
            "commands": sum(report["commands_by_source"].values())}


def main() -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--sim-s", type=float, default=60.0)
    p.add_argument("--policy", default="rule,llm")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    rows = [measure(pol.strip(), args.sim_s, args.seed) for pol in args.policy.split(",")]
    print_table("synchronous simulation: wall time per simulated minute",
                ["policy", "simulated s", "wall s", "wall s / sim min", "set-up s", "LLM answers waited",
                 "of which LLM s", "commands"],
                [[r["policy"], r["sim_s"], r["wall_s"], r["wall_s_per_sim_min"], r["setup_s"],
                  r["decisions_waited"], r["llm_wait_s"], r["commands"]] for r in rows],
                {"sim_s": args.sim_s, "seed": args.seed, "world": "configs/world.yaml", "camera": "320x240 at 5 fps"})
    if args.json:
        emit_json({"rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
