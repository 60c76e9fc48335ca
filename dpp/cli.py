"""The ``dpp`` command line. Each command parses its flags, calls one function, prints
where its outputs went, and maps errors to exit codes: 0 success, 1 a run-time failure
(the message names the file and the problem), 2 a usage or configuration error."""

from __future__ import annotations

import argparse
import difflib
import math
import sys
from pathlib import Path
from typing import NoReturn

from pipeline.errors import ConfigError, DppError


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


def _print_json(obj) -> None:
    """One strict JSON object on stdout (NaN and infinities as null)."""
    from ingest.strictjson import dumps

    print(dumps(obj))


def _progress(total: int, quiet: bool, desc: str, unit: str = "ep"):
    """A tqdm bar on a terminal (redrawn while it waits, e.g. for a first-run compile);
    silent when not a TTY or with --quiet."""
    from dpp.firstrun import progress_bar

    return progress_bar(total, desc, unit, disable=quiet or not sys.stderr.isatty())


def _load_config(path: str | None, frames: bool, pokes: float | None):
    from pipeline.params import SimConfig, config_from_toml
    import dataclasses

    if pokes is not None and not (math.isfinite(pokes) and 0 <= pokes <= 100):
        raise ConfigError(f"--pokes: expected a rate in [0, 100] per second, got {pokes}")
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
        cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=float(pokes)))
    return cfg


def _read_thresholds(cfg, path: Path | None, text: str | None = None, name: str = ""):
    """The thresholds file at ``path`` (or the packaged ``text`` called ``name``), read and
    parsed once for the whole command (a bad file is a usage error); a warning on stderr for
    every broken link of the prepares chain (the simulated controller still runs that order;
    probe runs use one behaviour and no chain)."""
    from ingest.thresholds import ThresholdsFile, read_thresholds
    from pipeline.composition import switching_rule
    from pipeline.errors import ThresholdsError

    try:
        doc = read_thresholds(path) if path is not None else ThresholdsFile.from_text(text, name)
    except ThresholdsError as exc:
        raise ConfigError(str(exc)) from None
    if not cfg.probe_behaviour:
        for problem in switching_rule(doc.thresholds, cfg.deployment, cfg.physics).problems:
            print(f"warning: {path or name}: thresholds break the prepares chain: {problem}", file=sys.stderr)
    return doc


def cmd_simulate(args) -> int:
    from ingest.stages.simulate import check_batch_args, simulate_batch

    check_batch_args(args.episodes, args.seed, args.workers, args.per_file)  # arguments before files
    cfg = _load_config(args.config, not args.no_frames, args.pokes)
    if args.probe:
        from pipeline.params import with_probe

        cfg = with_probe(cfg, args.probe)
    if args.thresholds:
        doc = _read_thresholds(cfg, Path(args.thresholds))
    else:  # the hand-tuned file shipped in the package
        from dpp.resources import HAND_TUNED, default_text

        doc = _read_thresholds(cfg, None, default_text(HAND_TUNED), HAND_TUNED)
    bar = _progress(args.episodes, args.quiet or args.json, "simulate")
    try:
        summary = simulate_batch(args.out, args.episodes, args.seed, cfg, doc, workers=args.workers,
                                 per_file=args.per_file, progress=bar.update, resume=args.resume,
                                 executor=args.executor, ray_address=args.ray_address)
    finally:
        bar.close()
    d = summary.to_dict()
    if args.json:
        _print_json(d)
        return 0
    lo, hi = d["success_interval"]
    kind = f"probe episodes of {d['probe']}" if d["probe"] else "episodes"
    print(f"simulated {d['episodes']} {kind} ({d['simulated_s']:.1f} s simulated in {d['wall_s']:.1f} s wall, "
          f"throws '{d['throw_preset']}', frames {'on' if d['frames'] else 'off'})")
    for name, n in d["outcomes"].items():
        print(f"  {name:<13} {n}")
    for key, n in d.get("by_obstacle", {}).items():  # with a [workspace]: which box
        print(f"    {key.replace(':', ' on '):<30} {n}")
    print(f"success rate {d['success_rate']:.3f} (95 % interval {lo:.3f}-{hi:.3f}); "
          f"median time to rest {d['median_time_to_rest_s']:.2f} s")
    kept = f" ({d['resumed_files']} kept from the interrupted run)" if d.get("resumed_files") else ""
    print(f"recordings: {len(d['files'])} file(s){kept} in {d['out_dir']}  (inspect one: dpp info FILE)")
    return 0


def cmd_evaluate(args) -> int:
    from ingest.stages.evaluate import evaluate
    from ingest.stages.simulate import check_batch_args

    check_batch_args(args.episodes, args.seed, args.workers, args.per_file)  # arguments before files
    cfg = _load_config(args.config, not args.no_frames, args.pokes)
    docs = [_read_thresholds(cfg, Path(p)) for p in (args.thresholds, args.vs)]
    bar = _progress(2 * args.episodes, args.quiet or args.json, "evaluate")
    try:
        res = evaluate(docs[0], docs[1], args.out, args.episodes, args.seed, cfg, workers=args.workers,
                       per_file=args.per_file, progress=bar.update, executor=args.executor,
                       ray_address=args.ray_address)
    finally:
        bar.close()
    if args.json:
        _print_json(res)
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


FIT_RANGES = {"target": (0.0, 1.0, "a number strictly between 0 and 1"),
              "confidence": (0.5, 1.0, "a number strictly between 0.5 and 1"),
              "near_goal": (0.0, 1.0, "a distance in metres in (0, 1]"),
              "bootstrap": (10, 100_000, "an integer from 10 to 100000 (fewer resamples give no usable 95 % "
                                         "interval)"),
              "seed": (0, 2**63 - 1, "an integer >= 0")}


def _check_fit_args(args) -> None:
    for name, (lo, hi, what) in FIT_RANGES.items():
        v = getattr(args, name)
        if isinstance(lo, int):
            ok = lo <= v <= hi
        elif name == "near_goal":
            ok = math.isfinite(v) and lo < v <= hi
        else:
            ok = math.isfinite(v) and lo < v < hi
        if not ok:
            raise ConfigError(f"--{name.replace('_', '-')}: expected {what}, got {v}")


def cmd_fit(args) -> int:
    from ingest.stages.fit import fit_dataset
    from pipeline.fit import FitConfig, FitError

    _check_fit_args(args)
    try:
        cfg = FitConfig(target=args.target, confidence=args.confidence, bootstrap=args.bootstrap)
    except FitError as exc:
        raise ConfigError(str(exc)) from None
    from ingest.stages.fit import FIT_STEPS

    bar = _progress(FIT_STEPS, args.quiet or args.json, "fit", "step")
    try:
        res = fit_dataset(args.dataset, args.out, cfg, near_goal_m=args.near_goal, seed=args.seed,
                          allow_broken_chain=args.allow_broken_chain, progress=bar.update)
    finally:
        bar.close()
    if args.json:
        _print_json(res)
        return 1 if res["chain_problems"] else 0
    th, iv, ev = res["thresholds"], res["intervals"], res["evidence"]
    units = {"k1_jpkg": "J/kg", "k2_m": "m", "k3_mps": "m/s", "k4_jpkg": "J/kg"}
    print(f"fitted from {ev['runs']} runs (states from {ev['states_from']}; target {ev['target']}, "
          f"confidence {ev['confidence']}):")
    for k, v in th.items():
        lo, hi = iv.get(k, [float("nan")] * 2)
        print(f"  {k.split('_')[0].upper()} = {v:.4g} {units[k]}  (bootstrap 95 % {lo:.4g}-{hi:.4g})")
    for b in ("palm", "catch"):
        e = ev[b]
        print(f"  {b}: {e['successes']}/{e['inside']} inside (lower bound {e['lower_bound']:.3f}), "
              f"{e['shell_successes']}/{e['shell']} in the shell ({e['shell_lower_bound']:.3f}); "
              f"{e['evidence']} of {e['invocations']} invocations are evidence ({e['starts_in_target']} started "
              f"inside their target, {e['no_state_at_start']} without a state at the start; "
              f"{e['ends_in_loss']} ended with the ball lost)")
    lost = ev["lockon_losses"]
    print(f"  lost during the observer's lock-on (before any behaviour ran): {sum(lost.values())}"
          + (f" ({', '.join(f'{k}: {v}' for k, v in lost.items())})" if lost else ""))
    print(f"  route to the task goal: {res['route']}")
    for line in res["chain"]:
        print(f"  chain: {line}")
    for note in res["notes"]:
        print(f"  note: {note}")
    print(f"thresholds: {res['path']}  (the invocations are in the dataset's derived table 'invocations')")
    return 1 if res["chain_problems"] else 0


def cmd_info(args) -> int:
    from ingest.recording.reader import format_info, info_dict, read_info

    info = read_info(args.file)
    warning = info.warning()
    if warning:
        print(f"dpp info: warning: {info.path}: {warning}", file=sys.stderr)
    if args.json:
        _print_json(info_dict(info))
    else:
        print(format_info(info))
    return 0


def cmd_ingest(args) -> int:
    from ingest.ingest import expand_inputs, ingest

    topic_map = None
    if args.map:
        from ingest.ros2.topicmap import load_map, with_run_files

        topic_map = with_run_files(load_map(args.map), args.config, args.thresholds)
    elif args.config or args.thresholds:
        raise ConfigError("--config and --thresholds describe a ROS 2 rig's run and go with --map "
                          "(a dpp recording carries its own)")
    total = len(expand_inputs(args.paths, (".mcap", ".db3") if topic_map else (".mcap",))[0])
    if args.num_shards:
        total = len(range(args.shard_index or 0, total, args.num_shards))
    bar = _progress(total, args.quiet or args.json, "ingest", "file")
    try:
        summary = ingest(args.paths, args.out, workers=args.workers, executor=args.executor,
                         ray_address=args.ray_address, shard_index=args.shard_index, num_shards=args.num_shards,
                         progress=bar.update, topic_map=topic_map, compact=args.compact)
    finally:
        bar.close()
    if args.json:
        _print_json(summary.to_dict())
        return summary.exit_code
    for line in summary.lines():
        print(f"dpp ingest: {line}", file=sys.stderr)
    s = summary
    for r in s.relocations:
        print(f"dpp ingest: {r['path']}: relocated: run {r['run_id']} moved from {r['relocated_from']} "
              "(path updated)", file=sys.stderr)
    print(f"ingested {s.ingested}, partial {s.partial}, skipped {s.skipped}, "
          + (f"relocated {s.relocated}, " if s.relocated else "") + f"failed {len(s.failed)} of {s.files} "
          f"file(s): {s.messages} messages, {s.simulated_s:.1f} s of recordings in {s.wall_s:.1f} s "
          f"({s.workers} worker(s), {s.executor})")
    if s.compaction is not None:
        from ingest.compact import CompactSummary, describe_summary

        print(describe_summary(CompactSummary(**s.compaction)))
    print(f"dataset: {s.dataset}  (Parquet tables {s.dataset}/<table>/*.parquet; in Python: "
          f"ingest.dataset.Dataset({str(s.dataset)!r}))")
    return summary.exit_code


def cmd_compact(args) -> int:
    from ingest.compact import compact, describe_summary

    s = compact(args.dataset, block=not args.no_wait)
    if args.json:
        _print_json(s.to_dict())
    else:
        print(describe_summary(s))
    return 0


def _print_problems(command: str, problems) -> None:
    """The one-line messages of inputs that were salvaged or refused (read as ingest reads them)."""
    for line in problems:
        print(f"dpp {command}: {line}", file=sys.stderr)


def cmd_report(args) -> int:
    from reports.html import REPORT_STEPS, build_report
    from reports.source import open_source

    with open_source(args.dataset) as src:
        _print_problems("report", src.problems)
        bar = _progress(REPORT_STEPS, args.quiet or args.json, "report", "step")
        try:
            res = build_report(src, args.out, runs=args.runs, compare=args.compare or (), fit=args.fit,
                               max_traces=args.traces, max_table_rows=args.max_rows, title=args.title,
                               progress=bar.update)
        finally:
            bar.close()
        failed = src.failed
    code = 1 if failed else 0
    if args.json:
        _print_json(res.to_dict())
        return code
    print(f"report of {res.n_episodes} episodes: {len(res.figures)} figures in {len(res.sections)} sections "
          f"({res.size_bytes / 1e6:.1f} MB with its assets) in {res.build_s:.1f} s")
    for note in res.notes:
        print(f"  note: {note}")
    print(f"report: {res.index}  (open it in a browser; it works offline)")
    return code


def cmd_view(args) -> int:
    import os

    from reports.rerun_export import export_rrd, load_run_from_file, load_run_from_source
    from reports.source import DatasetSource, is_dataset

    ds = None
    if args.dataset:
        if not is_dataset(args.dataset):
            raise ConfigError(f"--dataset {args.dataset}: not a dpp dataset (no dataset.json)")
        ds = DatasetSource(args.dataset)
    if os.path.isfile(args.run):
        data = load_run_from_file(args.run, ds)
    elif ds is not None:
        data = load_run_from_source(ds, args.run)
    else:
        raise ConfigError(f"{args.run}: no such file; to view a run of a dataset give its run id and "
                          "--dataset DATASET")
    _print_problems("view", data.problems)
    try:
        res = export_rrd(data, args.out, episodes=args.episodes, frames=not args.no_frames, spawn=args.spawn)
    finally:
        if data.owner is not None:
            data.owner.close()
    if args.json:
        _print_json(res.to_dict())
        return 0
    n_rows = sum(res.rows.values())
    frames = ", ".join(f"{k} {v}" for k, v in res.frames.items()) or "none"
    print(f"run {res.run_id}, episodes {', '.join(map(str, res.episodes)) or 'none'}: {n_rows} rows on "
          f"{len(res.rows)} entities, frames {frames}; {res.size_bytes / 1e6:.1f} MB in {res.seconds:.1f} s")
    print(f"  time selection: {res.focus_reason}")
    for note in res.notes:
        print(f"  note: {note}")
    print(f"recording: {res.path}  (open it with the Rerun viewer: rerun {res.path}, or dpp view --spawn)")
    return 0


def _stage_progress(total: int, quiet: bool, desc: str):
    return _progress(total, quiet, desc, "run")


def _print_stage(name: str, s, as_json: bool) -> int:
    if as_json:
        _print_json(s.to_dict())
        return s.exit_code
    for line in s.lines():
        print(f"dpp {name}: {line}", file=sys.stderr)
    rate = ""
    if s.wall_s > 0 and s.simulated_s > 0:
        r = s.simulated_s / s.wall_s
        rate = f", {r:,.0f} s of recordings per s" if r >= 10 else f", {r:.2g} s of recordings per s"
        from dpp.firstrun import watch

        w = watch()
        if w is not None and w.seconds >= 1:
            rate += f" ({w.seconds:.0f} s of it compiling, first run only)"
    print(f"{name}: {s.done} run(s) done, {s.skipped} skipped (up to date), {len(s.failed)} failed of {s.runs}; "
          f"{s.episodes} episode(s), {s.frames} frame(s) searched in {s.wall_s:.1f} s{rate} "
          f"({s.workers} worker(s), {s.executor})")
    return s.exit_code


def cmd_estimate(args) -> int:
    from ingest.dataset import Dataset
    from ingest.stages.estimate import estimate_dataset

    n = len(args.runs) if args.runs else len(Dataset(args.dataset).run_ids)
    bar = _stage_progress(n, args.quiet or args.json, "estimate")
    try:
        s = estimate_dataset(args.dataset, args.runs, workers=args.workers, executor=args.executor,
                             ray_address=args.ray_address, force=args.force, progress=bar.update)
    finally:
        bar.close()
    code = _print_stage("estimate", s, args.json)
    if not args.json:
        print(f"tables: states, impacts_reestimated in {args.dataset}/derived  (in Python: "
              f"ingest.dataset.Dataset({args.dataset!r}).load('states'))")
    return code


def cmd_relabel(args) -> int:
    from ingest.dataset import Dataset
    from ingest.stages.relabel import relabel_dataset

    n = len(args.runs) if args.runs else len(Dataset(args.dataset).run_ids)
    bar = _stage_progress(n, args.quiet or args.json, "relabel")
    try:
        s = relabel_dataset(args.dataset, args.runs, thresholds_path=args.thresholds, workers=args.workers,
                            executor=args.executor, ray_address=args.ray_address, force=args.force,
                            progress=bar.update)
    finally:
        bar.close()
    code = _print_stage("relabel", s, args.json)
    if not args.json:
        print(f"tables: relabel, relabel_episodes in {args.dataset}/derived")
    return code


def cmd_export_ros2(args) -> int:
    import os

    from ingest.ros2.export import export_ros2

    src = args.run
    if not os.path.isfile(src):
        if not args.dataset:
            raise ConfigError(f"{src}: no such file; to export a run of a dataset give its run id and "
                              "--dataset DATASET")
        from ingest.dataset import Dataset
        from ingest.stages.runner import select_runs

        ds = Dataset(args.dataset)
        run_id = select_runs(ds, [src])[0]
        src = ds._run_entry(run_id)["path"]
    res = export_ros2(src, args.out, images=args.images, base_time_ns=args.base_time_ns,
                      compression=args.compression)
    if args.json:
        _print_json(res)
        return 0
    n = sum(res["messages"].values())
    print(f"exported {n} ROS 2 messages on {len(res['messages'])} topics ({res['duration_s']:.1f} s, images "
          f"{res['images']}) from {res['source']}")
    print(f"bag: {res['path']}  (ingest it back with: dpp ingest --map MAP.toml {res['path']} --out DATASET; "
          "the example map fixtures/ros2_map.toml names its topics)")
    return 0


def cmd_warmup(args) -> int:
    from dpp.warm import warm

    res = warm(quiet=args.quiet or args.json)
    if args.json:
        _print_json(res)
    return 0


def _executor_flags(p: argparse.ArgumentParser) -> None:
    """--executor and --ray-address, the same for every command that runs tasks in parallel."""
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")
    p.add_argument("--ray-address", help="Ray cluster address (default: a local Ray with --workers CPUs, "
                   "or RAY_ADDRESS; the nodes need dpp installed and the folders on a shared file system)")


def _simulator_flags(p: argparse.ArgumentParser) -> None:
    """The flags simulate and evaluate share: configuration, pokes, frames, workers, output."""
    p.add_argument("--config", help="TOML file overriding simulator parameters (see README)")
    p.add_argument("--pokes", type=float, help="random pokes per second (default 0: none)")
    p.add_argument("--no-frames", action="store_true", help="skip pixels: blobs are simulated from the "
                   "projected centroids (fast sweeps)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    _executor_flags(p)
    p.add_argument("--per-file", type=int, default=10, help="episodes per recording file (default 10)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    p = DppParser(prog="dpp", description="Dynamical pick-and-place toolkit: simulate the paddle "
                                "rig and record MCAP (simulate, info), ingest recordings into a Parquet dataset "
                                "(ingest), re-estimate and relabel offline (estimate, relabel), fit the thresholds "
                                "K1-K4 (fit), close the loop (evaluate) and report (report, view); warmup compiles "
                                "the numba kernels once after installing. Exit status: 0 "
                                "success, 1 a run-time failure, 2 a usage or configuration error.")
    from dpp import __version__
    p.add_argument("--version", action="version", version=f"dpp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate random throws and record them as MCAP files",
                       description="Simulate episodes (one random throw each) of the paddle rig under the "
                       "live controller and record them as MCAP files in --out. Prints outcomes, the success "
                       "rate with its 95 % Wilson interval and the median time to rest.")
    s.add_argument("--episodes", type=int, required=True, help="number of episodes (throws)")
    s.add_argument("--seed", type=int, required=True, help="batch seed; episode i uses rng([seed, i])")
    s.add_argument("--out", required=True, help="output folder (must not already hold recordings, "
                   "except with --resume)")
    s.add_argument("--resume", action="store_true", help="finish an interrupted run into the same --out with the "
                   "same arguments: its complete recordings are kept, the missing ones are simulated")
    s.add_argument("--thresholds", help="thresholds JSON for the controller (default: the hand-tuned "
                   "thresholds shipped with dpp, dpp/defaults/thresholds_hand_tuned.json)")
    s.add_argument("--probe", choices=("palm", "catch", "juggle"), help="probe experiment: start each episode "
                   "from a state drawn widely over (eta, phi, kappa) and run only this behaviour (the [probe] "
                   "config section sets the ranges and the episode length)")
    _simulator_flags(s)
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("evaluate", help="closed loop: the same throws under two thresholds files",
                       description="Simulate the same seeded random throws under --thresholds (A) and --vs (B), "
                       "record both into --out/A and --out/B, and compare: success rates with 95 % intervals, "
                       "time to rest, switches per episode, exact McNemar test of the paired outcomes and a "
                       "sign test of the paired times to rest. Writes --out/evaluation.json.")
    e.add_argument("--thresholds", required=True, help="thresholds JSON of arm A (e.g. a fitted file)")
    e.add_argument("--vs", required=True, help="thresholds JSON of arm B (e.g. the hand-tuned file)")
    e.add_argument("--episodes", type=int, required=True, help="paired throws")
    e.add_argument("--seed", type=int, default=0, help="seed of the throws (default 0)")
    e.add_argument("--out", required=True, help="output folder (must not already hold recordings)")
    _simulator_flags(e)
    e.set_defaults(func=cmd_evaluate)

    f = sub.add_parser("fit", help="fit K1-K4 from a dataset into a thresholds file",
                       description="Label every invocation of a behaviour in the dataset (probe and ordinary "
                       "runs, whatever their duration; a ball lost during the observer's lock-on is counted apart, "
                       "and invocations that start inside their target are not evidence) and fit K1 (largest palm "
                       "domain) and the catch box (K2, K3, K4) of largest volume whose invocations succeed with a "
                       "one-sided Wilson lower bound >= --target at --confidence, inside the domain, in its outer "
                       "shell and in each face of it. K1 and the box are chosen together: juggle hands the ball "
                       "to palm directly (bypassing catch) only when palm's evidence at juggle's goal energy "
                       "supports it; the output gives every prepares edge and says which behaviour is bypassed "
                       "or unreachable. Refuses with too little evidence, and refuses thresholds that break the "
                       "prepares chain (see --allow-broken-chain). Writes --out (loaded unchanged by the live "
                       "controller) with intervals, evidence, the chain, the dataset hash and the dpp version.")
    f.add_argument("dataset", help="a dataset made by dpp ingest")
    f.add_argument("--out", required=True, help="thresholds JSON to write")
    f.add_argument("--target", type=float, default=0.95, help="required success rate, in (0, 1) (default 0.95)")
    f.add_argument("--confidence", type=float, default=0.95, help="confidence of the lower bound, in (0.5, 1) "
                   "(default 0.95)")
    f.add_argument("--near-goal", type=float, default=0.05, help="catch must bring the ball within this many "
                   "metres of the goal, in (0, 1] (default 0.05)")
    f.add_argument("--bootstrap", type=int, default=100, help="resamples for the K intervals, 10-100000 "
                   "(default 100)")
    f.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resampling, >= 0 (default 0)")
    f.add_argument("--allow-broken-chain", action="store_true", help="write thresholds even when they break the "
                   "prepares chain (refused by default; exit status 1)")
    f.add_argument("--json", action="store_true", help="print one JSON object")
    f.add_argument("--quiet", action="store_true", help="no progress bar")
    f.set_defaults(func=cmd_fit)

    i = sub.add_parser("info", help="describe one recording",
                       description="Channels, schemas, message and sample counts, duration, metadata and the "
                       "episodes with their outcomes of one MCAP recording.")
    i.add_argument("file", help="an MCAP recording")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_info)

    g = sub.add_parser("ingest", help="ingest MCAP recordings into the Parquet dataset",
                       description="Read MCAP recordings (files, folders searched recursively for *.mcap, or "
                       "globs) into the Parquet dataset --out: one table folder per kind of sample (runs, "
                       "episodes, observer, modes, impacts, blobs, joints, paddle, frames index, calibrations, "
                       "camera_transforms; truth, truth_impacts, pokes for simulator runs; every table folder "
                       "exists, empty ones too) and a manifest of every input; dataset.json lists each table's "
                       "columns with dtype and unit. "
                       "Idempotent: files already ingested are skipped by content hash. Recording paths are "
                       "kept relative to the dataset, so a dataset moved together with its recordings still "
                       "reads its frames; ingesting recordings already in the dataset from a new place "
                       "relocates their runs (path updated, nothing re-extracted). Exit status 0 when "
                       "every file was fine, 1 when any file had an error, 2 for usage errors.")
    g.add_argument("paths", nargs="+", metavar="PATH", help="recordings: files, folders or glob patterns")
    g.add_argument("--out", required=True, help="dataset folder (created if missing)")
    g.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    _executor_flags(g)
    g.add_argument("--shard-index", type=int, help="this job's shard of the sorted file list (0-based)")
    g.add_argument("--num-shards", type=int, help="number of shards (array job size)")
    g.add_argument("--map", metavar="MAP.toml", help="the inputs are ROS 2 bags (rosbag2 MCAP files or bag "
                   "folders): read them with this topic map (README, 'ROS 2 bags'; example fixtures/ros2_map.toml)")
    g.add_argument("--config", help="with --map: the rig's configuration (simulator-format TOML), instead of the "
                   "map's run.config")
    g.add_argument("--thresholds", help="with --map: the thresholds file the rig ran, instead of the map's "
                   "run.thresholds")
    g.add_argument("--json", action="store_true", help="print one JSON object (files, ingested, skipped, "
                   "partial, failed: [{path, error}], ...)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.add_argument("--compact", action="store_true", help="compact the dataset afterwards (as dpp compact does; "
                   "skipped while another ingest session of the dataset still runs)")
    g.set_defaults(func=cmd_ingest)

    c = sub.add_parser("compact", help="merge the per-run Parquet files of a dataset into few large files",
                       description="Copy the rows of the runs kept in per-run files (<table>/<run_id>.parquet, as "
                       "dpp ingest writes them) into compacted files <table>/c-*.parquet: sorted by run_id, row "
                       "groups of whole runs with statistics, one file per table for a batch of 10,000 "
                       "recordings. Compacted files holding rows of runs that were since re-ingested are "
                       "rewritten. Safe to interrupt (kill -9 included: re-run it) and idempotent; readers "
                       "(ingest.dataset.Dataset, dpp report ...) see the same rows before and after. Waits for "
                       "ingest sessions of the dataset to end.")
    c.add_argument("dataset", help="dataset folder (made by dpp ingest)")
    c.add_argument("--no-wait", action="store_true", help="do nothing (exit 0) when an ingest session holds the "
                   "dataset, instead of waiting for it")
    c.add_argument("--json", action="store_true", help="print one JSON object (runs, tables, files_before, "
                   "files_after, bytes_before, bytes_after, wall_s, ...)")
    c.set_defaults(func=cmd_compact)

    r = sub.add_parser("report", help="HTML statistics report of a dataset",
                       description="Write a static HTML report (OUT/index.html, assets beside it, no network "
                       "needed) of a dataset or of MCAP recordings: overview with the success rate and its 95 % "
                       "interval, per-episode traces (ball height and modes, impacts), mode switches and the relabel "
                       "audit, observer and re-estimation error against truth, threshold fits with the prepares "
                       "graph, and the comparison of deployments. Sections whose tables are missing say so.")
    r.add_argument("dataset", nargs="+", help="a dataset made by dpp ingest (or MCAP files/folders, read directly)")
    r.add_argument("--out", required=True, help="output folder (index.html, summary.json, assets/)")
    r.add_argument("--runs", nargs="+", help="only these runs (run ids or unique prefixes)")
    r.add_argument("--compare", nargs="+", help="closed-loop results to compare (dpp evaluate's evaluation.json, "
                   "or dpp simulate --json summaries)")
    r.add_argument("--fit", help="a fitted thresholds file (dpp fit) for the threshold-fit section")
    r.add_argument("--traces", type=int, default=8, help="episodes drawn in full (default 8)")
    r.add_argument("--max-rows", type=int, default=1000, help="rows of the per-episode table (default 1000)")
    r.add_argument("--title", help="page title")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_report)

    v = sub.add_parser("view", help="Rerun recording (.rrd) of one run",
                       description="Write a Rerun recording of one run: ball trajectories (online, re-estimated, "
                       "truth), paddle pose, impacts, both cameras, mode and features on one timeline, with a "
                       "default blueprint laid out for auditing a switch. RUN_OR_FILE is an MCAP recording or a run "
                       "id (prefix) of --dataset.")
    v.add_argument("run", metavar="RUN_OR_FILE", help="an MCAP file, or a run id of --dataset")
    v.add_argument("--out", required=True, help="the .rrd file to write")
    v.add_argument("--dataset", help="dataset to take the run (and its re-estimated states, relabel) from")
    v.add_argument("--episodes", type=int, nargs="+", help="only these episodes")
    v.add_argument("--no-frames", action="store_true", help="leave the camera frames out")
    v.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the file")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    v.set_defaults(func=cmd_view)

    for name, fn, helptext, desc in (
            ("estimate", cmd_estimate, "re-estimate the ball states of a dataset's runs offline",
             "Find the ball again in every frame of both cameras (a whole-frame search, raw, PNG or JPEG "
             "frames; the blob channel for runs recorded without frames), triangulate with the recorded "
             "calibration, cut the track into flight and contact epochs at impacts (microphone events "
             "confirmed or rejected by the kinematics, impacts the microphone missed found from the track), "
             "fit each flight with the ballistic model (robust least squares with known gravity) and smooth "
             "contact epochs on the blade. Writes the derived tables states (one row per frame time) and "
             "impacts_reestimated, one part per run, with their provenance. Runs already up to date are "
             "skipped. A bad run gets one error line; the others are processed (exit status 1)."),
            ("relabel", cmd_relabel, "replay the switching rule on the re-estimated states",
             "Recompute eta, phi, kappa from the states table, replay the switching rule with the thresholds "
             "in force (recorded per mode sample) or --thresholds FILE, and write the derived tables relabel "
             "(one row per mode sample: online and relabelled mode, features, agreement and the cause of each "
             "disagreement: latency, observer_error, threshold_edge, observer_invalid, no_estimate) and "
             "relabel_episodes (per episode: agreement, causes, online and spurious switches).")):
        x = sub.add_parser(name, help=helptext, description=desc)
        x.add_argument("dataset", help="a dataset made by dpp ingest")
        x.add_argument("--runs", nargs="+", help="only these runs (run ids or unique prefixes)")
        if name == "relabel":
            x.add_argument("--thresholds", help="replay with this thresholds file instead of the recorded thresholds")
        x.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
        _executor_flags(x)
        x.add_argument("--force", action="store_true", help="recompute runs that are up to date")
        x.add_argument("--json", action="store_true", help="print one JSON object (runs, done, skipped, "
                       "failed: [{run_id, error}], episode_errors, episodes, frames, simulated_s, wall_s, results)")
        x.add_argument("--quiet", action="store_true", help="no progress bar")
        x.set_defaults(func=fn)

    x = sub.add_parser("export", help="write a dpp recording in another format (ros2: a rosbag2 bag)",
                       description="Export one dpp recording. 'dpp export ros2 RUN_OR_FILE --out BAG_DIR' writes a "
                       "rosbag2 bag (metadata.yaml + one MCAP file, profile ros2, CDR): sensor_msgs/Image (mono8) or "
                       "CompressedImage and CameraInfo per camera, sensor_msgs/JointState (measured on /joint_states, "
                       "reference on /dpp/joint_reference), tf2_msgs/TFMessage (camera extrinsics on /tf_static, the "
                       "paddle on /tf), and the dpp channels as dpp_msgs messages (observer, modes, control inputs, "
                       "blobs, microphone, episodes, truth) whose .msg definitions ship with dpp (ingest/ros2/msg).")
    xs = x.add_subparsers(dest="format", required=True, metavar="FORMAT")
    xr = xs.add_parser("ros2", help="a rosbag2 bag (MCAP storage)",
                       description="Write RUN_OR_FILE (a dpp MCAP recording, or a run id of --dataset) as the "
                       "rosbag2 bag folder --out (refused if it exists).")
    xr.add_argument("run", metavar="RUN_OR_FILE", help="a dpp MCAP recording, or a run id of --dataset")
    xr.add_argument("--out", required=True, help="the bag folder to create")
    xr.add_argument("--dataset", help="dataset to look the run id up in")
    xr.add_argument("--images", choices=("raw", "compressed"), default="raw",
                    help="raw: sensor_msgs/Image mono8 (default); compressed: sensor_msgs/CompressedImage with the "
                    "recording's JPEG/PNG bytes")
    xr.add_argument("--base-time-ns", type=int, default=0, help="added to every stamp and log time (e.g. a Unix "
                    "time in ns; default 0)")
    xr.add_argument("--compression", choices=("none", "zstd"), default="none", help="MCAP chunk compression")
    xr.add_argument("--json", action="store_true", help="print one JSON object")
    xr.set_defaults(func=cmd_export_ros2)

    w = sub.add_parser("warmup", help="compile and cache the numba kernels (first run after installing)",
                       description="Compile every numba kernel the commands use and cache it (beside the installed "
                       "sources, or in the per-user cache folder when they are read-only, or in NUMBA_CACHE_DIR), by "
                       "running the stages on a tiny batch in a temporary folder. Without it the first command "
                       "compiles what it needs (it says so). make setup runs it.")
    w.add_argument("--json", action="store_true", help="print one JSON object (kernels_compiled, compile_s, wall_s)")
    w.add_argument("--quiet", action="store_true", help="print nothing")
    w.set_defaults(func=cmd_warmup)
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
