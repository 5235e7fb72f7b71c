"""The process table: every process `dronesem up` runs, one line each.

``module`` names a module with ``main(config: dict) -> int``. ``enabled``
decides from the config whether it runs; a ``critical`` process is restarted
forever; ``watchdog_s`` is the heartbeat age after which it counts as hung.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field
from typing import Callable


def always(config: dict) -> bool:
    return True


def sim_mode(config: dict) -> bool:
    return config.get("mode") == "sim"


def gui_wanted(config: dict) -> bool:
    """gui.enabled "on", or "auto" with a display to open the window on."""
    mode = config["gui"]["enabled"]
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return mode == "on" or (mode == "auto" and has_display)


@dataclass(frozen=True)
class ProcessSpec:
    name: str
    module: str
    enabled: Callable[[dict], bool] = field(default=always)
    critical: bool = False
    watchdog_s: float = 5.0
    # Time it may take to stop after SIGINT (None: supervisor.grace_s).
    grace_s: float | None = None
    # False for a process the user ends on purpose (closing the GUI window).
    restart_on_exit_0: bool = True
    # Added to the process's niceness at start: on a laptop's few cores the
    # decision LLM goes first, and perception, which runs as fast as it can,
    # takes what is left (README, "LLM backends": at 19 the LLM's share and
    # latency were measured better than at 5, and perception kept its rate).
    nice: int = 0
    # Runs the local LLM: keeps every CPU, where the others leave it
    # ``supervisor.llm_cores`` of them (runner.cpus_for).
    runs_llm: bool = False


PROCESSES: list[ProcessSpec] = [
    # One line per process; see docs/architecture.md §2.
    # First: it creates the serial link the sensors process opens (sensors retries until then).
    ProcessSpec("sim", "dronesem.sim.node", enabled=sim_mode, critical=True, watchdog_s=10.0,
                grace_s=15.0),  # writes the flight report and its plots on the way out
    ProcessSpec("sensors", "dronesem.link.sensors", critical=True, watchdog_s=3.0),
    ProcessSpec("camera", "dronesem.perception.camera_node", critical=True, watchdog_s=5.0),
    # One model step is one heartbeat gap: Depth Anything takes ~1 s at 518 px on 2 cores.
    ProcessSpec("depth", "dronesem.perception.depth_node", enabled=lambda c: c["depth"]["enabled"],
                watchdog_s=30.0, nice=19),
    ProcessSpec("detector", "dronesem.perception.detector_node", watchdog_s=15.0, nice=19),
    # The LLM runs in a worker thread, so heartbeats keep coming during a slow first decision.
    ProcessSpec("orchestrator", "dronesem.decide.orchestrator", critical=True, watchdog_s=10.0,
                runs_llm=True),
    # One SmolVLM call on a CPU can take many seconds; the step blocks for it.
    ProcessSpec("vlm", "dronesem.vlm.process", enabled=lambda c: c["vlm"]["enabled"], watchdog_s=60.0,
                nice=19),
    ProcessSpec("api", "dronesem.api.node", enabled=lambda c: c["api"]["enabled"]),
    ProcessSpec("gui", "dronesem.gui.app", enabled=gui_wanted, watchdog_s=10.0, restart_on_exit_0=False),
]


def table() -> list[ProcessSpec]:
    """PROCESSES, plus the table named by DRONESEM_EXTRA_PROCESSES ("module:attr"):
    how tests run small processes of their own under the real supervisor."""
    extra = os.environ.get("DRONESEM_EXTRA_PROCESSES")
    if not extra:
        return list(PROCESSES)
    mod_name, attr = extra.rsplit(":", 1)
    return list(PROCESSES) + list(getattr(importlib.import_module(mod_name), attr))


def by_name(name: str, procs: list[ProcessSpec] | None = None) -> ProcessSpec:
    procs = table() if procs is None else procs
    for p in procs:
        if p.name == name:
            return p
    raise KeyError(f"unknown process {name!r}; known: {', '.join(p.name for p in procs) or '(none)'}")
