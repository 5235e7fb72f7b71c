"""The synchronous simulation: a short trial in lockstep, the same seed giving the
same flight whatever the host's load, and processes killed in flight."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dronesem import clock

# Whole flights: seconds to minutes of wall time on a loaded 2-core machine.
pytestmark = pytest.mark.timeout(900)
from dronesem.config import load_config
from dronesem.sim.sync import SyncTrial


# Perception from the simulator's ground truth: these flights test the loop, not
# the trained networks (whose weights may change), and stay fast.
GROUND_TRUTH = ["detector.ground_truth=true", "depth.ground_truth=true"]


def trial_config(*extra: str) -> dict:
    return load_config(None, ["orchestrator.policy=rule", "mission.sync_s=5", *GROUND_TRUTH, *extra])


def fly(config: dict, seconds: float) -> tuple[dict, SyncTrial]:
    trial = SyncTrial(config)
    try:
        trial.run(seconds)
        return trial.report(), trial
    finally:
        trial.close()


def test_short_synchronous_trial_flies_the_mission():
    report, trial = fly(trial_config("sim.seed=0"), 60.0)
    assert isinstance(clock.get(), clock.RealClock)  # the trial gave the process its clock back
    assert report["duration_s"] == pytest.approx(60.0, abs=0.05)  # simulated, not wall, seconds
    phases = [p for _, p in report["mission_history"]]
    assert phases[:5] == ["connecting", "arming", "takeoff", "sync", "explore"]
    sync_t = dict((p, t) for t, p in report["mission_history"])
    assert sync_t["explore"] - sync_t["sync"] == pytest.approx(5.0, abs=0.1)  # the hold in simulated time
    assert report["commands_by_source"].get("rule", 0) >= 0.8 * 2.0 * (60 - sync_t["explore"])  # 2 Hz
    assert report["path_length_m"] > 3.0
    # The flight controller got the mission's commands once, then set-points only.
    kinds = [k for _, _, k in trial.sim.fc.received]
    assert kinds.count("COMMAND_LONG") == 3  # GUIDED, arm, take-off
    assert kinds.count("SET_POSITION_TARGET_LOCAL_NED") > 100


def _busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_same_seed_same_flight_on_a_loaded_machine():
    cfg = trial_config("sim.seed=7", "sim.start_jitter_m=0.4", "sim.start_jitter_deg=20")
    idle, _ = fly(cfg, 40.0)
    hogs = _busy(3)
    try:
        loaded, _ = fly(cfg, 40.0)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert loaded["rooms_visited"] == idle["rooms_visited"]
    assert loaded["start"] == idle["start"]
    assert loaded["path_length_m"] == pytest.approx(idle["path_length_m"], rel=0.01)
    assert loaded["commands_by_source"] == idle["commands_by_source"]
    assert loaded["shield_breaches"] == idle["shield_breaches"]


def test_seeds_move_the_start_within_room_1():
    starts = set()
    for seed in (1, 2):
        cfg = trial_config(f"sim.seed={seed}", "sim.start_jitter_m=0.4", "sim.start_jitter_deg=20")
        t = SyncTrial(cfg)
        try:
            starts.add(tuple(t.sim.start))
            assert t.sim.plan.room_at(*t.sim.start[:2]) == 1
        finally:
            t.close()
    assert len(starts) == 2


def set_point_gaps(trial: SyncTrial, kills: list[dict]) -> list[float]:
    """Per kill: the longest time the flight controller went without a set-point
    from the kill until 2 s after the restart."""
    times = [t for t, _, k in trial.sim.fc.received if k == "SET_POSITION_TARGET_LOCAL_NED"]
    gaps = []
    for k in kills:
        lo, hi = k["killed_t"], k["restarted_t"] + 2.0
        inside = [t for t in times if lo - 1.0 <= t <= hi]
        gaps.append(max((b - a for a, b in zip(inside, inside[1:])), default=hi - lo))
    return gaps


def test_processes_killed_in_flight_and_the_mission_goes_on():
    """SIGKILL and restart of each process in turn, then several in quick
    succession: no second arming or take-off in the air, exploring resumes,
    no collision, and the set-points stop only briefly."""
    cfg = trial_config("sim.seed=1")
    trial = SyncTrial(cfg)
    try:
        trial.run(20.0)
        assert trial.mission.phase == "explore"
        for name in ("orchestrator", "camera", "depth", "detector", "vlm"):
            trial.kill(name)
            trial.run(trial.sim.t + 3.0)
            assert trial.mission.phase == "explore", name
        for name in ("orchestrator", "detector", "orchestrator", "depth"):
            trial.kill(name)
            trial.run(trial.sim.t + 0.1)
        trial.run(trial.sim.t + 5.0)
        report = trial.report()
        assert trial.mission.phase == "explore" and trial.mission.resumed
        kinds = [k for _, _, k in trial.sim.fc.received]
        assert kinds.count("COMMAND_LONG") == 3  # never armed or took off again
        assert report["collisions"] == 0
        assert all(r["restarted_t"] is not None for r in trial.restarts)
        gaps = set_point_gaps(trial, trial.restarts[:5])
        print("longest time without a set-point per kill (s):",
              dict(zip([r["process"] for r in trial.restarts[:5]], [round(g, 2) for g in gaps])))
        assert gaps[0] < 1.0  # the orchestrator: 0.25 s restart plus its first decision
        assert max(gaps[1:]) < 0.6  # perception: the orchestrator never stopped
    finally:
        trial.close()


def test_flight_finds_the_pad_and_lands_on_it():
    """Seed 3, without the depth corridor and the near memory (with them the drone takes another route), sees
    the pad from the hall: the approach waits while the depth map's line to it is
    blocked, then flies onto it (not down where it saw it) and lands inside the "H"."""
    report, trial = fly(trial_config("sim.seed=3", "shield.corridor_width_mm=0", "shield.memory_s=0"), 120.0)
    assert report["mission"]["phase"] == "landed"
    assert report["mission"]["land_reason"] == "over the landing pad"
    assert report["rooms_visited"][-1] == 6
    assert report["landed_on_pad"], report["final_position"]
    assert report["commands_by_source"].get("land", 0) > 5  # the approach's set-points


def test_frontier_policy_maps_the_porch_and_leaves_it():
    """``orchestrator.policy: frontier`` through the whole loop: the map fills from the
    depth scan and the beams as the drone explores, and the nearest frontier leads it
    out of the porch within a minute, touching nothing."""
    report, trial = fly(trial_config("orchestrator.policy=frontier", "sim.seed=0"), 60.0)
    fr = trial.orch.frontier
    assert report["commands_by_source"].get("frontier", 0) > 40
    assert report["collisions"] == 0
    assert len(set(report["rooms_visited"])) >= 2, report["rooms_visited"]
    assert fr.map.explored_m2() > 16.0  # more than the porch alone
    info = trial.orch.info["frontier"]  # what GET /api/status shows of it
    assert info["explored_m2"] == pytest.approx(fr.map.explored_m2(), abs=0.1)
