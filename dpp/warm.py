"""``dpp warmup`` (also ``python -m dpp.warm``, run by ``make setup``): compile and cache
every numba kernel the commands use, by running the real stages on a tiny batch in a
temporary folder: one throw with frames and one palm probe episode without frames are
simulated, ingested, re-estimated and relabelled. On a warm cache it only loads the
kernels (a few seconds). See dpp.firstrun for where the cache lives."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path


def warm(quiet: bool = False) -> dict:
    """Run the tiny batch; returns {"kernels_compiled", "compile_s", "wall_s"}."""
    from dpp import firstrun

    w = firstrun.install(announce=not quiet)
    before_n, before_s = w.compiled, w.seconds
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            print(f"dpp warmup: {msg}", file=sys.stderr, flush=True)

    from ingest.ingest import ingest
    from ingest.stages.simulate import simulate_batch
    from ingest.stages.estimate import estimate_dataset
    from ingest.stages.relabel import relabel_dataset
    from pipeline.params import SimConfig, with_probe

    from .resources import HAND_TUNED, default_text

    th = default_text(HAND_TUNED)
    with tempfile.TemporaryDirectory(prefix="dpp-warmup-") as d:
        root = Path(d)
        say("simulating one throw with frames")
        simulate_batch(root / "throws", 1, 0, SimConfig(), th, per_file=1)
        say("simulating one palm probe episode without frames")
        cfg = with_probe(dataclasses.replace(SimConfig(), frames=False), "palm")
        simulate_batch(root / "probes", 1, 0, cfg, th, per_file=1)
        say("ingest, estimate, relabel")
        ds = str(root / "dataset")
        s = ingest([str(root / "throws"), str(root / "probes")], ds)
        if s.exit_code:
            raise RuntimeError(f"warm-up ingest failed: {s.to_dict().get('failed')}")
        estimate_dataset(ds)
        relabel_dataset(ds)
    res = {"kernels_compiled": w.compiled - before_n, "compile_s": round(w.seconds - before_s, 2),
           "wall_s": round(time.perf_counter() - t0, 2)}
    if res["kernels_compiled"]:
        say(f"compiled {res['kernels_compiled']} kernel(s) in {res['compile_s']:.0f} s; "
            f"later runs load them from the cache ({res['wall_s']:.0f} s in all)")
    else:
        say(f"every kernel was already cached ({res['wall_s']:.1f} s)")
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpp.warm", description=__doc__.splitlines()[0], allow_abbrev=False)
    p.add_argument("--quiet", action="store_true", help="print nothing")
    a = p.parse_args(argv)
    warm(a.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
