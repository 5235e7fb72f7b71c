"""Every benchmark under bench/ runs on tiny inputs and ends with its JSON line.

The benches are scripts nothing else imports, so a change to what they drive
(the near memory's cell layout broke bench/shield.py once) went unnoticed
until someone ran them. These runs check that each one still works end to
end, not its figures: the times themselves are never asserted.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"

# name -> the smallest arguments that still run every part of it
QUICK = {
    "shield.py": [],
    "serial_parse.py": ["--frames", "200", "--repeat", "1"],
    "vehicle.py": ["-n", "5"],
    "bus.py": ["--rounds", "1", "--messages", "20", "--throughput-rounds", "1", "--throughput-s", "0.05"],
    "gui_api.py": ["-n", "2", "--seconds", "0.5"],
    "decision.py": ["--n", "5", "--skip-llm"],
    "frontier.py": ["--poses", "10"],
}
# over a few seconds each: the simulator, the networks, the LLM
SLOW = {
    "sim.py": ["--seconds", "1"],
    "sync.py": ["--sim-s", "5", "--policy", "rule"],
    "perception.py": ["--quick"],
    "decision.py --llm": ["--n", "5", "--decisions", "1", "--skip-reflex"],
    "live.py": ["--duration", "40"],
}


def run_bench(name: str, args: list[str], tmp_path: Path, port_offset: int, timeout: float) -> dict:
    script = name.split()[0]
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), QT_QPA_PLATFORM="offscreen")
    if script == "gui_api.py":
        args = [*args, "--port-offset", str(port_offset)]
    proc = subprocess.run([sys.executable, str(BENCH / script), *args, "--json"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    lines = proc.stdout.strip().splitlines()
    assert any(line.startswith("# ") for line in lines), f"{name} printed no table:\n{proc.stdout[-2000:]}"
    assert any(line.startswith("machine: ") for line in lines), f"{name} did not say the machine"
    figures = json.loads(lines[-1])
    assert figures["machine"]["cores"] >= 1
    assert len(figures) > 1, f"{name} printed no figures besides the machine"
    return figures


def test_every_bench_is_listed():
    listed = {name.split()[0] for name in (*QUICK, *SLOW)}
    on_disk = {p.name for p in BENCH.glob("*.py")} - {"common.py"}
    assert on_disk == listed, "add the new bench to QUICK or SLOW here with tiny arguments"


@pytest.mark.parametrize("name", sorted(QUICK))
def test_bench_runs(name, tmp_path, bus_config):
    run_bench(name, QUICK[name], tmp_path, bus_config["bus"]["port_offset"], timeout=100)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_slow_bench_runs(name, tmp_path, bus_config):
    run_bench(name, SLOW[name], tmp_path, bus_config["bus"]["port_offset"], timeout=600)
