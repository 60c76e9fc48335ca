"""``make demo``: the end-to-end demo on the embedded default configuration.

Runs every stage that exists on a small default batch and ends by printing where the
outputs are and how to look at them. The demo owns its output folder: a previous demo's
outputs there (recognised by the marker file) are replaced.

Stages so far: simulate (with frames, the hand-tuned thresholds) and info.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from dpp.cli import main as dpp_main

MARKER = ".dpp-demo"


def _prepare(out: Path) -> None:
    if out.exists():
        if not (out / MARKER).exists() and any(out.iterdir()):
            raise SystemExit(f"demo: {out} exists and was not made by the demo; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("made by dpp.demo; replaced by the next demo run\n")


def run(out: Path, episodes: int, workers: int, seed: int) -> int:
    _prepare(out)
    rec = out / "recordings"
    print(f"== simulate {episodes} episodes (frames on, hand-tuned thresholds, seed {seed})", flush=True)
    rc = dpp_main(["simulate", "--episodes", str(episodes), "--seed", str(seed), "--out", str(rec),
                   "--workers", str(workers), "--per-file", "5"])
    if rc:
        return rc
    first = sorted(rec.glob("*.mcap"))[0]
    print(f"\n== info {first.name}", flush=True)
    rc = dpp_main(["info", str(first)])
    if rc:
        return rc
    print("\n== outputs")
    print(f"  recordings (MCAP): {rec}")
    print(f"  look at one:       .venv/bin/dpp info {first}")
    print(f"  view in Rerun:     .venv/bin/rerun {first}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpp.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="demo-out", help="output folder (default demo-out)")
    p.add_argument("--episodes", type=int, default=20, help="episodes to simulate (default 20)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=2026, help="batch seed (default 2026)")
    a = p.parse_args(argv)
    return run(Path(a.out), a.episodes, a.workers, a.seed)


if __name__ == "__main__":
    sys.exit(main())
