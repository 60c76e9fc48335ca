"""``dpp report`` (the HTML statistics report of a dataset or of recordings) and ``dpp view``
(a Rerun recording of one run)."""

from __future__ import annotations

import os

from pipeline.errors import ConfigError

from .common import json_flag, print_json, print_problems, progress, quiet_flag, runs_flag, subcommand


def cmd_report(args) -> int:
    """Write a static HTML report (OUT/index.html, assets beside it, no network needed) of a
    dataset or of MCAP recordings: overview with the success rate and its 95 % interval,
    per-episode traces (ball height and modes, impacts), mode switches and the relabel audit,
    observer and re-estimation error against truth, threshold fits with the prepares graph, and
    the comparison of deployments; with a cup in the workspace the place task (cup, toss arcs,
    landing points, failures by cause), and with --search the deployment search of dpp deploy
    (progress, best candidates against the base, parameter slices and importance). Sections
    whose tables are missing say so."""
    from reports.html import REPORT_STEPS, build_report
    from reports.source import open_source

    with open_source(args.dataset) as src:
        print_problems("report", src.problems)
        bar = progress(REPORT_STEPS, args.quiet or args.json, "report", "step")
        try:
            res = build_report(src, args.out, runs=args.runs, compare=args.compare or (), fit=args.fit,
                               search=args.search or (),
                               max_traces=args.traces, max_table_rows=args.max_rows, title=args.title,
                               progress=bar.update)
        finally:
            bar.close()
        failed = src.failed
    code = 1 if failed else 0
    if args.json:
        print_json(res.to_dict())
        return code
    print(f"report of {res.n_episodes} episodes: {len(res.figures)} figures in {len(res.sections)} sections "
          f"({res.size_bytes / 1e6:.1f} MB with its assets) in {res.build_s:.1f} s")
    for note in res.notes:
        print(f"  note: {note}")
    print(f"report: {res.index}  (open it in a browser; it works offline)")
    return code


def cmd_view(args) -> int:
    """Write a Rerun recording of one run: ball trajectories (online, re-estimated, truth),
    paddle pose, impacts, both cameras, mode and features on one timeline, with a default
    blueprint laid out for auditing a switch. RUN_OR_FILE is an MCAP recording or a run id
    (prefix) of --dataset."""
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
    print_problems("view", data.problems)
    try:
        res = export_rrd(data, args.out, episodes=args.episodes, frames=not args.no_frames, spawn=args.spawn)
    finally:
        if data.owner is not None:
            data.owner.close()
    if args.json:
        print_json(res.to_dict())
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


def add_report(sub) -> None:
    r = subcommand(sub, "report", cmd_report, "HTML statistics report of a dataset")
    r.add_argument("dataset", nargs="+", help="a dataset made by dpp ingest (or MCAP files/folders, read directly)")
    r.add_argument("--out", required=True, help="output folder (index.html, summary.json, assets/)")
    runs_flag(r)
    r.add_argument("--compare", nargs="+", help="closed-loop results to compare (dpp evaluate's evaluation.json, "
                   "or dpp simulate --json summaries)")
    r.add_argument("--fit", help="a fitted thresholds file (dpp fit) for the threshold-fit section")
    r.add_argument("--search", nargs="+", metavar="OUT", help="dpp deploy output folders (candidates.parquet, "
                   "deployment.json, importance.json) for the deployment-search section")
    r.add_argument("--traces", type=int, default=8, help="episodes drawn in full (default 8)")
    r.add_argument("--max-rows", type=int, default=1000, help="rows of the per-episode table (default 1000)")
    r.add_argument("--title", help="page title")
    json_flag(r)
    quiet_flag(r)


def add_view(sub) -> None:
    v = subcommand(sub, "view", cmd_view, "Rerun recording (.rrd) of one run")
    v.add_argument("run", metavar="RUN_OR_FILE", help="an MCAP file, or a run id of --dataset")
    v.add_argument("--out", required=True, help="the .rrd file to write")
    v.add_argument("--dataset", help="dataset to take the run (and its re-estimated states, relabel) from")
    v.add_argument("--episodes", type=int, nargs="+", help="only these episodes")
    v.add_argument("--no-frames", action="store_true", help="leave the camera frames out")
    v.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the file")
    json_flag(v)


__all__ = ["add_report", "add_view", "cmd_report", "cmd_view"]
