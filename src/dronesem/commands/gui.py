"""`dronesem gui`: the ground-station window on a running system."""

from __future__ import annotations

import sys

from ..cli import add_config_args
from ..config import load_config


def register(sub) -> None:
    p = sub.add_parser("gui", help="open the ground-station window (camera, boxes, ToF, LLM, processes)")
    add_config_args(p)
    p.add_argument("--screenshot", metavar="PNG",
                   help="save the window as a PNG after --after seconds, then quit")
    p.add_argument("--after", type=float, default=10.0, metavar="S",
                   help="seconds to collect data before the screenshot (default 10)")
    p.set_defaults(func=cmd_gui)


def cmd_gui(args) -> int:
    config = load_config(args.config, args.overrides)
    from ..gui.app import main

    if args.after <= 0:
        print("dronesem gui: --after must be a positive number of seconds", file=sys.stderr)
        return 2
    return main(config, screenshot=args.screenshot, after_s=args.after)
