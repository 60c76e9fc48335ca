"""Reconciliation of a dpp recording: what was read against what the recording declares.

After the pass (``ingest.extract``), the kept messages are checked against the recording
contract and against the recording's own accounts, and every disagreement fails the
file (``ContractError``) rather than giving a dataset that silently lacks rows:

- ``check_contract``: a dpp recording has the ``dpp.run`` metadata record and, when its
  data section is complete, every required channel (a ROS 2 bag is named as such);
- ``reconcile``: per channel, the messages read against the summary statistics and the
  samples read against the ``dpp.counts`` metadata (both only for a complete file with a
  sound summary); fills ``Extraction.channels``;
- ``check_rows``: the rows written per table against the samples read, and the episode
  markers read against those used;
- ``quality_warnings``: non-finite states, time going backwards, channels outside the
  contract, attachments (warnings, nothing dropped).
"""

from __future__ import annotations

from typing import Mapping

from ingest.extraction import ContractError, Extraction
from ingest.recording import channels as ch
from ingest.recording.scan import StatisticsRec
from ingest.tally import Tally


def check_contract(res: Extraction, seen: set[str], metadata: Mapping[str, Mapping[str, str]],
                   profile: str | None) -> None:
    """Raise ContractError unless the file is a dpp recording (``seen``: its topics)."""
    if ch.METADATA_RUN not in metadata and profile == "ros2":
        raise ContractError("a ROS 2 bag (MCAP profile 'ros2'), not a dpp recording: ingest it with a topic map, "
                            "dpp ingest --map MAP.toml (README, 'ROS 2 bags'; example fixtures/ros2_map.toml)")
    if ch.METADATA_RUN not in metadata:
        missing = [t for t in ch.REQUIRED_TOPICS if t not in seen]
        what = f"missing required channels {', '.join(missing)}" if missing else "it has the dpp channels"
        raise ContractError(f"not a dpp recording: no {ch.METADATA_RUN} metadata record; {what}")
    if res.complete:
        missing = [t for t in ch.REQUIRED_TOPICS if t not in seen]
        if missing:
            raise ContractError(f"not a dpp recording: missing required channels {', '.join(missing)}")
    if res.messages_kept == 0:
        raise ContractError("the recording holds no messages")


def _declared(res: Extraction, metadata: Mapping[str, Mapping[str, str]], stats: StatisticsRec | None,
              summary_crc_ok: bool, topic_of: Mapping[int, str]) -> tuple[dict | None, dict | None]:
    """(samples per topic that ``dpp.counts`` declares, messages per topic that the summary
    statistics declare); each None when the file does not give it as evidence."""
    counts = metadata.get(ch.METADATA_COUNTS) if res.complete else None
    samples: dict[str, int] | None = None
    if counts is not None:
        try:
            samples = {k: int(v) for k, v in counts.items()}
        except ValueError:
            raise ContractError(f"reconciliation: {ch.METADATA_COUNTS} holds a non-integer count") from None
    messages: dict[str, int] | None = None
    if stats is not None and res.complete and summary_crc_ok:  # a damaged summary is not evidence
        messages = {}
        for cid, n in stats.channel_message_counts.items():
            topic = topic_of.get(cid, f"channel id {cid}")
            messages[topic] = messages.get(topic, 0) + n
    return samples, messages


def reconcile(res: Extraction, tally: Tally, metadata: Mapping[str, Mapping[str, str]], stats: StatisticsRec | None,
              summary_crc_ok: bool, topic_of: Mapping[int, str], schema_of: Mapping[str, str],
              topic_table: Mapping[str, str]) -> None:
    """Fill ``res.channels`` (topic -> schema, messages, samples, declared counts, table)
    and raise ContractError when a count disagrees with the recording's declaration."""
    declared_samples, declared_msgs = _declared(res, metadata, stats, summary_crc_ok, topic_of)
    topics = sorted(set(tally.msg_count) | set(topic_of.values()) | set(declared_samples or {})
                    | set(declared_msgs or {}))
    mismatches = []
    for topic in topics:
        entry = {"schema": schema_of.get(topic, ""), "messages": tally.msg_count.get(topic, 0),
                 "samples": tally.samples.get(topic, 0), "declared_messages": None, "declared_samples": None,
                 "table": topic_table.get(topic)}
        if declared_msgs is not None:
            entry["declared_messages"] = declared_msgs.get(topic, 0)
            if entry["declared_messages"] != entry["messages"]:
                mismatches.append(f"{topic} {entry['messages']} messages read, the summary counts "
                                  f"{entry['declared_messages']}")
        if declared_samples is not None and topic in ch.CHANNELS:
            entry["declared_samples"] = declared_samples.get(topic, 0)
            if entry["declared_samples"] != entry["samples"]:
                mismatches.append(f"{topic} {entry['samples']} samples read, {ch.METADATA_COUNTS} says "
                                  f"{entry['declared_samples']}")
        res.channels[topic] = entry
    if mismatches:
        raise ContractError("reconciliation failed: " + "; ".join(mismatches))


def check_rows(res: Extraction, tally: Tally) -> None:
    """Raise ContractError when a table's rows are not its channels' samples, or an
    episode marker was read but not used (a repeated start or end)."""
    want: dict[str, int] = {}
    for entry in res.channels.values():
        table = entry["table"]
        if table and table != "episodes":
            want[table] = want.get(table, 0) + entry["samples"]
    for table, n in want.items():
        if res.rows.get(table, 0) != n:
            raise ContractError(f"reconciliation failed: table {table} has {res.rows.get(table, 0)} rows, "
                                f"the recording {n} samples")
    markers = res.channels.get(ch.EPISODE, {}).get("samples", 0)
    n_markers = sum((ep.start is not None) + (ep.end is not None) for ep in tally.episodes.values())
    if markers != n_markers:
        raise ContractError(f"reconciliation failed: {markers} episode markers read, {n_markers} used "
                            "(a repeated start or end marker)")


def quality_warnings(tally: Tally, attachments: int) -> list[str]:
    """The warnings about what was kept as it is (one line each)."""
    out = []
    for topic, n in sorted(tally.nonfinite.items()):
        out.append(f"{topic}: {n} samples with NaN/inf state values (kept, flagged finite=False)")
    for topic, (n, pair) in sorted(tally.backwards.items()):
        prev, t = pair
        out.append(f"{topic}: time goes backwards {n} time(s) (first: t_ns {t} after {prev})")
    for topic, n in sorted(tally.other.items()):
        if topic in ch.VISUAL_TOPICS:
            continue  # dpp's own drawing of data the dataset has otherwise (the workspace scene)
        out.append(f"{topic}: {n} messages on a channel outside the dpp contract (counted, not ingested)")
    if attachments:
        out.append(f"{attachments} attachment(s) (not ingested)")
    return out


__all__ = ["check_contract", "check_rows", "quality_warnings", "reconcile"]
