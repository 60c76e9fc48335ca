"""``dpp simulate`` and ``dpp evaluate``: simulated throws under the live controller, and
the closed loop comparing two thresholds files on the same throws."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from pipeline.errors import ConfigError

from .common import executor_flags, print_json, progress, quiet_flag, subcommand, workers_flag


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


def _read_thresholds(cfg, path: Path | None, text: str | None = None, name: str = "", chain: bool = True):
    """The thresholds file at ``path`` (or the packaged ``text`` called ``name``), read and
    parsed once for the whole command (a bad file is a usage error); a warning on stderr for
    every broken link of the prepares chain (the simulated controller still runs that order;
    probe runs use one behaviour and no chain; ``chain`` False: not checked, a deployment runs)."""
    from ingest.thresholds import ThresholdsFile, read_thresholds
    from pipeline.composition import switching_rule
    from pipeline.errors import ThresholdsError

    try:
        doc = read_thresholds(path) if path is not None else ThresholdsFile.from_text(text, name)
    except ThresholdsError as exc:
        raise ConfigError(str(exc)) from None
    if chain and not cfg.probe_behaviour:
        for problem in switching_rule(doc.thresholds, cfg.deployment, cfg.physics).problems:
            print(f"warning: {path or name}: thresholds break the prepares chain: {problem}", file=sys.stderr)
    return doc


def _read_deployment(cfg, path: str | None):
    """The deployment file at ``path`` (None: none), read and parsed once (a bad file is a
    usage error); a warning on stderr for every broken link of its backchained chain."""
    if not path:
        return None
    from ingest.deployment import read_deployment
    from pipeline.controller import deployment_law
    from pipeline.errors import DeploymentError

    try:
        doc = read_deployment(path)
        law = deployment_law(doc.spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    except DeploymentError as exc:
        raise ConfigError(str(exc)) from None
    for problem in law.rule.problems:
        print(f"warning: {path}: the deployment breaks the prepares chain: {problem}", file=sys.stderr)
    return doc


def cmd_simulate(args) -> int:
    """Simulate episodes (one random throw each) of the paddle rig under the live controller and
    record them as MCAP files in --out. Prints outcomes, the success rate with its 95 % Wilson
    interval and the median time to rest."""
    from ingest.stages.simulate import check_batch_args, simulate_batch

    check_batch_args(args.episodes, args.seed, args.workers, args.per_file)  # arguments before files
    cfg = _load_config(args.config, not args.no_frames, args.pokes)
    if args.probe:
        from pipeline.params import with_probe

        cfg = with_probe(cfg, args.probe)
    deployment = _read_deployment(cfg, args.deployment)
    if args.thresholds:
        doc = _read_thresholds(cfg, Path(args.thresholds), chain=deployment is None)
    else:  # the hand-tuned file shipped in the package
        from dpp.resources import HAND_TUNED, default_text

        doc = _read_thresholds(cfg, None, default_text(HAND_TUNED), HAND_TUNED, chain=deployment is None)
    bar = progress(args.episodes, args.quiet or args.json, "simulate")
    try:
        summary = simulate_batch(args.out, args.episodes, args.seed, cfg, doc, workers=args.workers,
                                 per_file=args.per_file, progress=bar.update, resume=args.resume,
                                 executor=args.executor, ray_address=args.ray_address, deployment=deployment)
    finally:
        bar.close()
    d = summary.to_dict()
    if args.json:
        print_json(d)
        return 0
    lo, hi = d["success_interval"]
    kind = f"probe episodes of {d['probe']}" if d["probe"] else "episodes"
    if deployment is not None:
        kind += f" under the deployment {args.deployment}"
    print(f"simulated {d['episodes']} {kind} ({d['simulated_s']:.1f} s simulated in {d['wall_s']:.1f} s wall, "
          f"throws '{d['throw_preset']}', frames {'on' if d['frames'] else 'off'})")
    for name, n in d["outcomes"].items():
        print(f"  {name:<13} {n}")
    for key, n in d.get("by_obstacle", {}).items():  # with a [workspace]: which box
        print(f"    {key.replace(':', ' on '):<30} {n}")
    print(f"success rate {d['success_rate']:.3f} (95 % interval {lo:.3f}-{hi:.3f}); "
          f"median time to rest {d['median_time_to_rest_s']:.2f} s")
    if d["probe"] and d["probe"] != "palm":
        # a probe runs one behaviour everywhere: only palm brings a ball to rest
        print(f"  (success here is the ball at rest at the goal, which {d['probe']} alone never does; "
              f"dpp fit scores its invocations by reaching the next behaviour's domain)")
    kept = f" ({d['resumed_files']} kept from the interrupted run)" if d.get("resumed_files") else ""
    print(f"recordings: {len(d['files'])} file(s){kept} in {d['out_dir']}  (inspect one: dpp info FILE)")
    return 0


def cmd_evaluate(args) -> int:
    """Simulate the same seeded random throws under --thresholds or --deployment (A) and --vs or
    --vs-deployment (B), record both
    into --out/A and --out/B, and compare: success rates with 95 % intervals, time to rest,
    switches per episode, exact McNemar test of the paired outcomes and a sign test of the
    paired times to rest. Writes --out/evaluation.json."""
    from ingest.stages.evaluate import evaluate
    from ingest.stages.simulate import check_batch_args

    check_batch_args(args.episodes, args.seed, args.workers, args.per_file)  # arguments before files
    cfg = _load_config(args.config, not args.no_frames, args.pokes)
    for th, dep, flags in ((args.thresholds, args.deployment, "--thresholds or --deployment"),
                           (args.vs, args.vs_deployment, "--vs or --vs-deployment")):
        if bool(th) == bool(dep):
            raise ConfigError(f"{flags}: expected exactly one (the controller of that arm), got "
                              f"{'both' if th else 'neither'}")
    deps = (_read_deployment(cfg, args.deployment), _read_deployment(cfg, args.vs_deployment))
    from dpp.resources import HAND_TUNED, default_text

    docs = [_read_thresholds(cfg, Path(p)) if p else _read_thresholds(cfg, None, default_text(HAND_TUNED), HAND_TUNED,
                                                                        chain=False)
            for p in (args.thresholds, args.vs)]
    bar = progress(2 * args.episodes, args.quiet or args.json, "evaluate")
    try:
        res = evaluate(docs[0], docs[1], args.out, args.episodes, args.seed, cfg, workers=args.workers,
                       per_file=args.per_file, progress=bar.update, executor=args.executor,
                       ray_address=args.ray_address, deployments=deps)
    finally:
        bar.close()
    if args.json:
        print_json(res)
        return 0
    print(f"closed loop: {res['episodes']} paired throws (seed {res['seed']}, pokes {res['pokes_rate_hz']}/s, "
          f"throws '{res['throw_preset']}', frames {'on' if res['frames'] else 'off'})")
    print(f"  {'':3s}{'success rate':>14s}{'95 % interval':>18s}{'median rest s':>15s}{'switches/ep':>13s}  controller")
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


def _simulator_flags(p: argparse.ArgumentParser) -> None:
    """The flags simulate and evaluate share: configuration, pokes, frames, workers, output."""
    p.add_argument("--config", help="TOML file overriding simulator parameters (see README)")
    p.add_argument("--pokes", type=float, help="random pokes per second (default 0: none)")
    p.add_argument("--no-frames", action="store_true", help="skip pixels: blobs are simulated from the "
                   "projected centroids (fast sweeps)")
    workers_flag(p, "worker processes")
    executor_flags(p)
    p.add_argument("--per-file", type=int, default=10, help="episodes per recording file (default 10)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    quiet_flag(p)


def add_simulate(sub) -> None:
    s = subcommand(sub, "simulate", cmd_simulate, "simulate random throws and record them as MCAP files")
    s.add_argument("--episodes", type=int, required=True, help="number of episodes (throws)")
    s.add_argument("--seed", type=int, required=True, help="batch seed; episode i uses rng([seed, i])")
    s.add_argument("--out", required=True, help="output folder (must not already hold recordings, "
                   "except with --resume)")
    s.add_argument("--resume", action="store_true", help="finish an interrupted run into the same --out with the "
                   "same arguments: its complete recordings are kept, the missing ones are simulated")
    s.add_argument("--thresholds", help="thresholds JSON for the controller (default: the hand-tuned "
                   "thresholds shipped with dpp, dpp/defaults/thresholds_hand_tuned.json)")
    s.add_argument("--deployment", help="deployment JSON of N behaviours the controller runs instead of the "
                   "thresholds' palm/catch/juggle (e.g. fixtures/deployment_safe.json; recorded in dpp.run, the "
                   "behaviour that ran on /controller/behaviour)")
    s.add_argument("--probe", choices=("palm", "catch", "juggle"), help="probe experiment: start each episode "
                   "from a state drawn widely over (eta, phi, kappa) and run only this behaviour (the [probe] "
                   "config section sets the ranges and the episode length)")
    _simulator_flags(s)


def add_evaluate(sub) -> None:
    e = subcommand(sub, "evaluate", cmd_evaluate, "closed loop: the same throws under two controllers "
                   "(thresholds or deployment files)")
    e.add_argument("--thresholds", help="thresholds JSON of arm A (e.g. a fitted file)")
    e.add_argument("--vs", help="thresholds JSON of arm B (e.g. the hand-tuned file)")
    e.add_argument("--deployment", help="deployment JSON of N behaviours for arm A, instead of --thresholds")
    e.add_argument("--vs-deployment", help="deployment JSON of N behaviours for arm B, instead of --vs")
    e.add_argument("--episodes", type=int, required=True, help="paired throws")
    e.add_argument("--seed", type=int, default=0, help="seed of the throws (default 0)")
    e.add_argument("--out", required=True, help="output folder (must not already hold recordings)")
    _simulator_flags(e)


__all__ = ["add_evaluate", "add_simulate", "cmd_evaluate", "cmd_simulate"]
