"""The ``dpp`` command line. Each command parses its flags, calls one function, prints
where its outputs went, and maps errors to exit codes: 0 success, 1 a run-time failure
(the message names the file and the problem), 2 a usage or configuration error."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pipeline.errors import ConfigError, DppError

HAND_TUNED = Path(__file__).resolve().parent.parent / "fixtures" / "thresholds_hand_tuned.json"


def _progress(total: int, quiet: bool, desc: str):
    """A tqdm bar on a terminal; silent when not a TTY or with --quiet."""
    from tqdm import tqdm

    disable = quiet or not sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit="ep", disable=disable, file=sys.stderr)


def _load_config(path: str | None, frames: bool, pokes: float | None):
    from pipeline.params import SimConfig, config_from_toml
    import dataclasses

    cfg = SimConfig()
    if path:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read the config file ({exc.strerror})") from None
        cfg = config_from_toml(text, source=str(p))
    if not frames:
        cfg = dataclasses.replace(cfg, frames=False)
    if pokes is not None:
        if not (math.isfinite(pokes) and 0 <= pokes <= 100):
            raise ConfigError(f"--pokes: expected a rate in [0, 100] per second, got {pokes}")
        cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=float(pokes)))
    return cfg


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror})") from None


def cmd_simulate(args) -> int:
    from ingest.simulate import simulate_batch

    cfg = _load_config(args.config, not args.no_frames, args.pokes)
    if args.probe:
        from pipeline.params import with_probe

        cfg = with_probe(cfg, args.probe)
    from pipeline.controller import load_thresholds
    from pipeline.errors import ThresholdsError

    th_path = Path(args.thresholds) if args.thresholds else HAND_TUNED
    th_text = _read_text(th_path, "thresholds file")
    try:
        load_thresholds(th_path)  # validates, naming the file in any error
    except ThresholdsError as exc:
        raise ConfigError(str(exc)) from None
    bar = _progress(args.episodes, args.quiet or args.json, "simulate")
    try:
        summary = simulate_batch(args.out, args.episodes, args.seed, cfg, th_text, workers=args.workers,
                                 per_file=args.per_file, progress=bar.update)
    finally:
        bar.close()
    d = summary.to_dict()
    if args.json:
        print(json.dumps(d, allow_nan=True))
        return 0
    lo, hi = d["success_interval"]
    kind = f"probe episodes of {d['probe']}" if d["probe"] else "episodes"
    print(f"simulated {d['episodes']} {kind} ({d['simulated_s']:.1f} s simulated in {d['wall_s']:.1f} s wall, "
          f"throws '{d['throw_preset']}', frames {'on' if d['frames'] else 'off'})")
    for name, n in d["outcomes"].items():
        print(f"  {name:<13} {n}")
    print(f"success rate {d['success_rate']:.3f} (95 % interval {lo:.3f}-{hi:.3f}); "
          f"median time to rest {d['median_time_to_rest_s']:.2f} s")
    print(f"recordings: {len(d['files'])} file(s) in {d['out_dir']}  (inspect one: dpp info FILE)")
    return 0


def cmd_evaluate(args) -> int:
    from ingest.evaluate import evaluate

    cfg = _load_config(args.config, not args.no_frames, args.pokes)
    for p in (args.thresholds, args.vs):
        from pipeline.controller import load_thresholds
        from pipeline.errors import ThresholdsError

        try:
            load_thresholds(Path(p))
        except ThresholdsError as exc:
            raise ConfigError(str(exc)) from None
    bar = _progress(2 * args.episodes, args.quiet or args.json, "evaluate")
    try:
        res = evaluate(args.thresholds, args.vs, args.out, args.episodes, args.seed, cfg, workers=args.workers,
                       per_file=args.per_file, progress=bar.update)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(res, allow_nan=True))
        return 0
    print(f"closed loop: {res['episodes']} paired throws (seed {res['seed']}, pokes {res['pokes_rate_hz']}/s, "
          f"throws '{res['throw_preset']}', frames {'on' if res['frames'] else 'off'})")
    print(f"  {'':3s}{'success rate':>14s}{'95 % interval':>18s}{'median rest s':>15s}{'switches/ep':>13s}  thresholds")
    for k in ("A", "B"):
        a = res[k]
        lo, hi = a["success_interval"]
        print(f"  {k:3s}{a['success_rate']:14.3f}{lo:9.3f}-{hi:.3f}{a['median_time_to_rest_s']:15.2f}"
              f"{a['switches_per_episode']:13.1f}  {a['thresholds']}")
    p = res["paired"]
    print(f"  paired: A alone succeeded {p['a_only_success']}, B alone {p['b_only_success']} "
          f"(exact McNemar p = {p['mcnemar_p']:.3g}); both {p['both_success']}, median rest A-B "
          f"{p['median_rest_diff_s']:+.2f} s (sign test p = {p['sign_test_p']:.3g})")
    print(f"evaluation: {res['path']}; recordings in {res['A']['recordings']} and {res['B']['recordings']}")
    return 0


def cmd_info(args) -> int:
    from ingest.reader import format_info, info_dict, read_info

    info = read_info(args.file)
    if args.json:
        print(json.dumps(info_dict(info), allow_nan=True))
    else:
        print(format_info(info))
    return 0


def cmd_ingest(args) -> int:
    from tqdm import tqdm

    from ingest.ingest import expand_inputs, ingest

    total = len(expand_inputs(args.paths)[0])
    if args.num_shards:
        total = len(range(args.shard_index or 0, total, args.num_shards))
    bar = tqdm(total=total, desc="ingest", unit="file", file=sys.stderr,
               disable=args.quiet or args.json or not sys.stderr.isatty())
    try:
        summary = ingest(args.paths, args.out, workers=args.workers, executor=args.executor,
                         ray_address=args.ray_address, shard_index=args.shard_index, num_shards=args.num_shards,
                         progress=bar.update)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(summary.to_dict(), allow_nan=True))
        return summary.exit_code
    for line in summary.lines():
        print(f"dpp ingest: {line}", file=sys.stderr)
    s = summary
    print(f"ingested {s.ingested}, partial {s.partial}, skipped {s.skipped}, failed {len(s.failed)} of {s.files} "
          f"file(s): {s.messages} messages, {s.simulated_s:.1f} s of recordings in {s.wall_s:.1f} s "
          f"({s.workers} worker(s), {s.executor})")
    print(f"dataset: {s.dataset}  (tables: python -c \"from ingest.dataset import Dataset; "
          f"print(Dataset('{args.out}').runs())\")")
    return summary.exit_code


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dpp", description="Dynamical pick-and-place toolkit: simulate the paddle "
                                "rig, record MCAP, and inspect recordings.")
    from dpp import __version__
    p.add_argument("--version", action="version", version=f"dpp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate random throws and record them as MCAP files",
                       description="Simulate episodes (one random throw each) of the paddle rig under the "
                       "live controller and record them as MCAP files in --out. Prints outcomes, the success "
                       "rate with its 95 %% Wilson interval and the median time to rest.")
    s.add_argument("--episodes", type=int, required=True, help="number of episodes (throws)")
    s.add_argument("--seed", type=int, required=True, help="batch seed; episode i uses rng([seed, i])")
    s.add_argument("--out", required=True, help="output folder (must not already hold recordings)")
    s.add_argument("--config", help="TOML file overriding simulator parameters (see README)")
    s.add_argument("--thresholds", help="thresholds JSON for the controller (default: the hand-tuned "
                   "fixtures/thresholds_hand_tuned.json)")
    s.add_argument("--pokes", type=float, help="random pokes per second (default 0: none)")
    s.add_argument("--no-frames", action="store_true", help="skip pixels: blobs are simulated from the "
                   "projected centroids (fast sweeps)")
    s.add_argument("--probe", choices=("palm", "catch", "juggle"), help="probe experiment: start each episode "
                   "from a state drawn widely over (eta, phi, kappa) and run only this behaviour (the [probe] "
                   "config section sets the ranges and the episode length)")
    s.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    s.add_argument("--per-file", type=int, default=10, help="episodes per recording file (default 10)")
    s.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("evaluate", help="closed loop: the same throws under two thresholds files",
                       description="Simulate the same seeded random throws under --thresholds (A) and --vs (B), "
                       "record both into --out/A and --out/B, and compare: success rates with 95 %% intervals, "
                       "time to rest, switches per episode, exact McNemar test of the paired outcomes and a "
                       "sign test of the paired times to rest. Writes --out/evaluation.json.")
    e.add_argument("--thresholds", required=True, help="thresholds JSON of arm A (e.g. a fitted file)")
    e.add_argument("--vs", required=True, help="thresholds JSON of arm B (e.g. the hand-tuned file)")
    e.add_argument("--episodes", type=int, required=True, help="paired throws")
    e.add_argument("--seed", type=int, default=0, help="seed of the throws (default 0)")
    e.add_argument("--out", required=True, help="output folder (must not already hold recordings)")
    e.add_argument("--pokes", type=float, help="random pokes per second (default 0)")
    e.add_argument("--config", help="TOML file overriding simulator parameters")
    e.add_argument("--no-frames", action="store_true", help="skip pixels (blobs from projected centroids)")
    e.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    e.add_argument("--per-file", type=int, default=10, help="episodes per recording file (default 10)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_evaluate)

    i = sub.add_parser("info", help="describe one recording",
                       description="Channels, schemas, message and sample counts, duration, metadata and the "
                       "episodes with their outcomes of one MCAP recording.")
    i.add_argument("file", help="an MCAP recording")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_info)

    g = sub.add_parser("ingest", help="ingest MCAP recordings into the Parquet dataset",
                       description="Read MCAP recordings (files, folders searched recursively for *.mcap, or "
                       "globs) into the Parquet dataset --out: one table folder per kind of sample (runs, "
                       "episodes, observer, modes, impacts, blobs, joints, paddle, frames index, calibrations; "
                       "truth, truth_impacts, pokes for simulator runs) and a manifest of every input. "
                       "Idempotent: files already ingested are skipped by content hash. Exit status 0 when "
                       "every file was fine, 1 when any file had an error, 2 for usage errors.")
    g.add_argument("paths", nargs="+", metavar="PATH", help="recordings: files, folders or glob patterns")
    g.add_argument("--out", required=True, help="dataset folder (created if missing)")
    g.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    g.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")
    g.add_argument("--ray-address", help="Ray cluster address (default: a local Ray with --workers CPUs, "
                   "or RAY_ADDRESS)")
    g.add_argument("--shard-index", type=int, help="this job's shard of the sorted file list (0-based)")
    g.add_argument("--num-shards", type=int, help="number of shards (array job size)")
    g.add_argument("--json", action="store_true", help="print one JSON object (files, ingested, skipped, "
                   "partial, failed: [{path, error}], ...)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_ingest)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
