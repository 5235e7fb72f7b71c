"""`dronesem run NAME`: one process in the foreground, for debugging."""

from __future__ import annotations

import sys

from ..cli import add_config_args
from ..config import load_config
from ..logs import setup_logging
from ..processes import by_name, table
from ..runner import run_process


def register(sub) -> None:
    names = ", ".join(p.name for p in table()) or "(none yet)"
    p = sub.add_parser("run", help="run one process in the foreground",
                       description=f"Run one process of the table in the foreground. Processes: {names}")
    p.add_argument("name", help="process name")
    add_config_args(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    config = load_config(args.config, args.overrides)
    try:
        spec = by_name(args.name)
    except KeyError as e:
        print(f"dronesem run: {e.args[0]}", file=sys.stderr)
        return 2
    setup_logging(spec.name, None, config["run"]["log_level"])
    return run_process(spec, config)
