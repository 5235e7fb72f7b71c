"""The supervisor with small real processes (tests/fakeproc.py): restarts after
SIGKILL and after a hang, publishes the table, obeys restart requests, and
leaves no process behind on Ctrl-C."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import fakeproc
from dronesem.bus import Publisher, Subscriber
from dronesem.messages import Control
from dronesem.supervisor import Supervisor

TESTS = Path(__file__).parent
SRC = TESTS.parent / "src"


def child_env():
    path = os.pathsep.join([str(TESTS), str(SRC), os.environ.get("PYTHONPATH", "")])
    return {"PYTHONPATH": path, "DRONESEM_EXTRA_PROCESSES": "fakeproc:TABLE"}


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped) is not a running process.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except OSError:
        return False


def wait_for(pred, timeout: float, step: float = 0.02):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


@pytest.fixture
def supervised(bus_config):
    cfg = bus_config
    cfg["supervisor"].update(backoff_initial_s=0.1, backoff_max_s=1.0, grace_s=1.0, startup_s=20.0)
    run_dir = Path(cfg["run"]["dir"])
    sup = Supervisor(cfg, run_dir, table=fakeproc.TABLE, env=child_env())
    sup.start()
    th = threading.Thread(target=sup.run, daemon=True)
    th.start()
    # Both up and heartbeating.
    assert wait_for(lambda: all(m.last_heartbeat for m in sup.procs.values()), 20), "no heartbeats"
    yield sup, run_dir
    sup.stop()
    th.join(timeout=10)
    for m in sup.procs.values():
        assert m.proc is None or m.proc.poll() is not None


def test_restarts_a_process_killed_with_sigkill_within_2_s(supervised):
    sup, _ = supervised
    m = sup.procs["fake_a"]
    old = m.pid
    os.kill(old, signal.SIGKILL)
    t0 = time.monotonic()
    assert wait_for(lambda: m.alive and m.pid != old, 2.0), "not restarted within 2 s"
    assert time.monotonic() - t0 < 2.0
    assert m.last_exit == -signal.SIGKILL
    assert m.restarts == 1


def test_restarts_a_hung_process_within_watchdog_plus_2_s(supervised):
    sup, run_dir = supervised
    m = sup.procs["fake_b"]
    old = m.pid
    (run_dir / "fake_b.hang").write_text("")
    t0 = time.monotonic()
    assert wait_for(lambda: not pid_alive(old), m.spec.watchdog_s + 2.0), "hung process not killed"
    (run_dir / "fake_b.hang").unlink()
    assert wait_for(lambda: m.alive and m.pid != old, 2.0)
    assert time.monotonic() - t0 < m.spec.watchdog_s + 2.0
    assert "watchdog" in m.reason


def test_a_crash_is_restarted_and_its_exit_code_kept(supervised):
    sup, run_dir = supervised
    m = sup.procs["fake_a"]
    old = m.pid
    (run_dir / "fake_a.exit3").write_text("")
    assert wait_for(lambda: m.alive and m.pid != old, 3.0)
    assert m.last_exit == 3
    assert "exited with code 3" in m.reason


def test_a_configuration_error_is_not_restarted(supervised):
    sup, run_dir = supervised
    m = sup.procs["fake_b"]  # not critical: the rest keeps running
    (run_dir / "fake_b.exit2").write_text("")
    assert wait_for(lambda: m.gave_up, 3.0)
    time.sleep(1.0)
    assert m.proc is None and m.last_exit == 2 and "configuration error" in m.reason
    assert sup.procs["fake_a"].alive and not sup._stop.is_set()


def test_a_window_closed_by_the_user_is_not_reopened(supervised):
    sup, run_dir = supervised
    m = sup.procs["fake_c"]
    (run_dir / "fake_c.exit0").write_text("")
    assert wait_for(lambda: m.gave_up, 3.0)
    assert m.proc is None and m.last_exit == 0 and m.restarts == 0


def test_publishes_the_table_on_health_and_obeys_restart_requests(supervised, bus_config):
    sup, _ = supervised
    sub = Subscriber("health", bus_config)
    table = wait_for(lambda: next((h.processes for h in sub.drain() if h.process == "supervisor"), None), 8.0)
    assert table is not None
    by = {p.name: p for p in table}
    assert by["fake_a"].alive and by["fake_a"].pid == sup.procs["fake_a"].pid and by["fake_a"].critical
    assert by["fake_b"].uptime_s > 0
    old = sup.procs["fake_b"].pid
    acted = []
    real = sup.request_restart
    sup.request_restart = lambda name, why="": (acted.append(name), real(name, why))[1]
    ctl = Publisher("control", bus_config)
    m = sup.procs["fake_b"]
    # Resend until the supervisor has one (the publisher's connection takes a moment).
    ok = wait_for(lambda: acted or ctl.send(Control(action="restart", target="fake_b", origin="test")),
                  10.0, step=0.3)
    assert ok
    assert wait_for(lambda: m.alive and m.pid != old, 10.0)
    time.sleep(0.5)
    assert "requested by test" in m.reason
    assert m.restarts == len(acted)
    ctl.close()
    sub.close()


def test_ctrl_c_on_dronesem_up_leaves_no_process_behind(bus_config, tmp_path):
    run_base = tmp_path / "runs"
    offset = bus_config["bus"]["port_offset"]
    env = dict(os.environ, **child_env())
    cmd = [sys.executable, "-m", "dronesem.cli", "up", "--only", "fake_a,fake_b", "--headless",
           "--set", f"bus.port_offset={offset}", "--set", f"run.dir={run_base}"]
    up = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pid_files = lambda: sorted(p for p in run_base.glob("2*/fake_*.pid.*"))  # noqa: E731
    if not wait_for(lambda: len(pid_files()) == 2, 30):
        up.kill()
        pytest.fail("processes did not start:\n" + up.communicate()[0])
    pids = [int(p.name.rsplit(".", 1)[1]) for p in pid_files()]
    assert all(pid_alive(p) for p in pids)
    time.sleep(0.5)
    up.send_signal(signal.SIGINT)
    out, _ = up.communicate(timeout=20)
    assert up.returncode == 0, out
    assert wait_for(lambda: not any(pid_alive(p) for p in pids), 5), f"orphans left: {pids}\n{out}"
    assert "started fake_a" in out and "all processes stopped" in out
    run_dir = pid_files()[0].parent
    assert (run_dir / "config.yaml").exists() and (run_dir / "dronesem.log").exists()


def test_children_die_with_a_killed_supervisor(bus_config, tmp_path):
    run_base = tmp_path / "runs"
    offset = bus_config["bus"]["port_offset"]
    env = dict(os.environ, **child_env())
    cmd = [sys.executable, "-m", "dronesem.cli", "up", "--only", "fake_a", "--headless",
           "--set", f"bus.port_offset={offset}", "--set", f"run.dir={run_base}"]
    up = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert wait_for(lambda: list(run_base.glob("2*/fake_a.pid.*")), 30)
    pid = int(next(run_base.glob("2*/fake_a.pid.*")).name.rsplit(".", 1)[1])
    up.kill()
    up.wait()
    assert wait_for(lambda: not pid_alive(pid), 5), "child survived its supervisor"


def test_only_rejects_unknown_names(bus_config):
    with pytest.raises(ValueError, match="unknown process nope"):
        Supervisor(bus_config, Path(bus_config["run"]["dir"]), table=fakeproc.TABLE, only=["nope"])


def test_perception_runs_below_the_decision_llm_in_priority():
    """The process table's ``nice``: on a 2-core laptop the orchestrator's LLM
    goes first; detector, depth and VLM processes lower their own priority."""
    import subprocess
    import sys

    from dronesem.processes import by_name

    assert by_name("orchestrator").nice == 0 and by_name("sim").nice == 0
    assert {by_name(n).nice for n in ("detector", "depth", "vlm")} == {19}
    probe = ("import os; from dronesem.processes import by_name; from dronesem.runner import apply_priority; "
             "before = os.nice(0); apply_priority(by_name('detector')); print(os.nice(0) - before)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    import os

    assert int(out.stdout.strip()) == min(19, 19 - os.nice(0))  # niceness stops at 19


def test_other_processes_leave_the_llm_its_cores():
    """``supervisor.llm_cores``: where the orchestrator runs a local model, every
    other process leaves it the first CPUs; the orchestrator keeps them all. Off
    for the rule policy, a remote model, 0, or a machine with no CPU to spare."""
    from dronesem.config import load_config
    from dronesem.processes import by_name
    from dronesem.runner import cpus_for

    config = load_config(None, ["supervisor.llm_cores=1"])
    two, four = {0, 1}, {0, 1, 2, 3}
    assert load_config(None, [])["supervisor"]["llm_cores"] == 0  # off by default (README, "LLM backends")
    assert cpus_for(by_name("depth"), config, two) == {1}
    assert cpus_for(by_name("sim"), config, four) == {1, 2, 3}
    assert cpus_for(by_name("orchestrator"), config, two) is None
    assert cpus_for(by_name("detector"), config, {3}) is None  # nothing to spare
    for override in ("supervisor.llm_cores=0", "orchestrator.policy=rule", 'llm.backend="http"'):
        off = load_config(None, ["supervisor.llm_cores=1", override])
        assert cpus_for(by_name("depth"), off, two) is None, override
    assert cpus_for(by_name("depth"), load_config(None, ["supervisor.llm_cores=2"]), four) == {2, 3}


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two CPUs to choose between")
def test_a_started_process_runs_on_the_cpus_it_was_given():
    probe = ("import os; from dronesem.config import load_config; from dronesem.processes import by_name; "
             "from dronesem.runner import apply_affinity; "
             "apply_affinity(by_name('detector'), load_config(None, ['supervisor.llm_cores=1'])); print(sorted(os.sched_getaffinity(0)))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(sorted(os.sched_getaffinity(0))[1:])
