"""`dronesem models`: each model role, the path it looks at, and what is in use."""

from __future__ import annotations

import json
import sys

from ..cli import add_config_args
from ..config import load_config
from ..models import statuses


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "models",
        help="list model roles, where their weights are looked for and what is in use",
        description="List each model role (llm, llm_adapter, detector, depth, depth_surface, vlm, vlm_mmproj), the config key "
        "and path it looks at, whether the weights are there, the stand-in used when they are not, "
        "and how to get them.",
    )
    add_config_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=handle)


_IN_USE = {"model": "model", "standin": "STAND-IN", "remote": "remote", "missing": "MISSING"}


def handle(args) -> int:
    config = load_config(args.config, args.overrides)
    rows = statuses(config)
    if args.json:
        print(json.dumps({"mode": config.get("mode"), "roles": [r.as_dict() for r in rows]}))
        return 0
    out = sys.stdout
    out.write(f"mode: {config.get('mode')}\n")
    w_role = max(len(r.role) for r in rows)
    w_use = max(len(v) for v in _IN_USE.values())
    for r in rows:
        where = r.path if r.path else (r.note or "(not set)")
        mark = "-  " if r.in_use == "remote" else ("yes" if r.present else "no ")
        out.write(
            f"{r.role:<{w_role}}  {_IN_USE[r.in_use]:<{w_use}}  present: {mark}  "
            f"{r.config_key} -> {where}\n"
        )
        if r.in_use == "standin":
            out.write(f"{'':<{w_role}}  stand-in: {r.standin}\n")
        if r.note and r.in_use != "remote":  # why this path (auto) or why the stand-in (ground_truth)
            out.write(f"{'':<{w_role}}  note: {r.note}\n")
        if not r.present and r.in_use != "remote":
            out.write(f"{'':<{w_role}}  get it: {r.how_to_get}\n")
    return 0
