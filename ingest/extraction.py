"""What one extraction produced, and the one scan loop both extractors run.

``Extraction`` is the per-file result of ``ingest.extract.extract`` (a dpp recording) and
``ingest.ros2.extract.extract_ros2`` (a ROS 2 bag read with a topic map); the committer
(``ingest.ingest``) turns it into a manifest entry.

``ScanPass`` is the pass over one MCAP file that both make: ``ingest.recording.scan.McapScan``
yields the file's records (checking every CRC and record, hashing the file on the way);
the pass hands each to the subclass's handler (``on_chunk``, ``on_message``, ...), stops at
the first undecodable message or the first damage (chunks are accepted whole, so what is
kept is an exact prefix of the recording's messages), hashes the rest of the file, gives
the run its id (``ingest.recording.identity.run_id``) and lets the subclass conclude. A
``ContractError`` (the file breaks its contract, or the map) fails the file: its
temporary files are removed and the error is the result's.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, ClassVar

from ingest.recording import identity
from ingest.recording.decoding import ContractError, Undecodable
from ingest.recording.scan import (AttachmentRec, ChannelRec, ChunkUnit, DataEnd, FooterRec, Header, McapScan,
                                   MessageUnit, MetadataRec, ScanError, SchemaRec, StatisticsRec, data_crc_problem,
                                   summary_crc_problem, unverified_warning)


@dataclasses.dataclass
class Extraction:
    """What one pass over one recording produced: status ("ingested", "partial" or
    "failed"), run_id, the file's SHA-256, per-channel message and sample counts beside
    what the recording declares, rows per table, the temporary files, errors and warnings
    (one line each, without the file name)."""

    path: str
    size_bytes: int
    mtime_ns: int
    sha256: str | None = None
    run_id: str | None = None
    status: str = "failed"  # "ingested" | "partial" | "failed"
    complete: bool = False  # the data section ended (the writer finished)
    messages_kept: int = 0
    simulated_s: float = 0.0  # s of log time covered by the kept messages
    channels: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    rows: dict[str, int] = dataclasses.field(default_factory=dict)
    files: dict[str, str] = dataclasses.field(default_factory=dict)  # table -> temp file, relative to out_dir
    errors: list[str] = dataclasses.field(default_factory=list)
    warnings: list[str] = dataclasses.field(default_factory=list)
    recording_schema_version: str | None = None
    stopped: str | None = None  # why the pass stopped early (truncation or damage), else None
    map_sha256: str | None = None  # ROS 2 bags (dpp ingest --map): the topic map's hash, part of the run_id
    # not a field: the ``ingest.rows.TableFiles`` whose writes may still run when the extraction
    # was asked to hand them over (``extract(..., hand_over_writes=True)``, in-process only);
    # ``ingest.filetask.settle`` waits for them
    pending_writes: ClassVar[Any] = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def classify_stop(res: Extraction, stop: ScanError | None, undecodable: str | None, data_ended: bool,
                  verified: str = " and verified") -> str | None:
    """Say in ``res`` why the pass ended early: a cut-off summary is a warning, a damaged
    summary an error (the data section being whole), a cut-off data section sets
    ``res.stopped``. Returns the damage (an undecodable message, or damage inside the data
    section) or None; ``res.stopped`` then says "damaged: ..."."""
    damaged = undecodable
    if damaged is None and stop is not None:
        where = f" at byte {stop.offset}" if stop.offset else ""
        if stop.kind == "truncated":
            if data_ended:  # the data section ended; only the summary (index) is cut off
                res.warnings.append(f"the summary section is cut off ({stop.reason}{where}); "
                                    "the data section is complete")
            else:
                res.stopped = f"truncated: {stop.reason}{where}"
        elif data_ended:
            res.errors.append(f"damaged summary section: {stop.reason}{where} "
                              f"(the data section is complete{verified})")
        else:
            damaged = f"{stop.reason}{where}"
    if damaged is not None:
        res.stopped = f"damaged: {damaged}"
    return damaged


class ScanPass:
    """One pass over one MCAP file (see the module docstring). Subclasses give the
    handlers of the records they use (each returns None, or an error line to stop the
    pass as undecodable), ``conclude`` and ``discard``; ``map_sha256`` joins the run_id."""

    map_sha256: str | None = None
    index_chunks = False  # McapScan(index_chunks=...): chunks of message records as arrays
    defer_chunk_crc = False  # McapScan(defer_chunk_crc=...): the handler calls scan.verify(unit) before keeping
    failures: tuple[type[BaseException], ...] = (ContractError,)  # exceptions that fail the file

    def __init__(self, path: str, out_dir: str, token: str, size: int, mtime_ns: int) -> None:
        self.path, self.out_dir, self.token = path, out_dir, token
        self.res = Extraction(path=path, size_bytes=size, mtime_ns=mtime_ns)
        self.scan: McapScan | None = None
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, Any] = {}  # channel id -> what the subclass knows of it
        self.stats: StatisticsRec | None = None
        self.profile: str | None = None
        self.data_ended = False  # the data section ended (DataEnd record read)
        self.data_end: DataEnd | None = None  # the data-end record (its CRC verdict)
        self.footer_rec: FooterRec | None = None  # the footer (the summary CRC's verdict)
        self.summary_crc_ok = True  # the summary section's CRC matched (or was 0)

    # -- handlers (overridden where a subclass uses the record) ---------------------------

    def on_chunk(self, unit: ChunkUnit) -> str | None:
        return None

    def on_message(self, unit: MessageUnit) -> str | None:
        return None

    def on_schema(self, rec: SchemaRec) -> None:
        self.schemas[rec.id] = rec

    def on_channel(self, rec: ChannelRec) -> None:
        return None

    def on_metadata(self, rec: MetadataRec) -> None:
        return None

    def on_header(self, rec: Header) -> None:
        self.profile = rec.profile

    def on_data_end(self, rec: DataEnd) -> None:
        self.data_ended = True
        self.data_end = rec

    def on_statistics(self, rec: StatisticsRec) -> None:
        self.stats = rec

    def on_footer(self, rec: FooterRec) -> None:
        self.footer_rec = rec
        self.summary_crc_ok = rec.summary_crc_ok

    def section_crc_errors(self) -> list[str]:
        """The error lines of the data and summary sections' CRCs (empty when both match or
        were not computed): the rows are kept, the file reports them (every extractor)."""
        found = [data_crc_problem(self.data_end) if self.data_end is not None else None,
                 summary_crc_problem(self.footer_rec) if self.footer_rec is not None else None]
        return [line for line in found if line is not None]

    def section_crc_warnings(self) -> list[str]:
        """A warning line when nothing in the data section carried a CRC (every extractor)."""
        line = unverified_warning(self.data_end) if self.data_end is not None else None
        return [] if line is None else [line]

    def on_attachment(self, rec: AttachmentRec) -> None:
        return None

    # -- the pass ---------------------------------------------------------------------------

    def conclude(self, stop: ScanError | None, undecodable: str | None) -> None:
        raise NotImplementedError

    def discard(self) -> None:
        """Remove the temporary files (after a failure)."""
        raise NotImplementedError

    def hashed(self) -> None:
        """Called once the file's hash is known (before ``conclude``)."""

    def run(self, f) -> Extraction:
        res = self.res
        scan = self.scan = McapScan(f, res.size_bytes, index_chunks=self.index_chunks,
                                    defer_chunk_crc=self.defer_chunk_crc)
        handlers = {ChunkUnit: self.on_chunk, MessageUnit: self.on_message, SchemaRec: self.on_schema,
                    ChannelRec: self.on_channel, MetadataRec: self.on_metadata, Header: self.on_header,
                    DataEnd: self.on_data_end, StatisticsRec: self.on_statistics, FooterRec: self.on_footer,
                    AttachmentRec: self.on_attachment}
        stop: ScanError | None = None
        undecodable: str | None = None
        try:
            try:
                for unit in scan:
                    undecodable = handlers[type(unit)](unit)
                    if undecodable is not None:
                        break
            except ScanError as exc:
                stop = exc
            self._hash()
            self.hashed()
            self.conclude(stop, undecodable)
        except self.failures as exc:
            self.fail(str(exc))
        except BaseException:
            self.discard()
            scan.close()
            raise
        return res

    def decode_chunk(self, unit: ChunkUnit, message: Callable[[tuple], None],
                     finish: Callable[[], None] | None = None) -> str | None:
        """Phase 1 of a chunk: ``message((channel id, log time, offset, size))`` for each
        message (raising Undecodable when one does not decode), the chunk's schema and
        channel records registered on the way, then ``finish()``. Returns None, or the
        error line of an undecodable message (the channels the chunk added are dropped
        again: nothing of it is kept)."""
        new = []
        channels = self.channels
        try:
            for rec in unit.records:
                if type(rec) is tuple:
                    message(rec)
                elif type(rec) is SchemaRec:
                    self.on_schema(rec)
                else:
                    if rec.id not in channels:
                        new.append(rec.id)
                    self.on_channel(rec)
            if finish is not None:
                finish()
        except Undecodable as exc:
            for cid in new:
                channels.pop(cid, None)
            return f"{exc} (chunk at byte {unit.offset})"
        return None

    def _hash(self) -> None:
        self.scan.drain()
        self.res.sha256 = self.scan.sha256_hex()
        self.res.run_id = identity.run_id(self.res.sha256, self.map_sha256)

    def fail(self, error: str) -> None:
        """The file fails with ``error``: nothing of it is kept (its hash still is)."""
        self.discard()
        res = self.res
        res.status = "failed"
        res.errors.append(error)
        res.rows = {}
        res.messages_kept = 0
        if self.scan is not None and res.sha256 is None:
            try:
                self._hash()
            except Exception:
                pass


def run_file(path: str, make: Callable[[int, int], ScanPass], refuse: str | None = None) -> Extraction:
    """Run the pass ``make(size_bytes, mtime_ns)`` over the file at ``path``; a file that
    cannot be read, or ``refuse`` (a reason not to read it), is a failed extraction."""
    try:
        st = os.stat(path)
    except OSError as exc:
        return Extraction(path=path, size_bytes=0, mtime_ns=0, errors=[f"cannot read the file ({exc.strerror})"])
    if refuse is not None:
        return Extraction(path=path, size_bytes=st.st_size, mtime_ns=st.st_mtime_ns, errors=[refuse])
    scan_pass = make(st.st_size, st.st_mtime_ns)
    try:
        f = open(path, "rb", buffering=1 << 16)  # large records bypass the buffer: one copy
    except OSError as exc:
        scan_pass.res.errors.append(f"cannot open the file ({exc.strerror})")
        return scan_pass.res
    with f:
        return scan_pass.run(f)


__all__ = ["ContractError", "Extraction", "ScanPass", "Undecodable", "classify_stop", "run_file"]
