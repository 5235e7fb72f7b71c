"""`dronesem eval RUN_DIR`: print a saved flight report."""

from __future__ import annotations

import json
import sys


def register(sub) -> None:
    p = sub.add_parser("eval", help="print the flight report of a run",
                       description="Print the flight report a simulated flight saved in its run folder "
                                   "(flight_report.json).")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (runs/latest) or a flight_report.json")
    p.add_argument("--json", action="store_true", help="print the whole report as JSON")
    p.set_defaults(func=cmd_eval)


def cmd_eval(args) -> int:
    from ..sim import report as rep

    try:
        r = rep.load(args.run_dir)
    except FileNotFoundError as e:
        print(f"dronesem eval: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"dronesem eval: {args.run_dir}: not a valid report ({e})", file=sys.stderr)
        return 2
    print(json.dumps(r, indent=2) if args.json else rep.format_report(r))
    return 0
