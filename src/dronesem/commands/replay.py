"""`dronesem replay IN`: play a recorded log back on the bus with its original timing."""

from __future__ import annotations

import signal

from ..cli import add_config_args
from ..config import load_config
from ..recording import Player, RecordingError
from .record import parse_topics


def register(sub) -> None:
    p = sub.add_parser("replay", help="publish a recorded log with its original timing",
                       description="Publish the messages of a log recorded with `dronesem record` "
                                   "on their topics, so that processes can run on recorded data.")
    p.add_argument("log", help="log file from `dronesem record`")
    p.add_argument("--topics", help="comma-separated subset of the recorded topics")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--keep-stamps", action="store_true",
                   help="publish the recorded stamps as they are (default: shift them to now)")
    add_config_args(p)
    p.set_defaults(func=cmd_replay)


def cmd_replay(args) -> int:
    config = load_config(args.config, args.overrides)
    try:
        player = Player(args.log, config, parse_topics(args.topics), speed=args.speed,
                        restamp=not args.keep_stamps)
    except (RecordingError, OSError) as e:
        print(f"dronesem replay: {e}")
        return 1
    signal.signal(signal.SIGINT, lambda *_: player.stop())
    signal.signal(signal.SIGTERM, lambda *_: player.stop())
    print(f"replaying {args.log}: {', '.join(player.names)}", flush=True)
    sent = player.run(loop=args.loop)
    print("sent: " + ", ".join(f"{n} {c}" for n, c in sent.items() if c))
    return 0
