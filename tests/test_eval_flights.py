"""`dronesem eval flights`: outcomes, efficiency, the parallel runner's handling
of trials that die or hang, and arguments refused at start."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dronesem.config import load_config
from dronesem.evaluation import flights
from dronesem.sim.world import load_floor_plan

import eval_targets


@pytest.mark.parametrize("rooms, on_pad, failed, outcome", [
    ([1, 2, 4, 6], True, False, "direct"),
    ([1, 5, 4, 6], True, False, "other_route"),
    ([1, 2, 4, 2, 4, 6], True, False, "other_route"),
    ([1, 2, 1, 2], False, False, "repetitive"),
    ([1, 2, 4, 5, 1, 2], False, False, "repetitive"),
    ([1, 5, 4], False, False, "wandering"),
    ([1], False, False, "failure"),
    ([1, 2, 4], False, True, "failure"),
])
def test_outcome_categories(rooms, on_pad, failed, outcome):
    assert flights.classify(rooms, on_pad, failed) == outcome


def test_shortest_path_goes_through_the_doorways():
    plan = load_floor_plan("configs/world.yaml")
    # Porch (2, 2) -> door 1|2 (4, 2) -> door 2|4 (6, 4) -> door 4|6 (8, 6) -> pad (10, 5.6).
    expect = 2.0 + 2 * 2 ** 0.5 * 2 + (2.0 ** 2 + 0.4 ** 2) ** 0.5
    assert flights.shortest_path_m(plan, (2.0, 2.0)) == pytest.approx(expect, rel=1e-6)


def test_a_landing_beside_the_pad_is_counted_apart_from_the_landings_on_it():
    base = {"policy": "llm", "collisions": 0, "commands_by_source": {}, "llm_latency_ms": {"median": None}}
    results = [dict(base, seed=0, outcome="direct", landed_on_pad=True, landed_off_pad=False),
               dict(base, seed=1, outcome="wandering", landed_on_pad=False, landed_off_pad=True),
               dict(base, seed=2, outcome="failure", landed_on_pad=False, landed_off_pad=False)]
    s = flights.summarise(results, ["llm"])["llm"]
    assert (s["success"], s["landed_off_pad"]) == (1, 1)
    table = flights.markdown({"llm": s})
    assert "| landed on the pad | 1 (33 %" in table and "| landed beside the pad | 1 |" in table


def test_wilson_interval():
    lo, hi = flights.wilson(10, 20)
    assert lo == pytest.approx(0.299, abs=0.002) and hi == pytest.approx(0.701, abs=0.002)
    assert flights.wilson(0, 20)[0] == 0.0 and flights.wilson(20, 20)[1] == 1.0


def test_a_trial_that_dies_or_hangs_is_failed_and_the_others_go_on(tmp_path):
    base = load_config(None, [])
    said = []
    results = flights.run_trials(base, ["rule"], [0, 1, 2, 3], 60.0, 2, tmp_path, trial_timeout_s=8.0,
                                 say=said.append, target=eval_targets.fake_trial)
    by_seed = {r["seed"]: r for r in results}
    assert set(by_seed) == {0, 1, 2, 3}
    assert by_seed[0]["outcome"] == by_seed[3]["outcome"] == "direct"
    assert by_seed[1]["failed"] and "died" in by_seed[1]["reason"] and "exit code 9" in by_seed[1]["reason"]
    assert by_seed[2]["failed"] and "hung" in by_seed[2]["reason"]
    # Run again: what was written stays as it is, nothing is redone.
    before = {p.name: p.read_text() for p in (tmp_path / "trials").glob("*.json")}
    flights.run_trials(base, ["rule"], [0, 1, 2, 3], 60.0, 2, tmp_path, trial_timeout_s=8.0,
                       say=said.append, target=eval_targets.fake_trial)
    assert {p.name: p.read_text() for p in (tmp_path / "trials").glob("*.json")} == before
    assert sum("already measured" in s for s in said) == 4
    s = flights.summarise(results, ["rule"])["rule"]
    assert s["trials"] == 4 and s["success"] == 2 and s["outcomes"]["failure"] == 2
    assert "| landed on the pad | 2 (50 %" in flights.markdown({"rule": s})


def errors(out: subprocess.CompletedProcess) -> list[str]:
    # pybullet prints its build time on import, whatever the command.
    return [ln for ln in out.stderr.strip().splitlines() if not ln.startswith("pybullet build time")]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dronesem.cli", "eval", "flights", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, says", [
    (["--policy", "random"], "unknown policy 'random'"),
    (["--trials", "0"], "--trials must be at least 1"),
    (["--jobs", "0"], "--jobs must be at least 1"),
])
def test_bad_arguments_are_refused_at_start(tmp_path, args, says):
    out = run_cli(*args, "--out", str(tmp_path / "out"))
    assert out.returncode == 2
    assert says in out.stderr and len(errors(out)) == 1
    assert not (tmp_path / "out").exists()


def test_a_world_that_does_not_build_is_refused(tmp_path):
    bad = tmp_path / "world.yaml"
    bad.write_text("rooms: []\n")
    out = run_cli("--world", str(bad), "--out", str(tmp_path / "out"))
    assert out.returncode == 2 and "world" in out.stderr and len(errors(out)) == 1


@pytest.mark.slow
def test_two_rule_trials_end_to_end(tmp_path):
    # Perception from the simulator's ground truth: this is about the evaluation, not the networks.
    out = run_cli("--trials", "2", "--max-s", "40", "--jobs", "2", "--out", str(tmp_path), "--json",
                  "--set", "mission.sync_s=5", "--set", "detector.ground_truth=true", "--set", "depth.ground_truth=true")
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["policies"]["rule"]["trials"] == 2
    assert (tmp_path / "outcomes.png").exists() and (tmp_path / "summary.md").exists()
    trials = [json.loads(f.read_text()) for f in (tmp_path / "trials").glob("rule-seed*.json")]
    assert len(trials) == 2
    for t in trials:  # 40 s: still flying, so neither landed nor a miss distance
        assert t["landed_off_pad"] is False and t["pad_miss_m"] is None and len(t["final_position"]) == 2


def test_a_sigterm_to_the_runner_stops_its_trials_too(tmp_path):
    """`kill` (or a CI timeout) ends `dronesem eval flights` like Ctrl-C: the
    trials still running are stopped with it, not left flying."""
    import os
    import signal
    import threading
    import time

    base = load_config(None, [])
    before = signal.getsignal(signal.SIGTERM)
    pid_file = flights.trial_path(tmp_path, "rule", 0).with_name("rule-seed0.json.pid")

    def kill_runner():
        deadline = time.monotonic() + 30
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=kill_runner, daemon=True).start()
    with pytest.raises(SystemExit):
        flights.run_trials(base, ["rule"], [0], 60.0, 1, tmp_path, trial_timeout_s=60.0,
                           target=eval_targets.pid_then_hang)
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid_file.read_text()), 0)  # stopped and reaped
    assert signal.getsignal(signal.SIGTERM) == before
