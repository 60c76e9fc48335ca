"""Where the compiled simulator loop's time goes, per compiled function and per source
line: runs the no-frames loop alone (no recording) and writes a perf map of numba's
compiled code, so that ``perf`` can name what it samples.

    mkfifo /tmp/ctl /tmp/ack
    perf record -F 1999 -D -1 --control fifo:/tmp/ctl,/tmp/ack -o /tmp/loop.data -- \
        python benchmarks/perf_loop.py run --episodes 200 --dump /tmp/objs --perf-control /tmp/ctl,/tmp/ack
    perf report -i /tmp/loop.data --no-children --sort symbol
    python benchmarks/perf_loop.py lines /tmp/loop.data /tmp/objs      # needs a build with line tables

numba's cached kernels are object code loaded into anonymous memory, which perf shows as
bare addresses. ``run`` keeps each object file numba loads (numba drops it once loaded),
reads its symbol table (``nm``: each function's offset and size), asks numba's engine for
each function's address, and writes the lines ``START SIZE NAME`` to ``/tmp/perf-PID.map``
(perf's convention for JIT code). ``--dump DIR`` also writes the object files there, with
an index of where each function was loaded.

The whole servo tick is inlined into ``advance`` (one function of ~30 kB), so the
function level says little. ``lines`` charges every sample inside the loaded objects to
the source lines of its address (``addr2line -i``: the line and every inlined caller), for
a build whose kernels carry line tables: run ``run`` with ``NUMBA_DEBUGINFO=1`` and a cache
folder of its own (``NUMBA_CACHE_DIR=/tmp/dbgcache``: a full compile of the loop, minutes,
that leaves the project's cache alone). Line tables do not change the optimised code much
but are not free of effect; take the shares, not the absolute times, from such a build.
It prints the samples by innermost function (self), by function including what is inlined
into it, and the top source lines.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_OBJECTS: list[bytes] = []  # the object files numba handed to LLVM (it drops them then)


def capture_object_code() -> None:
    """Keeps each cached object file numba loads from now on (before any kernel is loaded)."""
    from numba.core import codegen

    loaded = codegen.CPUCodeLibrary._object_getbuffer_hook.__func__  # from the cache
    compiled = codegen.CPUCodeLibrary._object_compiled_hook.__func__  # compiled now

    def keeping_loaded(cls, ll_module):
        buf = loaded(cls, ll_module)
        if buf is not None:
            _OBJECTS.append(bytes(buf))
        return buf

    def keeping_compiled(cls, ll_module, buf):
        _OBJECTS.append(bytes(buf))
        return compiled(cls, ll_module, buf)

    codegen.CPUCodeLibrary._object_getbuffer_hook = classmethod(keeping_loaded)
    codegen.CPUCodeLibrary._object_compiled_hook = classmethod(keeping_compiled)


def _nm(path: str) -> list[tuple[str, int, int]]:
    """(name, offset, size) of the defined function symbols of an object file."""
    out = subprocess.run(["nm", "-S", "--defined-only", path], capture_output=True, text=True, check=True).stdout
    funcs = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "tTwW":
            funcs.append((parts[3], int(parts[0], 16), int(parts[1], 16)))
    return funcs


def write_perf_map(dump: Path | None = None) -> int:
    """Writes /tmp/perf-PID.map for every object file captured so far (and, with dump,
    the objects and index.json: per function its object, offset, size and address);
    returns the number of functions named."""
    from numba.core.registry import cpu_target

    engine = cpu_target.target_context.codegen()._engine._ee
    entries, index = {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for k, obj in enumerate(_OBJECTS):
            path = Path(dump if dump is not None else tmp) / f"lib{k:03d}.o"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(obj)
            for name, offset, size in _nm(str(path)):
                addr = engine.get_function_address(name)
                if addr and size:
                    entries[addr] = (size, name)
                    index.append({"object": path.name, "name": name, "offset": offset, "size": size,
                                  "address": addr})
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as f:
        for addr in sorted(entries):
            size, name = entries[addr]
            f.write(f"{addr:x} {size:x} {name}\n")
    if dump is not None:
        dump.mkdir(parents=True, exist_ok=True)
        (dump / "index.json").write_text(json.dumps(index))
    return len(entries)


def run(args) -> int:
    capture_object_code()
    from benchmarks.simspeeds import loop_speed
    from pipeline.params import SimConfig

    cfg = dataclasses.replace(SimConfig(), frames=args.frames)
    loop_speed(cfg, 1, 10_000)  # loads (or compiles) the kernels
    n = write_perf_map(args.dump)
    if args.perf_control:  # perf record --control fifo:CTL,ACK -D -1: sample the loop only
        ctl, ack = args.perf_control.split(",")
        with open(ctl, "w") as c, open(ack) as a:
            c.write("enable\n")
            c.flush()
            a.readline()
    t0, w0 = time.process_time(), time.perf_counter()
    speed = loop_speed(cfg, args.episodes, 1000)
    cpu, simulated = time.process_time() - t0, speed * (time.perf_counter() - w0)
    print(f"{n} compiled functions mapped; loop alone {speed:.0f} simulated s per wall s; "
          f"{cpu:.2f} s CPU for {args.episodes} episodes, ~{simulated:.0f} s simulated: "
          f"~{1e3 * cpu / simulated:.2f} us CPU per 1 ms servo tick")
    return 0


def _short(fn: str) -> str:
    """A readable name of a numba-mangled function: pipeline.module.name."""
    if fn.startswith("_ZN"):
        parts, i = [], 3
        while i < len(fn) and fn[i].isdigit():
            j = i
            while fn[j].isdigit():
                j += 1
            n = int(fn[i:j])
            parts.append(fn[j:j + n])
            i = j + n
        parts = [p for p in parts if p not in ("cpython",)]
        return ".".join(parts) or fn
    return fn


def lines(args) -> int:
    index = json.loads((args.dump / "index.json").read_text())
    spans = sorted(((e["address"], e["address"] + e["size"], e) for e in index), key=lambda s: s[:2])
    out = subprocess.run(["perf", "script", "-i", str(args.data), "-F", "ip"], capture_output=True, text=True,
                         check=True).stdout
    ips = collections.Counter(int(x, 16) for x in out.split())
    total = sum(ips.values())
    by_obj: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    inside = 0
    starts = [s[0] for s in spans]
    for ip, n in ips.items():
        i = bisect.bisect_right(starts, ip) - 1
        if i >= 0 and spans[i][0] <= ip < spans[i][1]:
            e = spans[i][2]
            by_obj[e["object"]][ip - e["address"] + e["offset"]] += n
            inside += n
    self_fn, incl_fn, line_n = collections.Counter(), collections.Counter(), collections.Counter()
    for obj, offs in by_obj.items():
        keys = sorted(offs)
        groups = _inlined_frames(keys, args.dump / obj)
        for off, frames in zip(keys, groups):
            n = offs[off]
            fn0, loc0 = frames[0]
            self_fn[_short(fn0)] += n
            line_n[(loc0, _short(fn0))] += n
            for fn in {_short(f) for f, _ in frames}:
                incl_fn[fn] += n
    print(f"{total} samples, {inside} ({100 * inside / max(total, 1):.1f} %) in the compiled objects")
    print("\nby innermost function (self), % of all samples")
    for fn, n in self_fn.most_common(args.top):
        print(f"  {100 * n / total:5.1f}  {fn}")
    print("\nby function with what is inlined into it, % of all samples")
    for fn, n in incl_fn.most_common(args.top):
        print(f"  {100 * n / total:5.1f}  {fn}")
    print("\nby source line, % of all samples")
    for (loc, fn), n in line_n.most_common(args.top):
        print(f"  {100 * n / total:5.1f}  {loc}  ({fn})")
    return 0


def _inlined_frames(keys: list[int], obj: Path) -> list[list[tuple[str, str]]]:
    """Per offset, its (function, module/file:line) frames, innermost first (addr2line -a
    -i -f: each address, then a pair of lines per frame)."""
    out = subprocess.run(["addr2line", "-a", "-i", "-f", "-e", str(obj)] + [f"{o:x}" for o in keys],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    groups: list[list[tuple[str, str]]] = []
    i = 0
    while i < len(out):
        if out[i].startswith("0x"):
            groups.append([])
            i += 1
            continue
        loc = out[i + 1] if i + 1 < len(out) else "??"
        groups[-1].append((out[i], loc.rsplit("/", 2)[-2] + "/" + loc.rsplit("/", 1)[-1] if "/" in loc else loc))
        i += 2
    return groups


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the loop alone with a perf map of the compiled code")
    r.add_argument("--episodes", type=int, default=40, help="no-frames episodes simulated (default 40)")
    r.add_argument("--frames", action="store_true", help="with frames (default: without)")
    r.add_argument("--dump", type=Path, help="also write the object files and their index into this folder")
    r.add_argument("--perf-control", metavar="CTL,ACK",
                   help="perf's control fifos (perf record -D -1 --control fifo:CTL,ACK): sampling is "
                        "enabled once the kernels are loaded, so start-up is not sampled")
    r.set_defaults(fn=run)
    ln = sub.add_parser("lines", help="samples of a perf record of `run` by function and source line")
    ln.add_argument("data", type=Path, help="perf.data of a `run`")
    ln.add_argument("dump", type=Path, help="the --dump folder of that run")
    ln.add_argument("--top", type=int, default=40, help="rows per table (default 40)")
    ln.set_defaults(fn=lines)
    args = ap.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
