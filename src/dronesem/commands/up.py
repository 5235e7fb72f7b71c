"""`dronesem up`: start every enabled process and supervise it."""

from __future__ import annotations

import logging
import secrets
import time
from pathlib import Path

from .. import endpoints
from ..bus import port_of
from ..cli import add_config_args
from ..config import load_config, resolve_path
from ..logs import setup_logging
from ..supervisor import Supervisor
from ..topics import TOPICS

log = logging.getLogger("dronesem.up")


def new_run_dir(config: dict, label: str = "") -> Path:
    base = resolve_path(config["run"]["dir"])
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = base / (stamp + (f"-{label}" if label else ""))
    n = 1
    while run_dir.exists():
        n += 1
        run_dir = base / f"{stamp}-{n}"
    run_dir.mkdir(parents=True)
    latest = base / "latest"
    try:
        if latest.is_symlink() or latest.exists():
            latest.unlink()
        latest.symlink_to(run_dir.name)
    except OSError:
        pass
    return run_dir


def register(sub) -> None:
    p = sub.add_parser("up", help="start the whole system (the simulator by default)",
                       description="Start every enabled process, supervise and restart them; "
                                   "Ctrl-C stops them all.")
    add_config_args(p)
    p.add_argument("--headless", action="store_true", help="do not open the GUI")
    p.add_argument("--only", metavar="NAME,...", help="start only these processes")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.set_defaults(func=cmd_up)


def cmd_up(args) -> int:
    overrides = list(args.overrides)
    if args.headless:
        overrides.append("gui.enabled='off'")
    config = load_config(args.config, overrides)
    run_dir = new_run_dir(config)
    config["run"]["dir"] = str(run_dir)
    setup_logging("supervisor", run_dir, config["run"]["log_level"])
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    try:
        sup = Supervisor(config, run_dir, only=only)
    except ValueError as e:
        print(f"dronesem up: {e}")
        return 2
    if not sup.procs:
        print("dronesem up: no process is enabled by this config (see `dronesem up --help`)")
        return 2
    if ("api" in sup.procs or "gui" in sup.procs) and not config["api"]["token"]:
        # One token for the run, shared by the API and the GUI through the run's config.
        config["api"]["token"] = secrets.token_urlsafe(16)
        print(f"API token for this run (mutating routes): {config['api']['token']}", flush=True)
    log.info("run folder %s (mode %s)", run_dir, config["mode"])
    log.info("processes: %s%s", ", ".join(sup.procs),
             f"; disabled: {', '.join(sup.disabled)}" if sup.disabled else "")
    log.info("bus: %s", ", ".join(f"{t.name}:{port_of(t, config)}" for t in TOPICS.values()))
    if config["api"]["enabled"] and "api" in sup.procs:
        log.info("status API on http://%s:%d/api/status", config["api"]["host"], endpoints.api_port(config))
    try:
        sup.start()
    except OSError as e:
        print(f"dronesem up: {e}")
        return 1
    sup.run(duration_s=args.duration)
    report = run_dir / "flight_report.json"
    if report.exists():
        # The simulator printed the report itself on its way out.
        print(f"flight report: {report} (plots beside it)")
    print(f"logs: {run_dir / 'dronesem.log'}")
    return 0


__all__ = ["register", "new_run_dir"]
