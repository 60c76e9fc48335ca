"""``dpp warmup``: compile and cache the numba kernels once after installing."""

from __future__ import annotations

from .common import json_flag, print_json, subcommand


def cmd_warmup(args) -> int:
    """Compile every numba kernel the commands use and cache it (beside the installed sources, or
    in the per-user cache folder when they are read-only, or in NUMBA_CACHE_DIR), by running the
    stages on a tiny batch in a temporary folder. Without it the first command compiles what it
    needs (it says so). make setup runs it."""
    from dpp.warm import warm

    res = warm(quiet=args.quiet or args.json)
    if args.json:
        print_json(res)
    return 0


def add_warmup(sub) -> None:
    w = subcommand(sub, "warmup", cmd_warmup, "compile and cache the numba kernels (first run after installing)")
    json_flag(w, "kernels_compiled, compile_s, wall_s")
    w.add_argument("--quiet", action="store_true", help="print nothing")


__all__ = ["add_warmup", "cmd_warmup"]
