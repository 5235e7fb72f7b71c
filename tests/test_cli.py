import json
import subprocess
import sys

import pytest

from dronesem.cli import build_parser


def run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "dronesem.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("cmd", ["up", "run", "status", "record", "replay"])
def test_every_foundation_command_has_help(cmd):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([cmd, "--help"])
    assert e.value.code == 0


def test_status_says_when_nothing_runs(bus_config):
    off = bus_config["bus"]["port_offset"]
    r = run("status", "--set", f"bus.port_offset={off}")
    assert r.returncode == 1 and "no running dronesem found" in r.stdout
    r = run("status", "--json", "--set", f"bus.port_offset={off}")
    assert "error" in json.loads(r.stdout)


def test_a_wrong_config_key_fails_at_start_with_its_name():
    r = run("up", "--set", "camera.fsp=10")
    assert r.returncode == 2
    assert "unknown config key 'camera.fsp'" in r.stderr


def test_run_names_the_known_processes_for_an_unknown_one():
    r = run("run", "nope")
    assert r.returncode == 2 and "unknown process 'nope'" in r.stderr
