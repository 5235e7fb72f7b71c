"""`dronesem eval`: the paper's experiments (docs/architecture.md §12).

- ``eval flights``: seeded trials of the mission in the synchronous simulator;
- ``eval llm``: the LLM table on the held-out scenario set;
- ``eval perception``: detector, depth and 3D-size accuracy, latency per stage;
- ``eval report RUN_DIR`` (or ``eval RUN_DIR``): print a saved flight report.
"""

from __future__ import annotations

import importlib
import json
import sys

# Each evaluation lives in its own module with ``register(subparsers)``.
EVALUATIONS = ("flights", "llm_eval", "perception")


def register(sub) -> None:
    p = sub.add_parser("eval", help="run the paper's experiments, or print a flight report",
                       description="The paper's experiments in the simulator: flights, llm, perception; "
                                   "`report RUN_DIR` prints a saved flight report.")
    evals = p.add_subparsers(dest="evaluation", metavar="EVALUATION")
    evals.required = True
    for name in EVALUATIONS:
        try:
            mod = importlib.import_module(f"..evaluation.{name}", __package__)
        except ImportError as e:  # an evaluation whose extra packages are missing stays listed, with why
            q = evals.add_parser(name.removesuffix("_eval"), help=f"unavailable: {e}")
            q.set_defaults(func=lambda _a, e=e, n=name: _unavailable(n, e))
            continue
        mod.register(evals)
    r = evals.add_parser("report", help="print the flight report of a run",
                         description="Print the flight report a simulated flight saved in its run folder "
                                     "(flight_report.json).")
    r.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (runs/latest) or a flight_report.json")
    r.add_argument("--json", action="store_true", help="print the whole report as JSON")
    r.set_defaults(func=cmd_report)


def normalize_argv(argv: list[str]) -> list[str]:
    """``dronesem eval RUN_DIR`` stays what it was: ``eval report RUN_DIR``."""
    if len(argv) >= 2 and argv[0] == "eval" and not argv[1].startswith("-") and argv[1] not in (
            "flights", "llm", "perception", "report"):
        return ["eval", "report", *argv[1:]]
    return argv


def _unavailable(name: str, e: Exception) -> int:
    print(f"dronesem eval {name}: not available here ({e}); reinstall with `make install`", file=sys.stderr)
    return 2


def cmd_report(args) -> int:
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
