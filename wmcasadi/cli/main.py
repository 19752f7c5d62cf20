"""Command line: ``wmcasadi <command> ...``; each command lives in its own module of ``cli``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any, NoReturn

from ..exceptions import WmcasadiError

__all__ = ["main"]

#: Subcommand modules; each defines ``add_parser(subparsers)`` which sets ``func``.
COMMAND_MODULES: tuple[str, ...] = (
    "wmcasadi.cli.analyze",
    "wmcasadi.cli.design",
    "wmcasadi.cli.simulate",
    "wmcasadi.cli.montecarlo",
    "wmcasadi.cli.reproduce",
    "wmcasadi.cli.baseline",
)

#: Exit codes: bad input or a refused file, and Ctrl-C (128 + SIGINT).
EXIT_ERROR, EXIT_INTERRUPTED = 2, 130


class UsageError(Exception):
    """A bad command line (unknown option, bad value), reported in one line by :func:`main`."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is raised (one line in :func:`main`) instead of printing
    the usage block and exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, message)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Parser with one subcommand per module in :data:`COMMAND_MODULES` (each command is
    named as its module), or only ``command``'s when it names one: a Monte-Carlo command
    then does not import the design commands' LMI machinery (cvxpy, 0.4 s)."""
    parser = _Parser(prog="wmcasadi", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    chosen = [mod for mod in COMMAND_MODULES if mod.rsplit(".", 1)[1] == command]
    for mod in chosen or COMMAND_MODULES:
        importlib.import_module(mod).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``wmcasadi`` script; returns the exit code.

    Every error (a bad option value, a wmcasadi error, an unreadable or refused file, a
    failed write, memory exhausted) is printed as one line on stderr with exit code 2;
    Ctrl-C prints ``interrupted`` and exits with 130. ``WMCASADI_TRACEBACK=1`` shows the
    traceback instead.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    # named before parsing: a Ctrl-C while the parser loads the commands names the command too
    prog = f"wmcasadi {argv[0]}" if argv and argv[0].isidentifier() else "wmcasadi"
    try:
        args = build_parser(argv[0] if argv else None).parse_args(argv)
        prog = f"wmcasadi {args.command}"
        with warnings.catch_warnings():  # restores Python's warning display afterwards
            warnings.showwarning = _one_line_warning(prog)
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if os.environ.get("WMCASADI_TRACEBACK") == "1":
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except UsageError as exc:
        print(f"{exc.prog}: error: {exc} (see {exc.prog} --help)", file=sys.stderr)
        return EXIT_ERROR
    except (WmcasadiError, ValueError, OSError, MemoryError) as exc:
        if os.environ.get("WMCASADI_TRACEBACK") == "1":
            raise
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_ERROR


def _one_line_warning(prog: str) -> Any:
    """``warnings.showwarning`` for the console: ``prog: warning: message`` on one line
    (Python's default repeats the library's source line under it)."""

    def show(message: Any, category: Any, *args: Any, **kwargs: Any) -> None:
        print(f"{prog}: {category.__name__}: {' '.join(str(message).split())}", file=sys.stderr)

    return show


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if not isinstance(exc, MemoryError) else f"out of memory ({text})"


if __name__ == "__main__":
    sys.exit(main())
