"""What the commands share: JSON and progress output, and the flags several commands take
(spelled once, so the same flag has the same name, default and help everywhere)."""

from __future__ import annotations

import argparse
import inspect
import sys


def subcommand(sub, name: str, func, helptext: str) -> argparse.ArgumentParser:
    """The parser of subcommand ``name``, which runs ``func``: ``helptext`` is its line in
    ``dpp --help``, ``func``'s docstring its description in ``dpp NAME --help``."""
    p = sub.add_parser(name, help=helptext, description=inspect.cleandoc(func.__doc__ or ""))
    p.set_defaults(func=func)
    return p


def print_json(obj) -> None:
    """One strict JSON object on stdout (NaN and infinities as null)."""
    from ingest.strictjson import dumps

    print(dumps(obj))


def progress(total: int, quiet: bool, desc: str, unit: str = "ep"):
    """A tqdm bar on a terminal (redrawn while it waits, e.g. for a first-run compile);
    silent when not a TTY or with --quiet."""
    from dpp.firstrun import progress_bar

    return progress_bar(total, desc, unit, disable=quiet or not sys.stderr.isatty())


def print_problems(command: str, problems) -> None:
    """The one-line messages of inputs that were salvaged or refused (read as ingest reads them)."""
    for line in problems:
        print(f"dpp {command}: {line}", file=sys.stderr)


def json_flag(p: argparse.ArgumentParser, what: str = "") -> None:
    """--json: print one JSON object (``what`` lists its fields)."""
    p.add_argument("--json", action="store_true", help="print one JSON object" + (f" ({what})" if what else ""))


def quiet_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def runs_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", nargs="+", help="only these runs (run ids or unique prefixes)")


def workers_flag(p: argparse.ArgumentParser, what: str = "parallel worker processes") -> None:
    p.add_argument("--workers", type=int, default=1, help=f"{what} (default 1)")


def executor_flags(p: argparse.ArgumentParser) -> None:
    """--executor and --ray-address, the same for every command that runs tasks in parallel."""
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")
    p.add_argument("--ray-address", help="Ray cluster address (default: a local Ray with --workers CPUs, "
                   "or RAY_ADDRESS; the nodes need dpp installed and the folders on a shared file system)")


__all__ = ["executor_flags", "json_flag", "print_json", "print_problems", "progress", "quiet_flag", "runs_flag",
           "workers_flag"]
