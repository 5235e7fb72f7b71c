"""A small real process for supervisor tests: publishes `commands`-free
heartbeats and can be told to crash or hang through files in its run folder."""

from __future__ import annotations

import os
import time
from pathlib import Path

from dronesem.node import Node
from dronesem.processes import ProcessSpec


class Ticker(Node):
    rate_hz = 20.0

    def __init__(self, config: dict, name: str):
        self.name = name
        super().__init__(config)
        self.run_dir = Path(config["run"]["dir"])
        (self.run_dir / f"{name}.pid.{os.getpid()}").write_text("")

    def step(self) -> None:
        for code in (0, 2, 3):
            flag = self.run_dir / f"{self.name}.exit{code}"
            if flag.exists():
                flag.unlink()
                os._exit(code)
        while (self.run_dir / f"{self.name}.hang").exists():
            time.sleep(0.05)  # hung: the loop, and so the heartbeat, stops


def main_a(config: dict) -> int:
    return Ticker(config, "fake_a").run()


def main_b(config: dict) -> int:
    return Ticker(config, "fake_b").run()


def main_c(config: dict) -> int:
    return Ticker(config, "fake_c").run()



TABLE = [
    ProcessSpec("fake_a", "fakeproc_a", critical=True, watchdog_s=1.5),
    ProcessSpec("fake_b", "fakeproc_b", critical=False, watchdog_s=1.5),
    ProcessSpec("fake_c", "fakeproc_c", watchdog_s=1.5, restart_on_exit_0=False),  # like the GUI
]
