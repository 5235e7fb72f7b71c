"""`dronesem status`: the process table and topic rates of the running system."""

from __future__ import annotations

import json
import time

import msgspec

from ..bus import Subscriber, connect_address
from ..cli import add_config_args
from ..config import load_config
from ..topics import topic


def read_status(config: dict, wait_s: float = 2.5) -> dict | None:
    """The supervisor's table and each process's latest heartbeat, or None if nothing runs."""
    sub = Subscriber("health", config)
    table = None
    beats: dict[str, dict] = {}
    t_end = time.monotonic() + wait_s
    try:
        while time.monotonic() < t_end:
            h = sub.recv(timeout_ms=max(1, int((t_end - time.monotonic()) * 1000)))
            if h is None:
                break
            if h.process == "supervisor" and h.processes is not None:
                table = [msgspec.to_builtins(p) for p in h.processes]
                # One more second collects a heartbeat of every process.
                t_end = min(t_end, time.monotonic() + 1.1)
            else:
                beats[h.process] = msgspec.to_builtins(h)
    finally:
        sub.close()
    if table is None and not beats:
        return None
    return {"processes": table or [], "heartbeats": beats}


def register(sub) -> None:
    p = sub.add_parser("status", help="show the running system's processes and topic rates")
    add_config_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_status)


def cmd_status(args) -> int:
    config = load_config(args.config, args.overrides)
    st = read_status(config)
    if st is None:
        where = connect_address(topic("health"), config, out=True)
        msg = f"no running dronesem found (no heartbeat on {where}); start one with `dronesem up`"
        print(json.dumps({"error": msg}) if args.json else msg)
        return 1
    if args.json:
        print(json.dumps(st))
        return 0
    print(f"{'process':<14}{'pid':>8}  {'alive':<6}{'restarts':>9}{'last exit':>10}{'uptime s':>10}  topics (Hz)")
    rows = st["processes"] or [{"name": n, "pid": b["pid"], "alive": True} for n, b in st["heartbeats"].items()]
    for p in rows:
        beat = st["heartbeats"].get(p["name"], {})
        rates = ", ".join(f"{t} {r:.1f}" for t, r in beat.get("rate_hz", {}).items())
        if not p.get("enabled", True):
            rates = "disabled"
        errs = beat.get("errors") or {}
        if errs:
            rates += "  errors: " + ", ".join(f"{k}={v}" for k, v in errs.items())
        last_exit = "" if p.get("last_exit") is None else str(p["last_exit"])
        print(f"{p['name']:<14}{p.get('pid') or '-':>8}  {'yes' if p.get('alive') else 'no':<6}"
              f"{p.get('restarts', 0):>9}{last_exit:>10}{p.get('uptime_s', 0):>10.0f}  {rates}")
    return 0
