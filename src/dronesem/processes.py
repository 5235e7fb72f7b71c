"""The process table: every process `dronesem up` runs, one line each.

``module`` names a module with ``main(config: dict) -> int``. ``enabled``
decides from the config whether it runs; a ``critical`` process is restarted
forever; ``watchdog_s`` is the heartbeat age after which it counts as hung.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable


def always(config: dict) -> bool:
    return True


def sim_mode(config: dict) -> bool:
    return config.get("mode") == "sim"


@dataclass(frozen=True)
class ProcessSpec:
    name: str
    module: str
    enabled: Callable[[dict], bool] = field(default=always)
    critical: bool = False
    watchdog_s: float = 5.0


PROCESSES: list[ProcessSpec] = [
    # One line per process; see DESIGN.md §2.
    ProcessSpec("sensors", "dronesem.link.sensors", critical=True, watchdog_s=3.0),
]


def by_name(name: str, table: list[ProcessSpec] | None = None) -> ProcessSpec:
    table = PROCESSES if table is None else table
    for p in table:
        if p.name == name:
            return p
    raise KeyError(f"unknown process {name!r}; known: {', '.join(p.name for p in table) or '(none)'}")
