"""Entry point of one supervised process: ``python -m dronesem.runner NAME CONFIG_FILE``.

The supervisor starts each process this way so that it is its own OS process
with the run's config; ``dronesem run NAME`` calls :func:`run_process` directly.
"""

from __future__ import annotations

import ctypes
import importlib
import logging
import os
import signal
import sys

import yaml

from .logs import setup_logging
from .processes import ProcessSpec, by_name

PR_SET_PDEATHSIG = 1
# A process that exits with this code cannot recover by restarting (a wrong
# setting, a missing model file outside the simulator): the supervisor stops
# restarting it and says why.
EXIT_CONFIG = 2


def die_with_parent() -> None:
    """Linux: get SIGTERM when the supervisor dies, even by SIGKILL: no orphans."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def apply_priority(spec: ProcessSpec) -> None:
    """Lower this process's priority by ``spec.nice`` (any user may; a failure is not fatal)."""
    if spec.nice > 0:
        try:
            os.nice(spec.nice)
        except OSError:
            pass


def cpus_for(spec: ProcessSpec, config: dict, available: set[int]) -> set[int] | None:
    """The CPUs ``spec`` may run on, or None to leave them as they are.

    With ``supervisor.llm_cores`` N > 0 and a local model in the orchestrator,
    every other process leaves it the first N CPUs; the orchestrator keeps them
    all, for its own threads beside the model's. Off by default: on a 2-core
    machine the one CPU left was too little for perception and the simulator
    (the detector missed its watchdog), where niceness 19 for perception fed
    the LLM as well (README, "LLM backends")."""
    keep = config["supervisor"]["llm_cores"]
    local_llm = config["orchestrator"]["policy"] == "llm" and config["llm"]["backend"] == "llama"
    if spec.runs_llm or keep <= 0 or not local_llm or len(available) <= keep:
        return None
    return set(sorted(available)[keep:])


def apply_affinity(spec: ProcessSpec, config: dict) -> None:
    try:
        cpus = cpus_for(spec, config, os.sched_getaffinity(0))
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError):  # no affinity on this OS, or not allowed: run anywhere
        pass


def run_process(spec: ProcessSpec, config: dict) -> int:
    apply_priority(spec)
    apply_affinity(spec, config)
    mod = importlib.import_module(spec.module)
    return int(mod.main(config) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m dronesem.runner NAME CONFIG_FILE", file=sys.stderr)
        return 2
    name, config_file = argv
    with open(config_file) as f:
        config = yaml.safe_load(f)
    setup_logging(name, config["run"]["dir"], config["run"]["log_level"])
    try:
        spec = by_name(name)
        return run_process(spec, config)
    except KeyboardInterrupt:
        return 0
    except Exception as e:  # the supervisor logs the exit code; say why in one line first
        logging.getLogger(f"dronesem.{name}").exception("%s failed: %s", name, e)
        return 1


if __name__ == "__main__":
    sys.exit(main())
