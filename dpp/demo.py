"""``make demo``: the end-to-end demo on the embedded default configuration.

Runs every stage that exists on a small default batch and ends by printing where the
outputs are and how to look at them. The demo owns its output folder: a previous demo's
outputs there (recognised by the marker file) are replaced.

Stages: simulate throws with frames under the hand-tuned thresholds, describe one
recording, run palm and catch probe experiments, ingest everything into one dataset,
re-estimate and relabel, fit K1-K4 (at target 0.95, or at 0.90 when the batch cannot
support 0.95: the fit says why, with the evidence of the box that failed), evaluate
the fit against the hand-tuned thresholds in the closed loop with pokes; end with the
HTML report of the dataset and a Rerun recording of the first throw recording.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from dpp.cli import main as dpp_main
from dpp.resources import HAND_TUNED, default_path

MARKER = ".dpp-demo"


def _prepare(out: Path) -> None:
    if out.exists():
        if not (out / MARKER).exists() and any(out.iterdir()):
            raise SystemExit(f"demo: {out} exists and was not made by the demo; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("made by dpp.demo; replaced by the next demo run\n")


def _stage(title: str, argv: list[str], ok=(0,)) -> int:
    print(f"\n== {title}\n   dpp {' '.join(argv)}", flush=True)
    rc = dpp_main(argv)
    if rc not in ok:
        raise SystemExit(f"demo: stage '{title}' failed with exit status {rc}")
    return rc


def _has_command(name: str) -> bool:
    from dpp.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return name in sub.choices


def run(out: Path, episodes: int, workers: int, seed: int, probes: int) -> int:
    _prepare(out)
    rec, probe_dir, ds = out / "recordings", out / "probes", out / "dataset"
    w = ["--workers", str(workers)]
    _stage(f"simulate {episodes} throws (frames on, hand-tuned thresholds, seed {seed})",
           ["simulate", "--episodes", str(episodes), "--seed", str(seed), "--out", str(rec), "--per-file", "5", *w])
    first = sorted(rec.glob("*.mcap"))[0]
    _stage(f"info {first.name}", ["info", str(first)])
    n_palm, n_catch = int(probes * 0.35), probes - int(probes * 0.35)
    for b, n in (("palm", n_palm), ("catch", n_catch)):
        _stage(f"probe experiments: {n} {b} episodes (no frames)",
               ["simulate", "--probe", b, "--episodes", str(n), "--seed", str(seed + 1), "--out", str(probe_dir / b),
                "--no-frames", "--per-file", "50", *w])
    _stage("ingest the throws and the probes into one dataset", ["ingest", str(rec), str(probe_dir), "--out", str(ds), *w])
    if _has_command("estimate"):
        _stage("re-estimate ball states from the frames", ["estimate", str(ds), *w])
    if _has_command("relabel"):
        _stage("relabel the controller's mode switches", ["relabel", str(ds)])
    fitted = out / "thresholds.json"
    fit_rc = _stage("fit K1-K4 from the dataset (target 0.95)", ["fit", str(ds), "--out", str(fitted)], ok=(0, 1))
    target = "0.95"
    if fit_rc:
        # refused: the reason, with the evidence of the largest box that failed, is printed above
        target = "0.90"
        print(f"   the fit at target 0.95 was refused: its reason and the evidence (successes/invocations and "
              f"lower bounds) of the largest box that failed are printed above; fitting at {target} instead")
        fit_rc = _stage(f"fit again at target {target}",
                        ["fit", str(ds), "--out", str(fitted), "--target", target], ok=(0, 1))
    if fit_rc:
        fit_rc = _stage("fit again, keeping thresholds that break the chain, to evaluate them",
                        ["fit", str(ds), "--out", str(fitted), "--target", target, "--allow-broken-chain"],
                        ok=(0, 1))
    if fitted.exists():
        with default_path(HAND_TUNED) as hand:
            _stage("closed loop: fitted vs hand-tuned on the same throws, with pokes",
                   ["evaluate", "--thresholds", str(fitted), "--vs", str(hand), "--episodes", str(4 * episodes),
                    "--pokes", "0.2", "--seed", str(seed + 2), "--out", str(out / "evaluation"), "--no-frames", *w])
    else:
        print("   (no thresholds could be fitted from this batch: the closed loop is skipped)")
    report, view = out / "report", out / "view" / f"{first.stem}.rrd"
    extra = ["--fit", str(fitted)] if fitted.exists() else []
    evaluation = out / "evaluation" / "evaluation.json"
    extra += ["--compare", str(evaluation)] if evaluation.exists() else []
    _stage("HTML statistics report of the dataset", ["report", str(ds), "--out", str(report), *extra])
    view.parent.mkdir(parents=True, exist_ok=True)
    _stage(f"Rerun recording of {first.name} (with its re-estimated states and relabel when present)",
           ["view", str(first), "--dataset", str(ds), "--out", str(view)])
    print("\n== outputs")
    print(f"  recordings (MCAP):   {rec}  and probes in {probe_dir}")
    print(f"  look at one:         dpp info {first}")
    print(f"  view in Rerun:       rerun {first}")
    print(f"  dataset (Parquet):   {ds}   (pandas/pyarrow/DuckDB read it; or ingest.dataset.Dataset)")
    print(f"  fitted thresholds:   {fitted}")
    print(f"  closed-loop result:  {out / 'evaluation' / 'evaluation.json'}")
    print(f"  HTML report:         {report / 'index.html'}  (open it in a browser; works offline)")
    print(f"  Rerun recording:     {view}  (open it: rerun {view})")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpp.demo", description=__doc__.splitlines()[0], allow_abbrev=False)
    p.add_argument("--out", default="demo-out", help="output folder (default demo-out)")
    p.add_argument("--episodes", type=int, default=20, help="episodes to simulate (default 20)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=2026, help="batch seed (default 2026)")
    p.add_argument("--probes", type=int, default=4000, help="probe episodes for the fit (default 4000: with "
                   "2000, the fit from re-estimated states is refused at 0.90 as well, for want of catch evidence "
                   "at the box's eta face)")
    a = p.parse_args(argv)
    return run(Path(a.out), a.episodes, a.workers, a.seed, a.probes)


if __name__ == "__main__":
    sys.exit(main())
