"""Subcommands of `dronesem`: one module each, with register(subparsers)."""
