"""Command line: ``wmcasadi <command> ...``; each command lives in its own ``_cli_*`` module."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["main"]

#: Subcommand modules; each defines ``add_parser(subparsers)`` which sets ``func``.
COMMAND_MODULES: tuple[str, ...] = (
    "wmcasadi._cli_analyze",
    "wmcasadi._cli_design",
    "wmcasadi._cli_simulate",
)


def build_parser() -> argparse.ArgumentParser:
    """Parser with one subcommand per module in :data:`COMMAND_MODULES`."""
    parser = argparse.ArgumentParser(prog="wmcasadi", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``wmcasadi`` script; returns the exit code."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
