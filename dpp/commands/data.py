"""The commands on recordings and the dataset: ``dpp info`` (one recording), ``dpp ingest``
(recordings into the Parquet dataset), ``dpp compact`` (its per-run files merged) and
``dpp export ros2`` (a recording as a rosbag2 bag)."""

from __future__ import annotations

import os
import sys

from pipeline.errors import ConfigError

from .common import executor_flags, json_flag, print_json, progress, quiet_flag, subcommand, workers_flag


def cmd_info(args) -> int:
    """Channels, schemas, message and sample counts, duration, metadata and the episodes with
    their outcomes of one MCAP recording."""
    from ingest.recording.reader import format_info, info_dict, read_info

    info = read_info(args.file)
    warning = info.warning()
    if warning:
        print(f"dpp info: warning: {info.path}: {warning}", file=sys.stderr)
    if args.json:
        print_json(info_dict(info))
    else:
        print(format_info(info))
    return 0


def cmd_ingest(args) -> int:
    """Read MCAP recordings (files, folders searched recursively for *.mcap, or globs) into the
    Parquet dataset --out: one table folder per kind of sample (runs, episodes, observer, modes,
    impacts, blobs, joints, paddle, frames index, calibrations, camera_transforms; truth,
    truth_impacts, pokes for simulator runs; every table folder exists, empty ones too) and a
    manifest of every input; dataset.json lists each table's columns with dtype and unit.
    Idempotent: files already ingested are skipped by content hash. Recording paths are kept
    relative to the dataset, so a dataset moved together with its recordings still reads its
    frames; ingesting recordings already in the dataset from a new place relocates their runs
    (path updated, nothing re-extracted). Exit status 0 when every file was fine, 1 when any
    file had an error, 2 for usage errors."""
    from ingest.executors import prestart_for  # the pool's imports beside ours (ingest.executors.prestart)
    from ingest.preload import INGEST

    prestart_for(args.workers, args.executor, INGEST)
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
    bar = progress(total, args.quiet or args.json, "ingest", "file")
    try:
        summary = ingest(args.paths, args.out, workers=args.workers, executor=args.executor,
                         ray_address=args.ray_address, shard_index=args.shard_index, num_shards=args.num_shards,
                         progress=bar.update, topic_map=topic_map, compact=args.compact)
    finally:
        bar.close()
    if args.json:
        print_json(summary.to_dict())
        return summary.exit_code
    _print_ingest(summary)
    return summary.exit_code


def _print_ingest(s) -> None:
    for line in s.lines():
        print(f"dpp ingest: {line}", file=sys.stderr)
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


def cmd_compact(args) -> int:
    """Copy the rows of the runs kept in per-run files (<table>/<run_id>.parquet, as dpp ingest
    writes them) into compacted files <table>/c-*.parquet: sorted by run_id, row groups of whole
    runs with statistics, one file per table for a batch of 10,000 recordings. Compacted files
    holding rows of runs that were since re-ingested are rewritten. Safe to interrupt (kill -9
    included: re-run it) and idempotent; readers (ingest.dataset.Dataset, dpp report ...) see
    the same rows before and after. Waits for ingest sessions of the dataset to end."""
    from ingest.compact import compact, describe_summary

    s = compact(args.dataset, block=not args.no_wait)
    if args.json:
        print_json(s.to_dict())
    else:
        print(describe_summary(s))
    return 0


def cmd_export_ros2(args) -> int:
    """Write RUN_OR_FILE (a dpp MCAP recording, or a run id of --dataset) as the rosbag2 bag
    folder --out (refused if it exists)."""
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
        print_json(res)
        return 0
    n = sum(res["messages"].values())
    print(f"exported {n} ROS 2 messages on {len(res['messages'])} topics ({res['duration_s']:.1f} s, images "
          f"{res['images']}) from {res['source']}")
    print(f"bag: {res['path']}  (ingest it back with: dpp ingest --map MAP.toml {res['path']} --out DATASET; "
          "the example map fixtures/ros2_map.toml names its topics)")
    return 0


def add_info(sub) -> None:
    i = subcommand(sub, "info", cmd_info, "describe one recording")
    i.add_argument("file", help="an MCAP recording")
    json_flag(i)


def add_ingest(sub) -> None:
    g = subcommand(sub, "ingest", cmd_ingest, "ingest MCAP recordings into the Parquet dataset")
    g.add_argument("paths", nargs="+", metavar="PATH", help="recordings: files, folders or glob patterns")
    g.add_argument("--out", required=True, help="dataset folder (created if missing)")
    workers_flag(g)
    executor_flags(g)
    g.add_argument("--shard-index", type=int, help="this job's shard of the sorted file list (0-based)")
    g.add_argument("--num-shards", type=int, help="number of shards (array job size)")
    g.add_argument("--map", metavar="MAP.toml", help="the inputs are ROS 2 bags (rosbag2 MCAP files or bag "
                   "folders): read them with this topic map (README, 'ROS 2 bags'; example fixtures/ros2_map.toml)")
    g.add_argument("--config", help="with --map: the rig's configuration (simulator-format TOML), instead of the "
                   "map's run.config")
    g.add_argument("--thresholds", help="with --map: the thresholds file the rig ran, instead of the map's "
                   "run.thresholds")
    json_flag(g, "files, ingested, skipped, partial, failed: [{path, error}], ...")
    quiet_flag(g)
    g.add_argument("--compact", action="store_true", help="compact the dataset afterwards (as dpp compact does; "
                   "skipped while another ingest session of the dataset still runs)")


def add_compact(sub) -> None:
    c = subcommand(sub, "compact", cmd_compact, "merge the per-run Parquet files of a dataset into few large files")
    c.add_argument("dataset", help="dataset folder (made by dpp ingest)")
    c.add_argument("--no-wait", action="store_true", help="do nothing (exit 0) when an ingest session holds the "
                   "dataset, instead of waiting for it")
    json_flag(c, "runs, tables, files_before, files_after, bytes_before, bytes_after, wall_s, ...")


def add_export(sub) -> None:
    x = sub.add_parser("export", help="write a dpp recording in another format (ros2: a rosbag2 bag)",
                       description="Export one dpp recording. 'dpp export ros2 RUN_OR_FILE --out BAG_DIR' writes a "
                       "rosbag2 bag (metadata.yaml + one MCAP file, profile ros2, CDR): sensor_msgs/Image (mono8) or "
                       "CompressedImage and CameraInfo per camera, sensor_msgs/JointState (measured on /joint_states, "
                       "reference on /dpp/joint_reference), tf2_msgs/TFMessage (camera extrinsics on /tf_static, the "
                       "paddle on /tf), and the dpp channels as dpp_msgs messages (observer, modes, control inputs, "
                       "blobs, microphone, episodes, truth) whose .msg definitions ship with dpp (ingest/ros2/msg).")
    xs = x.add_subparsers(dest="format", required=True, metavar="FORMAT")
    xr = subcommand(xs, "ros2", cmd_export_ros2, "a rosbag2 bag (MCAP storage)")
    xr.add_argument("run", metavar="RUN_OR_FILE", help="a dpp MCAP recording, or a run id of --dataset")
    xr.add_argument("--out", required=True, help="the bag folder to create")
    xr.add_argument("--dataset", help="dataset to look the run id up in")
    xr.add_argument("--images", choices=("raw", "compressed"), default="raw",
                    help="raw: sensor_msgs/Image mono8 (default); compressed: sensor_msgs/CompressedImage with the "
                    "recording's JPEG/PNG bytes")
    xr.add_argument("--base-time-ns", type=int, default=0, help="added to every stamp and log time (e.g. a Unix "
                    "time in ns; default 0)")
    xr.add_argument("--compression", choices=("none", "zstd"), default="none", help="MCAP chunk compression")
    json_flag(xr)


__all__ = ["add_compact", "add_export", "add_info", "add_ingest", "cmd_compact", "cmd_export_ros2", "cmd_info",
           "cmd_ingest"]
