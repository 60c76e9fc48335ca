"""``dpp estimate`` and ``dpp relabel``: the per-run offline stages over a dataset."""

from __future__ import annotations

import sys

from .common import executor_flags, json_flag, print_json, progress, quiet_flag, runs_flag, subcommand, workers_flag


def _run_count(args) -> int:
    """The runs the stage will go over: the --runs given, else every run of the dataset."""
    from ingest.dataset import Dataset

    return len(args.runs) if args.runs else len(Dataset(args.dataset).run_ids)


def _print_stage(name: str, s, as_json: bool) -> int:
    if as_json:
        print_json(s.to_dict())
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
    """Find the ball again in every frame of both cameras (a whole-frame search, raw, PNG or
    JPEG frames; the blob channel for runs recorded without frames), triangulate with the
    recorded calibration, cut the track into flight and contact epochs at impacts (microphone
    events confirmed or rejected by the kinematics, impacts the microphone missed found from the
    track), fit each flight with the ballistic model (robust least squares with known gravity)
    and smooth contact epochs on the blade. Writes the derived tables states (one row per frame
    time) and impacts_reestimated, one part per run, with their provenance. Runs already up to
    date are skipped. A bad run gets one error line; the others are processed (exit status 1)."""
    _prestart(args, "estimate")
    from ingest.stages.estimate import estimate_dataset

    bar = progress(_run_count(args), args.quiet or args.json, "estimate", "run")
    try:
        s = estimate_dataset(args.dataset, args.runs, workers=args.workers, executor=args.executor,
                             ray_address=args.ray_address, force=args.force, progress=bar.update)
    finally:
        bar.close()
    code = _print_stage("estimate", s, args.json)
    if not args.json:
        from ingest.stages.estimate import restitution_summary

        r = restitution_summary(args.dataset, args.runs)
        if r is not None:
            line = (f"restitution of the impact law: estimated from their own impacts in {r['estimated']} of "
                    f"{r['episodes']} episode(s) ({r['kept']} of {r['samples']} measured impacts kept)")
            if r["estimated"]:
                line += (f", median {r['median']:.3f} (10-90 %: {r['p10']:.3f}-{r['p90']:.3f}; median sigma "
                         f"{r['sigma_median']:.3f})")
            if "prior_only" in r:
                line += ("; the others keep their prior (no impact of theirs measured it: the run's estimate "
                         "pooled over its earlier episodes, the configured value in a run's first), "
                         + ", ".join(f"{x:.3f}" for x in r["prior_only"][:6])
                         + (f" ... ({len(r['prior_only'])} values)" if len(r["prior_only"]) > 6 else ""))
            print(line + "  (impacts_reestimated: restitution, restitution_sigma, restitution_sample*, "
                         "restitution_prior*)")
        print(f"tables: states, impacts_reestimated in {args.dataset}/derived  (in Python: "
              f"ingest.dataset.Dataset({args.dataset!r}).load('states'))")
    return code


def cmd_relabel(args) -> int:
    """Recompute eta, phi, kappa from the states table, replay the switching rule with the
    thresholds in force (recorded per mode sample) or --thresholds FILE, and write the derived
    tables relabel (one row per mode sample: online and relabelled mode, features, agreement and
    the cause of each disagreement: latency, observer_error, threshold_edge, observer_invalid,
    no_estimate) and relabel_episodes (per episode: agreement, causes, online and spurious
    switches)."""
    _prestart(args, "relabel")
    from ingest.stages.relabel import relabel_dataset

    bar = progress(_run_count(args), args.quiet or args.json, "relabel", "run")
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


def _add_stage(sub, name: str, fn, helptext: str) -> None:
    x = subcommand(sub, name, fn, helptext)
    x.add_argument("dataset", help="a dataset made by dpp ingest")
    runs_flag(x)
    if name == "relabel":
        x.add_argument("--thresholds", help="replay with this thresholds file instead of the recorded thresholds")
    workers_flag(x)
    executor_flags(x)
    x.add_argument("--force", action="store_true", help="recompute runs that are up to date")
    json_flag(x, "runs, done, skipped, failed: [{run_id, error}], episode_errors, episodes, frames, simulated_s, "
                 "wall_s, results")
    quiet_flag(x)


def add_estimate(sub) -> None:
    _add_stage(sub, "estimate", cmd_estimate, "re-estimate the ball states of a dataset's runs offline")


def add_relabel(sub) -> None:
    _add_stage(sub, "relabel", cmd_relabel, "replay the switching rule on the re-estimated states")


__all__ = ["add_estimate", "add_relabel", "cmd_estimate", "cmd_relabel"]


# the derived tables each stage writes (ingest.stages.estimate, ingest.stages.relabel), under the dataset's
# ingest.folder.DERIVED_DIR: named here so that _prestart needs no import of them
OUTPUTS = {"estimate": ("states", "impacts_reestimated"), "relabel": ("relabel", "relabel_episodes")}
DERIVED_DIR = "derived"


def _prestart(args, stage: str) -> None:
    """A local pool's forkserver started before this process imports the stage (its imports and
    kernels then load beside ours: ingest.executors.prestart), unless the runs may all be up to date:
    without --force, when each of the stage's derived tables has a part already (a listing, nothing
    read), no forkserver is started here; the stage then tests the runs itself and starts a pool only
    for one that is not up to date (ingest.stages.runner.run_stage)."""
    if not args.force and _has_parts(args.dataset, OUTPUTS[stage]):
        return
    from ingest.executors import prestart_for
    from ingest.preload import STAGES

    prestart_for(args.workers, args.executor, STAGES)


def _has_parts(dataset: str, tables: tuple[str, ...]) -> bool:
    """Whether every one of these derived tables of the dataset has a part file (False when it cannot be told)."""
    import os

    try:
        return all(any(n.endswith(".parquet") and not n.startswith(".")
                       for n in os.listdir(os.path.join(dataset, DERIVED_DIR, t))) for t in tables)
    except OSError:
        return False
