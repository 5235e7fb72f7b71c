"""`dronesem gui`: the ground-station window on a running system."""

from __future__ import annotations

from ..cli import add_config_args
from ..config import load_config


def register(sub) -> None:
    p = sub.add_parser("gui", help="open the ground-station window (camera, boxes, ToF, LLM, processes)")
    add_config_args(p)
    p.set_defaults(func=cmd_gui)


def cmd_gui(args) -> int:
    config = load_config(args.config, args.overrides)
    from ..gui.app import main

    return main(config)
