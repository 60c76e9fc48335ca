"""``dpp deploy``: automatic deployment, the set points and gains searched with the simulator in the loop."""

from __future__ import annotations

from pipeline.errors import ConfigError

from .common import executor_flags, json_flag, print_json, progress, quiet_flag, subcommand, workers_flag

DEPLOY_RANGES = {"trials": (1, 100_000), "throws": (1, 1_000_000), "seed": (0, 2**63 - 1), "workers": (1, 256),
                 "fit_probes": (0, 1_000_000)}


def cmd_deploy(args) -> int:
    """Search the set points and gains of --deployment's behaviours (pipeline.deploy.SEARCH:
    toss apex, pop speed and lead; place and palm gains and step, palm's follow-through; catch
    apex and gains; juggle apex) with optuna's TPE sampler (seeded with --seed), each candidate scored in closed loop
    on the same --throws default throws of --config (noisy sensing, no frames): the task's
    success (placed with a cup, else success at rest) first, then the median time to it. The
    base deployment is the first candidate. A fixed budget of --trials candidates; the study
    is kept in --out/study.journal, so re-running with the same --out resumes (only the
    missing trials run; a study resumes only with the settings it began with). Writes
    --out/candidates.parquet (every candidate: its parameters and score),
    --out/deployment.json (the best) and --out/importance.json. With --fit-probes N every
    candidate's bounded domains are first fitted from N probe episodes per behaviour (the
    same probes for every candidate, poked at the --config file's rate, not --pokes; target
    --fit-target; pipeline.deploy.fit_domains), so
    each is scored with domains fitted to its own laws; without, every candidate keeps the
    base deployment's domains. --objective time-to-goal maximises the mean of 1 - time to
    goal / timeout over the throws (a failure counts as the whole timeout) instead of
    success with the median time breaking ties. --executor ray runs each candidate's throws
    as Ray tasks (a local Ray with --workers CPUs, or --ray-address), with the same
    candidates as the local pool. --keys searches only the named keys."""
    from dpp.commands.simulate import _load_config
    from ingest.deployment import read_deployment
    from ingest.stages.deploy import deploy
    from pipeline.deploy import OBJECTIVES, DomainRefit

    for name, (lo, hi) in DEPLOY_RANGES.items():
        v = getattr(args, name)
        if not lo <= v <= hi:
            raise ConfigError(f"--{name.replace('_', '-')}: expected an integer from {lo} to {hi}, got {v}")
    if not 0.5 <= args.fit_target < 1.0:  # also refuses nan
        raise ConfigError(f"--fit-target: expected a success rate from 0.5 to below 1, got {args.fit_target}")
    if args.objective not in OBJECTIVES:
        raise ConfigError(f"--objective: expected one of {', '.join(OBJECTIVES)}, got {args.objective!r}")
    if args.ray_address and args.executor != "ray":
        raise ConfigError("--ray-address is only used with --executor ray")
    rig = _load_config(args.config, False, None)  # the probes are poked as the rig is configured, not at --pokes
    refit = DomainRefit(args.fit_probes, args.seed, args.fit_target, rig.pokes.rate_hz) if args.fit_probes else None
    cfg = _load_config(args.config, False, args.pokes)
    base = read_deployment(args.deployment).spec
    bar = progress(args.trials, args.quiet or args.json, "deploy", "trial")
    try:
        res = deploy(cfg, base, args.out, args.trials, args.throws, args.seed, args.workers, progress=bar.update,
                     refit=refit, objective=args.objective, executor=args.executor,
                     ray_address=args.ray_address,
                     keys=tuple(k.strip() for k in args.keys.split(",")) if args.keys is not None else None)
    finally:
        bar.close()
    if args.json:
        print_json(res.__dict__)
        return 0
    print(f"deploy: {res.trials} candidates in the study ({res.ran} run now, {res.wall_s:.1f} s), "
          f"{args.throws} throws each, seed {args.seed}, objective {args.objective}")
    print(f"  best: trial {res.best_trial}, success {100 * res.best_rate:.1f} %, median time to goal "
          f"{res.best_median_time_s:.2f} s (value {res.best_value:.4f})")
    print(f"  {res.out}/deployment.json, {res.out}/base_deployment.json, {res.out}/candidates.parquet, "
          f"{res.out}/importance.json, "
          f"{res.out}/study.journal")
    return 0


def add_deploy(sub) -> None:
    d = subcommand(sub, "deploy", cmd_deploy, "search a deployment's set points and gains (optuna, closed loop)")
    d.add_argument("--deployment", required=True, help="the base deployment file (its behaviours, domains and "
                   "the first candidate)")
    d.add_argument("--config", help="TOML file of the simulated rig (e.g. fixtures/workspace_cup.toml)")
    d.add_argument("--trials", type=int, required=True, help="the budget: candidates in the study in all")
    d.add_argument("--throws", type=int, default=100, help="default throws per candidate (default 100)")
    d.add_argument("--seed", type=int, default=0, help="seed of the sampler and of the throws (default 0)")
    d.add_argument("--pokes", type=float, help="random pokes per second (default: the config's)")
    d.add_argument("--keys", help="search only these comma-separated keys (e.g. palm.kp_radpm,palm.kd_radspm); "
                   "the rest keep the base's values (default: every key of pipeline.deploy.SEARCH)")
    d.add_argument("--out", required=True, help="output folder (its study.journal is resumed)")
    d.add_argument("--fit-probes", type=int, default=0, metavar="N", help="fit every candidate's domains from N "
                   "probe episodes per bounded behaviour before scoring it (default 0: the base's domains)")
    d.add_argument("--fit-target", type=float, default=0.9, help="target success of those fits (default 0.9)")
    d.add_argument("--objective", default="success-then-time", help="the value maximised: success-then-time "
                   "(default: success, the median time to goal breaking ties) or time-to-goal (the mean of 1 - "
                   "time to goal / timeout, a failure counting as the whole timeout)")
    workers_flag(d, "worker processes per candidate's throws")
    executor_flags(d)
    json_flag(d)
    quiet_flag(d)


__all__ = ["add_deploy", "cmd_deploy"]
