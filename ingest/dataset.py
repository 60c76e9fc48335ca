"""The one way into a dpp dataset: list runs and episodes, load tables, read frames
lazily from the recordings, and write derived tables with their provenance.

::

    from ingest.dataset import Dataset
    ds = Dataset("demo-out/dataset")
    ds.runs()                                   # one row per recording (pandas)
    ds.episodes(runs=["963f8f5b03d180de"])      # outcome, time to rest, counts
    obs = ds.load("observer", episodes=[0, 1], t_range=(0, 2_000_000_000),
                  columns=["run_id", "episode", "t_ns", "x_m", "z_m"])
    img = ds.read_frame(run_id, "left", t_ns=obs.t_ns[0])   # (height, width) uint8
    for t_ns, img in ds.iter_frames(run_id, "right"): ...
    ds.write_derived("estimates", table, {"inputs": {...}, "parameters": {...}}, part=run_id)

Visibility: a dataset shows exactly the *committed* runs, those referenced by the latest
manifest entry of some input (see ingest.manifest); rows of a run being ingested, or of
a run replaced by a newer version of its file, are never returned, even while their
files exist. Tables, columns and units are described in ingest.tables; ``t_ns`` is int64
ns since the recording start. Derived tables live in ``derived/<name>/<part>.parquet``;
each file carries its provenance (inputs, parameters, dpp version, time) in the Parquet
key-value metadata ``dpp.provenance`` and is written atomically (temporary name, fsync,
rename), so a reader sees either the old or the new version of a part.

Errors raise ``DatasetError`` (a DppError) naming the dataset and the problem.
"""

from __future__ import annotations

import json
import os
import re
import time
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
import pyarrow.parquet as pq
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from dpp import __version__
from ingest import manifest as mf
from ingest import tables as tb
from ingest.recording.frames import decode_frame
from ingest.recording.scan import ScanError, read_chunk_data
from pipeline.errors import DppError, RecordingError

DATASET_FILE = "dataset.json"
DERIVED_DIR = "derived"
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


class DatasetError(DppError):
    """A dataset cannot be opened or read as asked."""


def _as(table: pa.Table, as_: str):
    if as_ == "arrow":
        return table
    if as_ == "pandas":
        return table.to_pandas()
    raise DatasetError(f"as_: expected 'pandas' or 'arrow', got {as_!r}")


def _listify(value, what: str) -> list | None:
    if value is None:
        return None
    if isinstance(value, (str, int, np.integer, tuple)):
        return [value]
    try:
        return list(value)
    except TypeError:
        raise DatasetError(f"{what}: expected a value or a list of values, got {type(value).__name__}") from None


class Dataset:
    """A dpp dataset folder (made by ``dpp ingest``). Cheap to open: it reads the manifest
    once; call ``refresh()`` to see runs committed since."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.path.abspath(os.fspath(path))
        info_path = os.path.join(self.path, DATASET_FILE)
        try:
            with open(info_path, encoding="utf-8") as f:
                self.info = json.load(f)
        except FileNotFoundError:
            raise DatasetError(f"{self.path}: not a dpp dataset (no {DATASET_FILE}; make one with dpp ingest)") from None
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{info_path}: unreadable ({exc})") from None
        version = str(self.info.get("schema_version"))
        if self.info.get("format") != "dpp-dataset" or version != tb.SCHEMA_VERSION:
            raise DatasetError(f"{self.path}: dataset schema version {version!r}; this dpp reads {tb.SCHEMA_VERSION}")
        self.schema_version = version
        self._frame_cache: dict[tuple[str, str], dict[str, np.ndarray]] = {}
        self._chunk_cache: tuple[tuple[str, int], bytes] | None = None
        self.refresh()

    def __repr__(self) -> str:
        return f"Dataset({self.path!r}: {len(self._state.active)} runs)"

    # -- runs and the manifest ------------------------------------------------------------

    def refresh(self) -> None:
        """Re-read the manifest (runs committed by an ingest running meanwhile appear)."""
        self._state = mf.load_state(self.path)
        self._compacted: dict[str, set[str]] | None = None
        self._rank: dict[str, int] | None = None
        self._frame_cache.clear()

    @property
    def run_ids(self) -> list[str]:
        """The committed runs, ordered by the path of their recording."""
        st = self._state
        return sorted(st.active, key=lambda r: (st.ingest_entry[r]["path"], r))

    def manifest(self, as_: str = "pandas"):
        """The latest manifest entry of every input (path, status, run_id, sha256, counts,
        errors ...; nested fields as JSON text), sorted by path."""
        return _as(mf.latest_table(self._state), as_)

    def runs(self, as_: str = "pandas", columns: Sequence[str] | None = None):
        """The runs table: one row per committed recording, ordered by path."""
        return self.load("runs", columns=columns, as_=as_)

    def episodes(self, runs: str | Iterable[str] | None = None, as_: str = "pandas",
                 columns: Sequence[str] | None = None):
        """The episodes table (outcome, time to rest, counts), ordered by run and episode."""
        return self.load("episodes", runs=runs, columns=columns, as_=as_)

    def tables(self) -> list[str]:
        """Names of the ingest tables, then the derived tables present."""
        return list(tb.TABLES) + self.derived_tables()

    def derived_tables(self) -> list[str]:
        d = os.path.join(self.path, DERIVED_DIR)
        if not os.path.isdir(d):
            return []
        return sorted(n for n in os.listdir(d) if _NAME.match(n) and os.path.isdir(os.path.join(d, n)))

    def _check_runs(self, runs) -> list[str]:
        wanted = _listify(runs, "runs")
        if wanted is None:
            return self.run_ids
        unknown = [r for r in wanted if r not in self._state.active]
        if unknown:
            raise DatasetError(f"{self.path}: unknown run(s) {', '.join(map(str, unknown))} "
                               f"({len(self._state.active)} committed runs)")
        order = {r: i for i, r in enumerate(self.run_ids)}
        return sorted(dict.fromkeys(wanted), key=order.__getitem__)

    def files(self, table: str, runs: str | Iterable[str] | None = None) -> list[str]:
        """Paths of the Parquet files holding the visible rows of an ingest ``table``
        (optionally of some runs only), in run order, each once. A compacted file
        (``c-*.parquet``, see ingest.compact) holds rows of many runs, possibly of runs
        that are no longer visible: read tables with ``load``, which selects the rows."""
        return [p for p, _runs, _whole in self._file_groups(table, runs)]

    def _file_groups(self, table: str, runs) -> list[tuple[str, list[str], bool]]:
        """[(path, the chosen runs whose rows it holds, whether those are all the rows it
        holds)] for an ingest ``table``, in run order. A file missing because a compaction
        or re-ingest replaced it since this Dataset read the manifest: the manifest is read
        again once."""
        if table not in tb.TABLES:
            raise DatasetError(f"{self.path}: unknown table {table!r}; ingest tables are {', '.join(tb.TABLES)}"
                               + (f"; derived: {', '.join(self.derived_tables())}" if self.derived_tables() else ""))
        for attempt in (0, 1):
            try:
                return self._groups_once(table, runs)
            except DatasetError:
                if attempt:
                    raise
                self.refresh()
        raise AssertionError("unreachable")

    def _groups_once(self, table: str, runs) -> list[tuple[str, list[str], bool]]:
        groups: dict[str, tuple[str, list[str]]] = {}
        for run_id in self._check_runs(runs):
            e = self._state.ingest_entry[run_id]
            rel = (e.get("files") or {}).get(table)
            if rel is None:
                continue  # no rows of this table in this run
            if rel in groups:
                groups[rel][1].append(run_id)
                continue
            p = os.path.join(self.path, rel)
            if not os.path.exists(p):  # committed but not yet renamed: read the temporary file
                tmp = (e.get("temps") or {}).get(table)
                if tmp and os.path.exists(os.path.join(self.path, tmp)):
                    p = os.path.join(self.path, tmp)
                else:
                    raise DatasetError(f"{self.path}: file {rel} of run {run_id} is missing "
                                       "(re-run dpp ingest to repair)")
            groups[rel] = (p, [run_id])
        out = []
        for rel, (p, chosen) in groups.items():
            whole = not mf.compacted_name(rel) or set(chosen) == self._contents().get(rel, set())
            out.append((p, chosen, whole))
        return out

    def _contents(self) -> dict[str, set[str]]:
        """Compacted file -> the runs it holds (from the manifest; cached until refresh)."""
        if self._compacted is None:
            from ingest.compact import compacted_contents

            self._compacted = compacted_contents(self._state)
        return self._compacted

    # -- tables -----------------------------------------------------------------------------

    def load(self, table: str, runs: str | Iterable[str] | None = None,
             episodes: int | Iterable[int] | Iterable[tuple[str, int]] | None = None,
             t_range: tuple[int | None, int | None] | None = None, columns: Sequence[str] | None = None,
             filter: pc.Expression | None = None, as_: str = "pandas"):
        """Rows of ``table`` (an ingest or a derived table) as a pandas DataFrame
        (``as_="pandas"``) or a pyarrow Table (``as_="arrow"``).

        ``runs``: run_id or list of run_ids (default: every committed run).
        ``episodes``: episode numbers (in every selected run) or (run_id, episode) pairs.
        ``t_range``: (t0_ns, t1_ns), half-open on ``t_ns`` (ns since the recording start);
        either end may be None. ``columns``: a subset of columns. ``filter``: any further
        pyarrow.compute expression. Rows come in run order, then recording order.
        """
        pairs = None
        eps = _listify(episodes, "episodes")
        if eps is not None and eps and isinstance(eps[0], tuple):
            pairs = {}
            for item in eps:
                if len(item) != 2:
                    raise DatasetError(f"episodes: expected (run_id, episode) pairs, got {item!r}")
                pairs.setdefault(item[0], set()).add(int(item[1]))
            runs = sorted(pairs) if runs is None else [r for r in _listify(runs, "runs") if r in pairs]
            eps = None
        groups = None
        if table in tb.TABLES:
            schema = tb.schema(table)
            groups = self._file_groups(table, runs)
            paths = [p for p, _r, _w in groups]
        else:
            schema, paths = self._derived_files(table)
            if runs is not None or pairs is not None:
                if "run_id" not in schema.names:
                    raise DatasetError(f"derived table {table!r} has no run_id column: cannot select runs")
                paths = self._parts_of(paths, self._check_runs(runs))
        names = schema.names
        expr = filter
        def conj(e):
            return e if expr is None else expr & e
        if table not in tb.TABLES and "run_id" in names:
            chosen = self._check_runs(runs)
            expr = conj(pc.field("run_id").isin(chosen))
        if eps is not None:
            if "episode" not in names:
                raise DatasetError(f"table {table!r} has no episode column")
            expr = conj(pc.field("episode").isin([int(e) for e in eps]))
        if pairs is not None:
            if "episode" not in names:
                raise DatasetError(f"table {table!r} has no episode column")
            parts = [(pc.field("run_id") == r) & pc.field("episode").isin(sorted(es)) for r, es in pairs.items()]
            any_pair = parts[0]
            for p in parts[1:]:
                any_pair = any_pair | p
            expr = conj(any_pair)
        if t_range is not None:
            t_col = "t_ns" if "t_ns" in names else ("start_t_ns" if "start_t_ns" in names else None)
            if t_col is None:
                raise DatasetError(f"table {table!r} has no t_ns column for t_range")
            t0, t1 = t_range
            if t0 is not None:
                expr = conj(pc.field(t_col) >= int(t0))
            if t1 is not None:
                expr = conj(pc.field(t_col) < int(t1))
        if columns is not None:
            unknown = [c for c in columns if c not in names]
            if unknown:
                raise DatasetError(f"table {table!r} has no column(s) {unknown}; columns are {names}")
            columns = list(columns)
        if not paths:
            out = schema.empty_table()
            out = out.select(columns) if columns is not None else out
            return _as(out, as_)
        if groups is None or all(whole and len(chosen) == 1 for _p, chosen, whole in groups):
            data = pads.dataset(paths, schema=schema, format="parquet")  # one file per run: in run order
            out = data.to_table(columns=columns, filter=expr)
            return _as(out, as_)
        return _as(self._load_compacted(schema, groups, columns, expr), as_)

    def _load_compacted(self, schema: pa.Schema, groups, columns, expr) -> pa.Table:
        """Rows from files some of which hold many runs (compacted): a file read whole when
        all its runs are chosen, else with a run_id filter (a range and a set, so pyarrow
        skips the other runs' row groups by their statistics); then put in run order."""
        cols = None if columns is None else list(columns) + ([] if "run_id" in columns else ["run_id"])
        whole = [p for p, _chosen, w in groups if w]
        pieces = []
        if whole:
            pieces.append(pads.dataset(whole, schema=schema, format="parquet").to_table(columns=cols, filter=expr))
        for p, chosen, w in groups:
            if w:
                continue
            if len(chosen) == 1:
                sel = pc.field("run_id") == chosen[0]
            else:
                sel = ((pc.field("run_id") >= min(chosen)) & (pc.field("run_id") <= max(chosen))
                       & pc.field("run_id").isin(chosen))
            pieces.append(pads.dataset([p], schema=schema, format="parquet").to_table(
                columns=cols, filter=sel if expr is None else expr & sel))
        out = pa.concat_tables(pieces) if len(pieces) > 1 else pieces[0]
        order = [r for _p, chosen, _w in groups for r in chosen]
        if len(order) > 1 and out.num_rows:
            pos = pc.index_in(out.column("run_id"), value_set=pa.array(sorted(order, key=self._run_rank().__getitem__)))
            pos = pos.to_numpy(zero_copy_only=False) if isinstance(pos, pa.ChunkedArray) else pos.to_numpy()
            if np.any(pos[1:] < pos[:-1]):
                out = out.take(np.argsort(pos, kind="stable"))
        if columns is not None:
            out = out.select(list(columns))
        return out

    def _run_rank(self) -> dict[str, int]:
        if self._rank is None:
            self._rank = {r: i for i, r in enumerate(self.run_ids)}
        return self._rank

    # -- frames -----------------------------------------------------------------------------

    def _run_entry(self, run_id: str) -> dict:
        if run_id not in self._state.active:
            raise DatasetError(f"{self.path}: unknown run {run_id!r}")
        return self._state.ingest_entry[run_id]

    def _frames_of(self, run_id: str, camera: str) -> dict[str, np.ndarray]:
        key = (run_id, camera)
        idx = self._frame_cache.get(key)
        if idx is None:
            t = self.load("frames", runs=run_id, filter=pc.field("camera") == camera, as_="arrow",
                          columns=["t_ns", "frame_index", "encoding", "chunk_offset", "message_offset", "size_bytes"])
            idx = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
            order = np.argsort(idx["frame_index"], kind="stable")
            idx = {c: v[order] for c, v in idx.items()}
            if len(self._frame_cache) > 64:
                self._frame_cache.clear()
            self._frame_cache[key] = idx
        return idx

    def frame_index(self, run_id: str, camera: str, as_: str = "pandas"):
        """The frame index of one camera of one run (t_ns, frame_index, where it lives)."""
        return self.load("frames", runs=run_id, filter=pc.field("camera") == camera, as_=as_)

    def calibration(self, run_id: str, camera: str) -> dict[str, Any]:
        """The camera's calibration row as a dict (width_px, height_px, K_px, P_px, ...)."""
        t = self.load("calibrations", runs=run_id, filter=pc.field("camera") == camera, as_="arrow")
        if t.num_rows == 0:
            raise DatasetError(f"{self.path}: run {run_id} has no calibration for camera {camera!r}")
        return {k: v[0] for k, v in t.slice(0, 1).to_pydict().items()}

    def recording_path(self, run_id: str) -> str:
        """Where the recording of ``run_id`` is now: its path relative to the dataset folder
        (the dataset and its recordings moved together), else its absolute path as ingested
        (the dataset moved alone). Raises DatasetError naming the places looked at."""
        return self._recording(run_id)

    def _recording(self, run_id: str) -> str:
        e = self._run_entry(run_id)
        path, tried = mf.locate(e, self.path)
        if path is not None:
            return path
        notes = []
        for p in tried:
            try:
                notes.append(f"{p} has {os.path.getsize(p)} bytes, ingested {e.get('size_bytes')}")
            except OSError as exc:
                notes.append(f"{p}: {exc.strerror}")
        changed = any("bytes, ingested" in n for n in notes)
        hint = ("the recording changed since it was ingested; re-run dpp ingest on it" if changed else
                f"if the recordings moved, run dpp ingest FOLDER --out {self.path} on their new place to "
                "update the paths")
        raise DatasetError(f"run {run_id}: cannot open its recording ({'; '.join(notes)}); {hint}")

    def _payload(self, path: str, f, chunk_offset: int, message_offset: int, size: int) -> bytes:
        if chunk_offset < 0:
            f.seek(message_offset)
            return f.read(size)
        key = (path, chunk_offset)
        if self._chunk_cache is not None and self._chunk_cache[0] == key:
            data = self._chunk_cache[1]
        else:
            try:
                data = read_chunk_data(f, chunk_offset)
            except ScanError as exc:
                raise DatasetError(f"{path}: cannot read the chunk at byte {chunk_offset}: {exc}") from None
            self._chunk_cache = (key, data)
        return data[message_offset:message_offset + size]

    def _decode(self, run_id: str, camera: str, payload: bytes, encoding: str, where: str) -> np.ndarray:
        try:
            if encoding.startswith("ros2:"):  # a frame of a ROS 2 bag (dpp ingest --map): CDR Image/CompressedImage
                from ingest.ros2.export import decode_image_cdr

                return decode_image_cdr(payload, encoding)
            if encoding == "raw":
                msg = RawImage.FromString(payload)
                if msg.encoding != "mono8" or msg.step != msg.width:
                    raise DatasetError(f"{where}: RawImage encoding {msg.encoding!r} step {msg.step} width "
                                       f"{msg.width}: only mono8 without padding is supported")
                return decode_frame(msg.data, "raw", msg.width, msg.height)
            msg = CompressedImage.FromString(payload)
            cal = self._calibration_size(run_id, camera)
            return decode_frame(msg.data, msg.format or encoding, cal[0], cal[1])
        except RecordingError as exc:
            raise DatasetError(f"{where}: {exc}") from None
        except DatasetError:
            raise
        except Exception as exc:  # protobuf DecodeError
            raise DatasetError(f"{where}: cannot parse the image message ({exc})") from None

    def _calibration_size(self, run_id: str, camera: str) -> tuple[int, int]:
        key = (run_id, "calibration:" + camera)
        cached = self._frame_cache.get(key)
        if cached is None:
            c = self.calibration(run_id, camera)
            cached = {"wh": np.array([c["width_px"], c["height_px"]])}
            self._frame_cache[key] = cached
        return int(cached["wh"][0]), int(cached["wh"][1])

    def read_frame(self, run_id: str, camera: str, t_ns: int | None = None, *, index: int | None = None) -> np.ndarray:
        """One frame of ``camera`` ("left"/"right") of run ``run_id`` as a (height, width)
        uint8 array (grey levels), chosen by its exact time ``t_ns`` (ns since the
        recording start) or by ``index`` (the camera's frame number, from 0). Reads only
        the chunk that holds it from the recording."""
        if (t_ns is None) == (index is None):
            raise DatasetError("read_frame: give exactly one of t_ns and index")
        idx = self._frames_of(run_id, camera)
        if index is not None:
            hits = np.flatnonzero(idx["frame_index"] == int(index))
            what = f"index {index}"
        else:
            hits = np.flatnonzero(idx["t_ns"] == int(t_ns))
            what = f"t_ns {t_ns}"
        if hits.size == 0:
            n = idx["t_ns"].size
            span = f" (t_ns {idx['t_ns'].min()}..{idx['t_ns'].max()})" if n else ""
            raise DatasetError(f"run {run_id} camera {camera!r}: no frame at {what}; it has {n} frames{span}")
        i = int(hits[0])
        path = self._recording(run_id)
        with open(path, "rb") as f:
            payload = self._payload(path, f, int(idx["chunk_offset"][i]), int(idx["message_offset"][i]),
                                    int(idx["size_bytes"][i]))
        return self._decode(run_id, camera, payload, str(idx["encoding"][i]),
                            f"{path} {camera} frame {int(idx['frame_index'][i])}")

    def iter_frames(self, run_id: str, camera: str, *, t_range: tuple[int | None, int | None] | None = None
                    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (t_ns, image) for every frame of ``camera`` of ``run_id`` in order
        (optionally within the half-open ``t_range`` in ns); each chunk of the recording
        is read and decompressed once."""
        for t, payload, encoding, where in self._iter_payloads(run_id, camera, t_range):
            yield t, self._decode(run_id, camera, payload, encoding, where)

    def iter_frame_messages(self, run_id: str, camera: str, *,
                            t_range: tuple[int | None, int | None] | None = None) -> Iterator[tuple[int, Any]]:
        """Yield (t_ns, message) for every frame of ``camera`` of ``run_id`` in order, the
        message as recorded (a foxglove ``CompressedImage`` or ``RawImage``, pixels not
        decoded): what a viewer that decodes images itself needs. Chunks are read, CRC-checked
        and decompressed once each."""
        for t, payload, encoding, where in self._iter_payloads(run_id, camera, t_range):
            if encoding.startswith("ros2:"):  # a ROS 2 frame: decoded to grey and handed over as a mono8 RawImage
                img = self._decode(run_id, camera, payload, encoding, where)
                h, w = img.shape
                yield t, RawImage(width=w, height=h, encoding="mono8", step=w, data=img.tobytes())
                continue
            try:
                msg = (RawImage if encoding == "raw" else CompressedImage).FromString(payload)
            except Exception as exc:  # protobuf DecodeError
                raise DatasetError(f"{where}: cannot parse the image message ({exc})") from None
            yield t, msg

    def _iter_payloads(self, run_id: str, camera: str, t_range) -> Iterator[tuple[int, bytes, str, str]]:
        idx = self._frames_of(run_id, camera)
        sel = np.ones(idx["t_ns"].size, bool)
        if t_range is not None:
            if t_range[0] is not None:
                sel &= idx["t_ns"] >= int(t_range[0])
            if t_range[1] is not None:
                sel &= idx["t_ns"] < int(t_range[1])
        rows = np.flatnonzero(sel)
        if rows.size == 0:
            return
        path = self._recording(run_id)
        with open(path, "rb") as f:
            for i in rows:
                payload = self._payload(path, f, int(idx["chunk_offset"][i]), int(idx["message_offset"][i]),
                                        int(idx["size_bytes"][i]))
                yield (int(idx["t_ns"][i]), payload, str(idx["encoding"][i]),
                       f"{path} {camera} frame {int(idx['frame_index'][i])}")

    # -- derived tables ---------------------------------------------------------------------

    def _parts_of(self, paths: list[str], runs: list[str]) -> list[str]:
        """The part files that may hold rows of ``runs``: a part named after a run of the
        dataset holds only that run's rows (``write_derived`` checks it), so the parts of
        other runs are not opened; parts with other names (e.g. "all") may hold any run."""
        chosen, known = set(runs), set(self._state.active)
        keep = []
        for p in paths:
            part = os.path.basename(p)[:-len(".parquet")]
            if part in chosen or part not in known:
                keep.append(p)
        return keep

    def _derived_files(self, name: str) -> tuple[pa.Schema, list[str]]:
        if not _NAME.match(name):
            raise DatasetError(f"{self.path}: unknown table {name!r}")
        d = os.path.join(self.path, DERIVED_DIR, name)
        if not os.path.isdir(d):
            raise DatasetError(f"{self.path}: unknown table {name!r}; ingest tables are {', '.join(tb.TABLES)}"
                               + (f"; derived: {', '.join(self.derived_tables())}" if self.derived_tables() else ""))
        paths = sorted(os.path.join(d, n) for n in os.listdir(d) if n.endswith(".parquet") and not n.startswith("."))
        if not paths:
            raise DatasetError(f"{self.path}: derived table {name!r} has no parts")
        schema = pq.read_schema(paths[0])
        return schema, paths

    def write_derived(self, name: str, table, provenance: dict[str, Any], *, part: str = "all") -> str:
        """Write (or atomically replace) part ``part`` of the derived table ``name``.

        ``table``: a pyarrow Table or a pandas DataFrame (column names with units, and
        ``run_id``/``episode`` columns when rows belong to runs). ``provenance``: a JSON-
        serialisable dict with at least "inputs" (what it was computed from, e.g. run_ids,
        table names, file hashes) and "parameters"; the dpp version, dataset schema
        version, table name, part, row count and time (unix ns) are added. Use one part
        per run (``part=run_id``) for per-run stages, the default "all" for whole-dataset
        results. Returns the file path."""
        if not _NAME.match(name) or name in tb.TABLES or name == "manifest":
            raise DatasetError(f"write_derived: table name {name!r} must match [a-z][a-z0-9_]* and not be an "
                               f"ingest table ({', '.join(tb.TABLES)})")
        if not re.match(r"^[A-Za-z0-9_\-]{1,64}$", str(part)):
            raise DatasetError(f"write_derived: part {part!r} must be 1-64 letters, digits, '_' or '-'")
        if not isinstance(provenance, dict) or "inputs" not in provenance or "parameters" not in provenance:
            raise DatasetError("write_derived: provenance must be a dict with 'inputs' and 'parameters'")
        if not isinstance(table, pa.Table):
            try:
                table = pa.Table.from_pandas(table, preserve_index=False)
            except Exception as exc:
                raise DatasetError(f"write_derived: expected a pyarrow Table or pandas DataFrame ({exc})") from None
        if str(part) in self._state.active and "run_id" in table.schema.names and table.num_rows:
            ids = pc.unique(table.column("run_id").cast(pa.string())).to_pylist()
            if ids != [str(part)]:
                raise DatasetError(f"write_derived: part {part!r} is named after a run, so its rows must all have "
                                   f"run_id {part!r}; got run_id(s) {', '.join(map(str, ids[:5]))}")
        prov = dict(provenance)
        prov.update({"dpp_version": __version__, "dataset_schema_version": tb.SCHEMA_VERSION, "table": name,
                     "part": str(part), "rows": table.num_rows, "created_unix_ns": time.time_ns()})
        try:
            text = json.dumps(prov, sort_keys=True, allow_nan=True, default=str)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"write_derived: provenance is not JSON-serialisable ({exc})") from None
        meta = dict(table.schema.metadata or {})
        meta.pop(b"pandas", None)
        meta.update({b"dpp.table": name.encode(), b"dpp.schema_version": tb.SCHEMA_VERSION.encode(),
                     b"dpp.provenance": text.encode()})
        table = table.replace_schema_metadata(meta)
        folder = os.path.join(self.path, DERIVED_DIR, name)
        os.makedirs(folder, exist_ok=True)
        return mf.write_parquet_atomic(table, os.path.join(folder, f"{part}.parquet"))

    def provenance(self, name: str, part: str | None = None) -> dict[str, Any] | dict[str, dict[str, Any]]:
        """The provenance of a derived table: of one part, or {part: provenance} of all."""
        _schema, paths = self._derived_files(name)
        if part is not None:
            own = [p for p in paths if os.path.basename(p) == f"{part}.parquet"]
            paths = own or paths  # (not found: the error below lists the parts)
        out = {}
        for p in paths:
            meta = pq.read_schema(p).metadata or {}
            out[os.path.basename(p)[:-len(".parquet")]] = json.loads(meta.get(b"dpp.provenance", b"{}"))
        if part is not None:
            if part not in out:
                raise DatasetError(f"derived table {name!r} has no part {part!r} (parts: {', '.join(sorted(out))})")
            return out[part]
        return out


__all__ = ["Dataset", "DatasetError"]
