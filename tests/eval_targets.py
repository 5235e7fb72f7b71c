"""Stand-in trial processes for the `dronesem eval flights` runner's tests
(module-level, so a spawned process can import them)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from dronesem.evaluation.flights import write_json


def fake_trial(config: dict, max_s: float, path: str) -> None:
    seed = int(config["sim"]["seed"])
    if seed == 1:
        os._exit(9)  # dies without a result
    if seed == 2:
        time.sleep(600)  # hangs
    write_json(Path(path), {"outcome": "direct", "landed_on_pad": True, "failed": False, "reason": "",
                            "policy": config["orchestrator"]["policy"], "seed": seed, "rooms": [1, 2, 4, 6],
                            "path_length_m": 12.0, "spl": 0.9, "collisions": 0, "shield_breaches": 1,
                            "shield_breaches_by_side": {"front": 1}, "breaches_per_min": 0.5, "near_misses": 0,
                            "mean_clearance_mm": 1500.0, "clearance_hist": [0] * 20, "time_to_land_s": 80.0,
                            "commands_by_source": {"rule": 10}, "llm_latency_ms": {"median": None},
                            "duration_s": 80.0, "wall_s": 0.1})


def pid_then_hang(config: dict, max_s: float, path: str) -> None:
    Path(path + ".pid").write_text(str(os.getpid()))
    time.sleep(600)
