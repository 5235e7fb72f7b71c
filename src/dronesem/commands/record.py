"""`dronesem record OUT`: write every topic to a log file with timestamps."""

from __future__ import annotations

import signal

from ..cli import add_config_args
from ..config import load_config
from ..recording import Recorder
from ..topics import TOPICS


def register(sub) -> None:
    p = sub.add_parser("record", help="record every topic of the running system to a file",
                       description="Record topics to OUT until Ctrl-C (or --duration); "
                                   "play it back with `dronesem replay OUT`.")
    p.add_argument("out", help="log file to write")
    p.add_argument("--topics", help=f"comma-separated subset of: {', '.join(TOPICS)}")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    add_config_args(p)
    p.set_defaults(func=cmd_record)


def parse_topics(text: str | None) -> list[str] | None:
    if not text:
        return None
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in TOPICS]
    if unknown:
        raise SystemExit(f"unknown topic {', '.join(unknown)}; known: {', '.join(TOPICS)}")
    return names


def cmd_record(args) -> int:
    config = load_config(args.config, args.overrides)
    rec = Recorder(args.out, config, parse_topics(args.topics))
    signal.signal(signal.SIGINT, lambda *_: rec.stop())
    signal.signal(signal.SIGTERM, lambda *_: rec.stop())
    print(f"recording {', '.join(rec.names)} to {args.out} (Ctrl-C to stop)", flush=True)
    counts = rec.run(duration_s=args.duration)
    print("recorded: " + (", ".join(f"{n} {c}" for n, c in counts.items() if c) or "nothing"))
    return 0
