"""Writes tests/data/sync_reference_commands.json: every command the orchestrator
published in a 50 s synchronous trial (rule policy, seed 5). The process-replay
test (tests/test_sync_replay.py) flies the same trial and diffs its commands
against this log, as openpilot's process_replay does; regenerate it when a
change of behaviour is intended:

    python tests/data/make_sync_reference.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).parent
SECONDS = 50.0
# Perception from the simulator's ground truth, so that retrained networks do not change the log.
OVERRIDES = ["orchestrator.policy=rule", "mission.sync_s=5", "sim.seed=5",
             "sim.start_jitter_m=0.4", "sim.start_jitter_deg=20",
             "detector.ground_truth=true", "depth.ground_truth=true"]


def fly() -> list[dict]:
    from dronesem.config import load_config
    from dronesem.sim.sync import SyncTrial

    trial = SyncTrial(load_config(None, OVERRIDES))
    try:
        trial.run(SECONDS)
    finally:
        trial.close()
    return [{"t": c["t"], "source": c["source"], "reason": c["reason"],
             "v": [round(c[k], 4) for k in ("vx", "vy", "vz", "yaw")]} for c in trial.command_log]


if __name__ == "__main__":
    log = fly()
    (HERE / "sync_reference_commands.json").write_text(
        json.dumps({"overrides": OVERRIDES, "seconds": SECONDS, "commands": log}, indent=0))
    print(f"{len(log)} commands", file=sys.stderr)
