"""The node base: rate keeping with lag, heartbeats with rates and errors,
injected sockets, clean exit on SIGTERM."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from dronesem.bus import Broker, Subscriber
from dronesem.messages import Command
from dronesem.node import Node, Ratekeeper


def test_ratekeeper_keeps_the_rate_and_reports_lag():
    rk = Ratekeeper(50.0)
    t0 = time.monotonic()
    for _ in range(25):
        rk.keep_time()
    # Never faster than 50 Hz; slower only by the sleeps' overshoot (a loaded host: generous).
    assert 0.45 < time.monotonic() - t0 < 2.0
    assert not rk.lagging
    time.sleep(0.1)  # a step that overran its 20 ms period
    assert rk.keep_time() is True
    assert rk.lag_s > 0.05


class Talker(Node):
    name = "talker"
    rate_hz = 50.0

    def setup(self):
        self.pub = self.publisher("commands")
        self.sm = self.submaster(["sensors"])

    def step(self):
        self.sm.update(0)
        self.pub.send(Command(vx=0, vy=0, vz=0, yaw=0, source="hover"))
        if self.steps % 10 == 0:
            self.count_error("test_error")


def test_heartbeat_carries_rates_and_errors(bus_config):
    broker = Broker(bus_config)
    health = Subscriber("health", bus_config)
    time.sleep(0.2)
    node = Talker(bus_config)
    node.info["model"] = {"role": "x", "standin": True}
    node.run(duration_s=2.3)
    beats = [h for h in health.drain() if h.process == "talker"]
    assert len(beats) >= 2
    last = beats[-1]
    assert last.pid == os.getpid()
    assert 35 < last.rate_hz["commands"] <= 55
    assert last.errors["test_error"] >= 3
    assert last.info["model"]["standin"] is True
    health.close()
    broker.close()


def test_sigterm_stops_a_node_cleanly(tmp_path, bus_config):
    script = tmp_path / "n.py"
    script.write_text(
        "import sys\n"
        "from dronesem.config import load_config\n"
        "from dronesem.node import Node\n"
        "class N(Node):\n"
        "    name='n'\n"
        "    rate_hz=20\n"
        "    def step(self): pass\n"
        "    def teardown(self): print('teardown ran', flush=True)\n"
        f"sys.exit(N(load_config(overrides=['bus.port_offset={bus_config['bus']['port_offset']}'])).run())\n"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1] / "src"))
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, env=env)
    time.sleep(1.5)
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=10)
    assert p.returncode == 0, out
    assert "received SIGTERM" in out or "teardown ran" in out
    assert "teardown ran" in out
