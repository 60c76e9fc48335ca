"""What a recording holds, as ``read_info`` describes it: the records and their text and
JSON forms (``dpp info``, ``dpp info --json``).

``RecordingInfo`` lists the channels (``ChannelInfo``: messages and samples), the
episodes (``EpisodeInfo``: start, end, outcome, time to rest), the time range, the MCAP
metadata records and, for a damaged or cut-off file, what went wrong (``Problem``: file
offset and reason) and what was lost. Times are integer ns of log time, durations in
s, sizes in bytes.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Iterable, NamedTuple

from ingest.recording import identity
from ingest.recording import channels as ch


class ChannelInfo(NamedTuple):
    topic: str
    schema_name: str
    message_count: int
    sample_count: int  # rows: samples for batch channels, messages otherwise


class EpisodeInfo(NamedTuple):
    episode: int
    start_t_ns: int | None  # ns, None if the start marker is missing
    end_t_ns: int | None  # ns, None if the episode never ended (or the file was cut)
    outcome: str | None  # a name of pipeline.outcomes.OUTCOMES; None without end
    time_to_rest_s: float  # s, NaN if none


class Problem(NamedTuple):
    """Where a recording stops being readable: ``offset`` the file offset in bytes (None
    for a count mismatch, which has no place) and ``reason`` what was found."""

    offset: int | None
    reason: str


@dataclasses.dataclass
class RecordingInfo:
    """What a recording holds. Times in ns of log time, ``duration_s`` in s, sizes in bytes.

    ``complete``: read to its footer with every CRC and record verified and the counts
    matching the file's statistics (``unverified`` says so when the file carries no CRC at
    all, which MCAP allows). ``damaged``: the first CRC or structure error, else
    None; ``truncated``: where a file cut off by a crash ends, else None; ``lost``: one
    line naming what was not read (None when nothing was lost). The counts, times and
    episodes are those of the chunks before the first problem. ``metadata``: MCAP
    metadata records, name -> {key: value} ("dpp.run", "dpp.counts", ...). ``sha256``: of
    the whole file (its first 16 hex digits are the dataset's run_id).
    """

    path: str
    size_bytes: int
    complete: bool
    channels: list[ChannelInfo]
    schemas: list[str]
    start_time_ns: int | None
    end_time_ns: int | None
    duration_s: float
    metadata: dict[str, dict[str, str]]
    episodes: list[EpisodeInfo]
    damaged: Problem | None = None
    truncated: Problem | None = None
    lost: str | None = None
    sha256: str = ""
    problems: list[str] = dataclasses.field(default_factory=list)
    unverified: str | None = None  # a file without any CRC (allowed by MCAP): what could not be verified

    @property
    def run_id(self) -> str:
        """The run_id ``dpp ingest`` gives this file (first 16 hex digits of its SHA-256)."""
        return identity.run_id(self.sha256)

    def warning(self) -> str | None:
        """One line saying what is wrong and what was lost, or None for a sound file."""
        if self.damaged is not None:
            at = f" at byte {self.damaged.offset}" if self.damaged.offset is not None else ""
            return f"damaged{at}: {self.damaged.reason}; {self.lost}"
        if self.truncated is not None:
            return f"incomplete (the writer did not finish: {self.truncated.reason}); {self.lost}"
        return None

    @property
    def message_count(self) -> int:
        return sum(c.message_count for c in self.channels)

    def channel(self, topic: str) -> ChannelInfo | None:
        """The entry of ``topic``, or None if the file has no such channel."""
        for c in self.channels:
            if c.topic == topic:
                return c
        return None


def episodes_from_markers(markers: Iterable[dict[str, Any]]) -> list[EpisodeInfo]:
    """The episodes of a recording from the scalars of its /episode markers, by number."""
    table: dict[int, EpisodeInfo] = {}
    for m in markers:
        e = table.get(m["episode"]) or EpisodeInfo(m["episode"], None, None, None, math.nan)
        if m["kind"] == ch.EPISODE_MARKER_START:
            e = e._replace(start_t_ns=m["t_ns"])
        elif m["kind"] == ch.EPISODE_MARKER_END:
            o = m["outcome"]
            e = e._replace(end_t_ns=m["t_ns"], time_to_rest_s=m["time_to_rest_s"],
                           outcome=ch.OUTCOME_NAMES[o] if o < len(ch.OUTCOME_NAMES) else f"unknown({o})")
        table[m["episode"]] = e
    return [table[k] for k in sorted(table)]


def info_dict(info: RecordingInfo) -> dict[str, Any]:
    """JSON-ready dict of a RecordingInfo (NaN becomes None)."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return {
        "path": info.path,
        "size_bytes": info.size_bytes,
        "sha256": info.sha256,
        "run_id": info.run_id,
        "complete": info.complete,
        "damaged": None if info.damaged is None else info.damaged._asdict(),
        "truncated": None if info.truncated is None else info.truncated._asdict(),
        "lost": info.lost,
        "problems": list(info.problems),
        "unverified": info.unverified,
        "start_time_ns": info.start_time_ns,
        "end_time_ns": info.end_time_ns,
        "duration_s": info.duration_s,
        "message_count": info.message_count,
        "schemas": list(info.schemas),
        "channels": [c._asdict() for c in info.channels],
        "metadata": {k: dict(v) for k, v in info.metadata.items()},
        "episodes": [{k: clean(v) for k, v in e._asdict().items()} for e in info.episodes],
    }


def _status(info: RecordingInfo) -> str:
    if info.complete:
        return "complete (every CRC verified)" if info.unverified is None else f"complete, but {info.unverified}"
    if info.damaged is not None:
        return f"DAMAGED at byte {info.damaged.offset}" if info.damaged.offset is not None else "DAMAGED"
    return "INCOMPLETE (salvaged up to the last complete chunk)"


def _header_lines(info: RecordingInfo) -> list[str]:
    """Path, size, state, problems, time range, run metadata and missing channels."""
    lines = [f"recording  {info.path}",
             f"size       {info.size_bytes / 1e6:.3f} MB, run_id {info.run_id}, " + _status(info)]
    if info.damaged is not None:
        lines.append(f"damaged    {info.damaged.reason}")
    if info.lost:
        lines.append(f"lost       {info.lost}")
    for p in info.problems:
        lines.append(f"contract   {p}")
    if info.start_time_ns is not None:
        lines.append(
            f"time       {info.start_time_ns / 1e9:.3f} s .. {info.end_time_ns / 1e9:.3f} s  (duration {info.duration_s:.3f} s)"
        )
    run = info.metadata.get(ch.METADATA_RUN)
    if run:
        keys = ("source", "seed", "software_version", "schema_version", "frame_encoding", "thresholds_sha256",
                "deployment_sha256", "created_by")
        lines.append("run        " + "  ".join(f"{k}={run[k][:16] if k.endswith('_sha256') else run[k]}"
                                             for k in keys if run.get(k)))
        if run.get("behaviour_names"):  # a deployment file's run (dpp simulate --deployment)
            lines.append("behaviours " + ", ".join(json.loads(run["behaviour_names"])[:-1])
                         + " (priority order; /controller/behaviour says which ran)")
    missing = [t for t in ch.REQUIRED_TOPICS if info.channel(t) is None]
    ros2 = bool(info.channels) and run is None and all("/msg/" in c.schema_name for c in info.channels)
    if ros2:  # ROS 2 message types on every channel: a rosbag2 bag, not a dpp recording
        lines.append("ros2 bag   not a dpp recording: ingest it with a topic map, dpp ingest --map MAP.toml "
                     "(README, 'ROS 2 bags')")
    elif missing:
        lines.append(f"missing    {', '.join(missing)}")
    return lines


def _channel_lines(info: RecordingInfo) -> list[str]:
    width = max([len(c.topic) for c in info.channels] + [5])
    swidth = max([len(c.schema_name) for c in info.channels] + [6])
    lines = [f"{'topic':<{width}}  {'schema':<{swidth}}  {'messages':>9}  {'samples':>9}"]
    for c in info.channels:
        lines.append(f"{c.topic:<{width}}  {c.schema_name:<{swidth}}  {c.message_count:>9}  {c.sample_count:>9}")
    lines.append(f"{'total':<{width}}  {'':<{swidth}}  {info.message_count:>9}  {sum(c.sample_count for c in info.channels):>9}")
    return lines


def _episode_lines(info: RecordingInfo, max_episodes: int) -> list[str]:
    outcomes: dict[str, int] = {}
    for e in info.episodes:
        key = e.outcome or "not ended"
        outcomes[key] = outcomes.get(key, 0) + 1
    lines = [f"episodes   {len(info.episodes)}" + (
        "  (" + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) + ")" if outcomes else "")]
    if info.episodes:
        lines.append(f"{'episode':>8}  {'start_s':>10}  {'end_s':>10}  {'outcome':<12}  {'time_to_rest_s':>14}")
        for e in info.episodes[:max_episodes]:
            start = "-" if e.start_t_ns is None else f"{e.start_t_ns / 1e9:.3f}"
            end = "-" if e.end_t_ns is None else f"{e.end_t_ns / 1e9:.3f}"
            ttr = "-" if not math.isfinite(e.time_to_rest_s) else f"{e.time_to_rest_s:.3f}"
            lines.append(f"{e.episode:>8}  {start:>10}  {end:>10}  {e.outcome or '-':<12}  {ttr:>14}")
        if len(info.episodes) > max_episodes:
            lines.append(f"... {len(info.episodes) - max_episodes} more")
    return lines


def format_info(info: RecordingInfo, max_episodes: int = 50) -> str:
    """A readable multi-line summary: header, channel table, episode table."""
    return "\n".join(_header_lines(info) + [""] + _channel_lines(info) + [""] + _episode_lines(info, max_episodes))
