"""The ``dpp`` command line: the parser (dpp/commands/ adds one subcommand each: its flags
and the function it runs, which calls one function and prints where its outputs went) and
the mapping of errors to exit codes: 0 success, 1 a run-time failure (the message names
the file and the problem), 2 a usage or configuration error."""

from __future__ import annotations

import argparse
import difflib
import sys
from typing import NoReturn

from dpp.commands import ADDERS
from pipeline.errors import ConfigError, DppError
from pipeline.version import __version__


class DppParser(argparse.ArgumentParser):
    """argparse without abbreviated flags (``--episode`` is not ``--episodes``), and with
    close-match suggestions for a mistyped subcommand, choice or flag."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def _check_value(self, action, value):
        if action.choices is not None and value not in action.choices:
            choices = [str(c) for c in action.choices]
            close = difflib.get_close_matches(str(value), choices, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise argparse.ArgumentError(action, f"invalid choice: {value!r} ({hint}choose from {', '.join(choices)})")
        super()._check_value(action, value)

    def parse_known_args(self, args=None, namespace=None):
        self._seen = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def error(self, message: str) -> NoReturn:
        """Exit with this (sub)command's usage and the message, adding the flags closest
        to any unknown flag given (also when another error, e.g. a missing required flag,
        is the one argparse reports)."""
        if not any(isinstance(a, argparse._SubParsersAction) for a in self._actions):
            flags = [o for a in self._actions for o in a.option_strings]
            hints = []
            for x in getattr(self, "_seen", []):
                name = x.split("=", 1)[0]
                if name.startswith("--") and name not in flags:
                    close = difflib.get_close_matches(name, flags, n=1, cutoff=0.6)
                    if close and f"{name}: did you mean {close[0]}?" not in hints:
                        hints.append(f"{name}: did you mean {close[0]}?")
            if hints:
                message += "; " + "; ".join(hints)
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    p = DppParser(prog="dpp", description="Dynamical pick-and-place toolkit: simulate the paddle "
                                "rig and record MCAP (simulate, info), ingest recordings into a Parquet dataset "
                                "(ingest), re-estimate and relabel offline (estimate, relabel), fit the thresholds "
                                "K1-K4 (fit), close the loop (evaluate) and report (report, view); warmup compiles "
                                "the numba kernels once after installing. Exit status: 0 "
                                "success, 1 a run-time failure, 2 a usage or configuration error.")
    p.add_argument("--version", action="version", version=f"dpp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in ADDERS:
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:  # the subcommand's usage and the flags closest to the unknown ones
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices[args.command].error(f"unrecognized arguments: {' '.join(extras)}")
    if sys.stderr.isatty() and not (getattr(args, "quiet", False) or getattr(args, "json", False)):
        import os

        from dpp import firstrun

        firstrun.install()  # "compiling, first run only" on a cold numba cache
        os.environ[firstrun.ENV] = "1"  # and in worker processes
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"dpp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except DppError as exc:
        print(f"dpp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"dpp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
