"""One dpp recording -> rows of the dataset tables, in one streaming pass (the per-file task).

``extract(path, out_dir, token)`` runs the scan loop of ``ingest.extraction.ScanPass`` over
the MCAP file (``ingest.recording.scan.McapScan``: every record checked, the file hashed
on the way). Its steps, each in its own module:

1. decoding (``ingest.recording.decoding``): each message of a contract channel decodes
   into numpy columns (batches), scalars, a pose or a protobuf message; frames are only
   indexed (where each payload lives, its format: ``ingest.recording.fastdecode``);
2. accepting (here): the rows are added to the buffers of their tables
   (``ingest.batches``), the counts to the ``ingest.tally.Tally`` (per topic, per
   episode, time order, non-finite states);
3. row writing (``ingest.batches``, ``ingest.rows``): a table is flushed to a Parquet row
   group of its temporary file ``<out_dir>/<table>/.<table>.<token>.parquet.tmp`` whenever
   it holds ``FLUSH_ROWS`` rows, so memory stays bounded whatever the recording length;
4. reconciliation (``ingest.reconcile``): the kept messages against the contract and the
   recording's own counts; any disagreement fails the file.

Chunks are the unit of acceptance: a chunk's rows are added only once every message in
it has decoded, so whatever stops the pass (the end of a truncated file, a CRC mismatch,
an undecodable message) leaves an exact prefix of the recording's messages per channel.
The caller (``ingest.ingest``) decides whether and under which final name the files
become visible. Returns an ``ingest.extraction.Extraction``.
"""

from __future__ import annotations

import json

import numpy as np

from ingest import reconcile
from ingest.batchaccept import EVENTS, accept_batches, one_message
from ingest.batches import FLUSH_ROWS, Buffers, runs_table
from ingest.chunkpath import ChunkPath
from ingest.extraction import Extraction, ScanPass, classify_stop, run_file
from ingest.indexing import BulkRows, episode_of, open_episode
from ingest.recording import channels as ch
from ingest.recording import crc, identity
from ingest.recording.decoding import (CAMERA_OF, K_CALIB, K_CAMERA_TF, K_EPISODE, K_FRAME, K_JOINT, K_PADDLE,
                                       Channel, ContractError, Decoded, Undecodable, decode, register)
from ingest.recording.fastdecode import paddle_poses
from ingest.recording.runmeta import RunMetadata
from ingest.recording.scan import (AttachmentRec, ChannelRec, ChunkIndex, ChunkUnit, DataEnd, FooterRec, MessageUnit,
                                   MetadataRec, ScanError)
from ingest.rows import TableFiles
from ingest.tally import Tally, episodes_table
from pipeline.errors import RecordingError

TOPIC_TABLE = {
    ch.OBSERVER_STATE: "observer", ch.TRUTH_STATE: "truth", ch.CONTROLLER_MODE: "modes",
    ch.CONTROL_INPUT: "control_inputs", ch.CONTROLLER_BEHAVIOUR: "behaviours",
    ch.LEFT_BLOBS: "blobs", ch.RIGHT_BLOBS: "blobs", ch.ROBOT_JOINTS: "joints",
    ch.MIC_IMPACTS: "impacts", ch.TRUTH_IMPACTS: "truth_impacts", ch.TRUTH_POKES: "pokes",
    ch.EPISODE: "episodes", ch.LEFT_IMAGE: "frames", ch.RIGHT_IMAGE: "frames", ch.ROBOT_PADDLE: "paddle",
    ch.LEFT_CALIBRATION: "calibrations", ch.RIGHT_CALIBRATION: "calibrations",
    ch.LEFT_TRANSFORM: "camera_transforms", ch.RIGHT_TRANSFORM: "camera_transforms",
}
"""The table each contract topic's samples go to."""

class _Extractor(ScanPass):
    index_chunks = True  # chunks of message records come as arrays (ingest.chunkpath)
    # a chunk's CRC computed on a helper thread while it is decoded, verified before it is kept: only with zlib's
    # CRC (~9 ms a file); ISA-L's takes ~2.6 ms, less than the hand-over costs (~5 ms CPU a file, 60 chunks)
    defer_chunk_crc = not crc.FAST

    def __init__(self, path: str, out_dir: str, token: str, size: int, mtime_ns: int,
                 hand_over_writes: bool = False) -> None:
        super().__init__(path, out_dir, token, size, mtime_ns)
        self.hand_over_writes = hand_over_writes  # see extract()
        self._early_sha: str | None = None
        self.channels: dict[int, Channel] = {}
        self.topic_of: dict[int, str] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.tally = Tally()
        self.files = TableFiles(out_dir, token, self.res)
        self.buffers = Buffers(self.files, self._run_id)
        self.bulk = BulkRows(self.tally, self.buffers, self.channels)
        self.chunk_path = ChunkPath(self, TOPIC_TABLE)
        self.run_meta: RunMetadata | None = None
        self.behaviour_names: tuple[str, ...] = ()  # dpp.run's, with a /controller/behaviour channel
        self.attachments = 0
        self.footer = False

    # -- records ------------------------------------------------------------------------------

    def on_channel(self, rec: ChannelRec) -> None:
        if rec.id in self.channels:
            return
        # the batches held pending were taken under the channels and names known so far: accept them first
        self.chunk_path.flush()
        schema = self.schemas.get(rec.schema_id)
        self.channels[rec.id] = register(rec.topic, schema.name if schema is not None else "", rec.message_encoding,
                                         rec.metadata)
        if rec.topic == ch.CONTROLLER_BEHAVIOUR:  # the behaviour names of the run's deployment, which it indexes
            text = self.run_meta.behaviour_names if self.run_meta is not None else ""
            if not text:
                raise ContractError(f"{ch.CONTROLLER_BEHAVIOUR} in a recording whose {ch.METADATA_RUN} has no "
                                    "behaviour_names (no deployment)")
            self.behaviour_names = tuple(json.loads(text))
        self.topic_of[rec.id] = rec.topic

    def on_metadata(self, rec: MetadataRec) -> None:
        self.chunk_path.flush()  # (see on_channel)
        self.metadata[rec.name] = rec.metadata
        if rec.name == ch.METADATA_RUN:
            version = rec.metadata.get("schema_version", "")
            self.res.recording_schema_version = version
            if version != ch.SCHEMA_VERSION:
                raise ContractError(f"unknown schema version {version!r} in the {ch.METADATA_RUN} metadata "
                                    f"(this dpp reads recording schema version {ch.SCHEMA_VERSION})")
            try:
                self.run_meta = RunMetadata.from_dict(rec.metadata)
            except RecordingError as exc:
                raise ContractError(f"invalid {ch.METADATA_RUN} metadata: {exc}") from None

    def on_data_end(self, rec: DataEnd) -> None:
        super().on_data_end(rec)
        self.res.complete = True

    def on_footer(self, rec: FooterRec) -> None:
        super().on_footer(rec)
        self.footer = True

    def on_attachment(self, rec: AttachmentRec) -> None:
        self.attachments += 1

    def on_message(self, unit: MessageUnit) -> str | None:
        """A message outside any chunk (message_offset: its file offset)."""
        self.chunk_path.flush()
        info = self.channels.get(unit.channel_id)
        if info is not None and info.kind == K_FRAME:
            self.bulk.frames(-1, np.array([unit.channel_id]), np.array([unit.log_time_ns]), np.array([0]),
                             np.array([len(unit.data)]), np.array([self.tally.current_episode], np.int64), unit.data,
                             message_offset=unit.offset)
            return None
        try:
            item = self._decode(unit.channel_id, unit.log_time_ns, unit.data, f"file byte {unit.offset}")
        except Undecodable as exc:
            return str(exc)
        self._accept(item)
        return None

    def _decode(self, cid: int, log_time: int, data, where: str) -> Decoded:
        info = self.channels.get(cid)
        if info is None:
            raise Undecodable(f"message on channel id {cid} before its channel record ({where})")
        item = decode(info, data, log_time)
        if info.topic == ch.CONTROLLER_BEHAVIOUR and item.cols["mode"].size \
                and int(item.cols["mode"].max()) >= len(self.behaviour_names):
            raise Undecodable(f"{info.topic}: behaviour index {int(item.cols['mode'].max())} beyond the run's "
                              f"{len(self.behaviour_names)} behaviour_names (dpp.run) ({where})")
        return item

    # -- accepting (phase 2: cannot fail) --------------------------------------------------------

    def _accept(self, item: Decoded) -> None:
        """Add one decoded message's rows."""
        kind, topic, value, cols, log_time = item
        tally = self.tally
        tally.time(log_time)
        if kind <= K_JOINT:
            accept_batches(tally, self.buffers, kind, TOPIC_TABLE[topic], [topic], np.zeros(1, np.int64),
                           np.array([log_time]), one_message(value, cols), self.behaviour_names)
            return
        if kind == K_PADDLE:  # a pose outside any chunk
            self.bulk.paddles(np.array([log_time]), np.array([tally.current_episode], np.int64),
                              np.array([value], np.float64))
            return
        tally.accepted(topic, 1, 1)
        t0 = tally.t0 or 0
        if kind <= K_EPISODE:
            e = int(value["episode"])
            t = int(value["t_ns"]) - t0
            if kind == K_EPISODE:
                tally.marker(e, t, value)
                tally.check_order(topic, t)
                return
            tally.check_order(topic, t)
            slot, fields = EVENTS[kind]
            tally.count(e, slot, 1)
            self.buffers.add(TOPIC_TABLE[topic], (e, t, *(value[f] for f in fields)), 1)
            return
        t = log_time - t0
        tally.check_order(topic, t)
        if kind == K_CALIB:
            m = value
            self.buffers.add("calibrations", (CAMERA_OF[topic], t, m.frame_id, m.width, m.height, m.distortion_model,
                                              list(m.D), list(m.K), list(m.R), list(m.P)), 1)
        elif kind == K_CAMERA_TF:
            m = value
            tr, q = m.translation, m.rotation
            self.buffers.add("camera_transforms", (CAMERA_OF[topic], t, m.parent_frame_id, m.child_frame_id,
                                                   tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w), 1)
        elif kind == K_FRAME:
            raise AssertionError("frames go through _frames")
        else:
            tally.other[topic] = tally.other.get(topic, 0) + 1

    # -- chunks, frames and paddle poses ------------------------------------------------------

    def on_chunk(self, unit: ChunkUnit) -> str | None:
        """Decode every message of a chunk, then (only if all decoded) accept their rows.
        Returns an error line if a message does not decode (nothing of the chunk is kept).
        A chunk of message records only (indexed as arrays) takes the fast path if it can."""
        if type(unit.records) is ChunkIndex:
            if self.chunk_path.take(unit):
                return None
            unit = unit._replace(records=unit.records.tuples())
        self.scan.verify(unit)  # a CRC mismatch before anything else of the chunk (a ScanError: the pass stops)
        self.chunk_path.flush()  # the batches of earlier chunks first: each table's rows stay in order
        data = unit.data
        decoded = []
        frames = []  # (channel id, log_time, payload offset, size) of frames: indexed, not decoded
        paddles = []  # the same for paddle poses: parsed together
        poses = []
        tally = self.tally
        marks = [(0, 0, tally.current_episode)]  # (frames, paddles, episode) where the open episode changes
        channels = self.channels
        episode = tally.current_episode  # provisional: markers are applied in phase 2
        t0_was_unset = tally.t0 is None
        where = f"chunk at byte {unit.offset}"

        def message(rec: tuple) -> None:
            nonlocal episode
            info = channels.get(rec[0])
            if info is not None:
                kind = info.kind
                if kind == K_FRAME:
                    frames.append(rec)
                    return
                if kind == K_PADDLE:
                    paddles.append(rec)
                    return
            cid, log_time, off, size = rec
            item = self._decode(cid, log_time, data[off:off + size], where)
            if item.kind == K_EPISODE:
                episode = open_episode(episode, item.value)
                marks.append((len(frames), len(paddles), episode))
            decoded.append(item)

        def parse_paddles() -> None:
            if paddles:
                poses.append(self._parse_paddles(*np.array(paddles, np.int64).T, data))

        error = self.decode_chunk(unit, message, parse_paddles)
        if error is not None:
            return error
        if t0_was_unset and unit.records:  # the recording starts with this chunk's first message
            first = next((r for r in unit.records if type(r) is tuple), None)
            if first is not None:
                tally.time(first[1])
        accept = self._accept
        for item in decoded:
            accept(item)
        if frames:
            self.bulk.frames(unit.offset, *np.array(frames, np.int64).T.copy(), episode_of(marks, 0, len(frames)), data)
        if paddles:
            self.bulk.paddles(np.array([r[1] for r in paddles], np.int64), episode_of(marks, 1, len(paddles)),
                              poses[0])
        return None

    def _parse_paddles(self, cids: np.ndarray, times: np.ndarray, offs: np.ndarray, sizes: np.ndarray,
                       data) -> np.ndarray:
        """(n, 7) translation (m) and rotation (x, y, z, w) of paddle-pose payloads; the
        recorder's exact layout is parsed in one vectorised pass, anything else by protobuf."""
        out, ok = paddle_poses(data, offs, sizes)
        for i in np.flatnonzero(~ok).tolist():
            off = int(offs[i])
            out[i] = self._decode(int(cids[i]), int(times[i]), data[off:off + int(sizes[i])], "").value
        return out

    # -- concluding ---------------------------------------------------------------------------

    def _run_id(self) -> str:
        """The run_id, needed for rows flushed before the pass ends (long recordings): then
        the file is hashed separately (a second read), and checked against the pass's hash."""
        if self.res.sha256 is not None:
            return identity.run_id(self.res.sha256)
        if self._early_sha is None:
            self._early_sha = identity.file_sha256(self.path)
        return identity.run_id(self._early_sha)

    def hashed(self) -> None:
        if self._early_sha is not None and self._early_sha != self.res.sha256:
            raise ContractError("the file changed while it was being ingested (its hash differs between two reads)")

    def discard(self) -> None:
        self.files.discard()

    def conclude(self, stop: ScanError | None, undecodable: str | None) -> None:
        self.chunk_path.flush()
        res, tally = self.res, self.tally
        res.messages_kept = sum(tally.msg_count.values())
        if tally.t0 is not None:
            res.simulated_s = (tally.t_max - tally.t_min) / 1e9
        if undecodable is not None:
            res.complete = False
        damaged = classify_stop(res, stop, undecodable, res.complete)
        if res.messages_kept == 0 and (damaged is not None or res.stopped is not None):
            # nothing to salvage: the first problem is the file's error
            raise ContractError(damaged if damaged is not None else
                                f"{res.stopped.removeprefix('truncated: ')}: no complete chunk to keep")
        reconcile.check_contract(res, set(self.topic_of.values()), self.metadata, self.profile)
        if damaged is not None:
            res.errors.append(f"{damaged}; kept the {res.messages_kept} messages before it")
        res.errors.extend(self.section_crc_errors())
        res.warnings.extend(self.section_crc_warnings())
        if res.complete and not self.footer and stop is None:
            res.warnings.append("no footer after the data section")
        schema_of: dict[str, str] = {}
        for info in self.channels.values():
            schema_of.setdefault(info.topic, info.schema_name)
        reconcile.reconcile(res, tally, self.metadata, self.stats, self.summary_crc_ok, self.topic_of, schema_of,
                            TOPIC_TABLE)
        res.status = "ingested" if res.complete else "partial"
        self._finish_tables()
        reconcile.check_rows(res, tally)
        res.warnings.extend(reconcile.quality_warnings(tally, self.attachments))
        if self.hand_over_writes and self.files.pending:  # the last step: nothing after it can fail the file
            res.pending_writes = self.files

    def _finish_tables(self) -> None:
        try:
            self.buffers.finish()
            episodes = self.tally.episodes
            if episodes:
                keys = sorted(episodes)
                self.files.write_whole("episodes", episodes_table(
                    self.res.run_id, [episodes[e] for e in keys], [self.tally.counts_of(e) for e in keys]))
            else:
                self.res.rows["episodes"] = 0
            self.files.write_whole("runs", runs_table(
                self.res, self.path, self.out_dir, self.metadata, self.run_meta, self.tally.t0, len(self.tally.episodes)))
        except BaseException:
            self.files.wait()  # every write ends before the files are used or removed
            raise
        if not self.hand_over_writes:
            self.files.finish()


def extract(path: str, out_dir: str, token: str, hand_over_writes: bool = False) -> Extraction:
    """Read the recording at ``path`` once and write its tables' rows to temporary files
    under ``out_dir`` (names contain ``token``). Never raises for a bad recording: the
    problem is in ``Extraction.errors`` (and ``status`` is "failed" when nothing is kept).

    ``hand_over_writes``: return without waiting for the whole-table Parquet writes still
    running on the writer threads (``ingest.rows``); they are then the result's
    ``pending_writes``, and the files are not whole until ``ingest.filetask.settle`` has
    waited for them (the committer does, before it fsyncs them). Only for a result that stays
    in this process: ``dpp ingest`` on one worker reads the next file meanwhile."""
    return run_file(path, lambda size, mtime_ns: _Extractor(path, out_dir, token, size, mtime_ns, hand_over_writes))


__all__ = ["Extraction", "FLUSH_ROWS", "TOPIC_TABLE", "extract"]
