"""The `dronesem` command. Each subcommand is a module in dronesem.commands
with ``register(subparsers)``; they are discovered, not listed here."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import __version__, commands
from .config import ConfigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dronesem",
        description="Ground station for LLM-driven indoor drone navigation.",
    )
    parser.add_argument("--version", action="version", version=f"dronesem {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        mod = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(mod, "register"):
            mod.register(sub)
    return parser


def add_config_args(p: argparse.ArgumentParser) -> None:
    """--config and --set, shared by every command that reads the config."""
    p.add_argument("--config", metavar="PATH", help="YAML file with the settings to change")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override one setting, e.g. --set camera.fps=15 (repeatable)",
    )


def main(argv: list[str] | None = None) -> int:
    from .commands.eval import normalize_argv

    parser = build_parser()
    args = parser.parse_args(normalize_argv(list(sys.argv[1:] if argv is None else argv)))
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"dronesem: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
