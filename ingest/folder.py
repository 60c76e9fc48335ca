"""The dataset folder: its description, its empty table files, and recovery after a kill.

``open_dataset(out)`` creates the folder (or checks an existing one: ``dataset.json`` says
format and schema version) and writes the contract: ``dataset.json`` (the tables, their
columns with dtype and unit, the channels each comes from) and, in every table folder,
``empty.parquet`` (no rows, the table's schema), each only when it changes, so a re-run
writes nothing. ``recover(root, state)`` brings the folder in line with the manifest
after a kill (see ingest.ingest): committed renames rolled forward, files of runs no
longer referenced and temporary files of dead processes of this host removed.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
from typing import Any

from pipeline.version import __version__
from ingest import atomic
from ingest import manifest as mf
from ingest import places
from ingest import tables as tb
from ingest.recording import channels as ch
from pipeline.errors import ConfigError, DppError

DATASET_FILE = "dataset.json"
"""The dataset's description, at its top (its presence makes a folder a dpp dataset)."""
DERIVED_DIR = "derived"
"""Derived tables: ``derived/<table>/<part>.parquet``."""

class IngestError(DppError):
    """The dataset folder cannot be used (not a dpp dataset, unsupported version, I/O)."""



def open_dataset(out: str) -> str:
    """Create (or check) the dataset folder ``out``; returns its absolute path."""
    root = os.path.abspath(out)
    info_path = os.path.join(root, DATASET_FILE)
    if os.path.exists(info_path):
        try:
            with open(info_path, encoding="utf-8") as f:
                info = json.load(f)
        except (OSError, ValueError) as exc:
            raise IngestError(f"{info_path}: unreadable dataset description ({exc})") from None
        version = str(info.get("schema_version"))
        if not isinstance(info, dict) or info.get("format") != "dpp-dataset" or version != tb.SCHEMA_VERSION:
            raise IngestError(f"{root}: dataset schema version {version!r} of format {info.get('format')!r}; "
                              f"this dpp writes version {tb.SCHEMA_VERSION}")
        _write_contract(root, info)  # a dataset made by an older dpp gets the current description
        return root
    if os.path.isdir(root) and any(not n.startswith(".") for n in os.listdir(root)):
        raise ConfigError(f"--out {out}: the folder exists, is not empty and is not a dpp dataset "
                          f"(no {DATASET_FILE}); choose a new or empty folder")
    if os.path.exists(root) and not os.path.isdir(root):
        raise ConfigError(f"--out {out}: exists and is not a folder")
    os.makedirs(root, exist_ok=True)
    _write_contract(root, None)
    return root


EMPTY_FILE = "empty.parquet"
"""In every table folder: no rows, the table's schema (so ``<table>/*.parquet`` always names
at least one file, and an empty table reads as zero rows with its columns)."""


def dataset_description(created_by: str | None = None) -> dict[str, Any]:
    """The content of ``dataset.json``: format and versions, the tables, where their files
    are, each table's columns with dtype and unit (ingest.tables.describe), the channels each
    table comes from, and the unit suffixes."""
    from ingest.extract import TOPIC_TABLE

    topics: dict[str, list[str]] = {}
    for topic, table in TOPIC_TABLE.items():
        topics.setdefault(table, []).append(topic)
    return {
        "format": "dpp-dataset", "schema_version": tb.SCHEMA_VERSION, "recording_schema_version": ch.SCHEMA_VERSION,
        "created_by": created_by or f"dpp ingest {__version__}",
        "tables": list(tb.TABLES),
        "files": "<table>/*.parquet: one file per run, named <run_id>.parquet, or compacted files c-*.parquet "
                 "holding many runs sorted by run_id (dpp compact; a run re-ingested since leaves superseded rows in "
                 "them until the next dpp compact: ingest.dataset.Dataset reads only the visible rows), and "
                 + EMPTY_FILE + " (no rows, the table's schema); derived tables in derived/<table>/*.parquet",
        "columns": {t: tb.describe(t) for t in tb.TABLES},
        "topics": {t: sorted(topics.get(t, [])) for t in tb.TABLES},
        "units": dict(tb.UNITS),
        "time": "t_ns: int64 ns since the recording start (runs.start_log_time_ns, the log time of its first "
                "message)",
    }


def _write_contract(root: str, info: dict | None) -> None:
    """Write dataset.json (atomically, only when its content changes) and the empty file of
    every table folder that lacks one: idempotent, so a re-run writes nothing."""
    want = dataset_description(None if info is None else info.get("created_by"))
    if info != want:
        atomic.write_bytes(os.path.join(root, DATASET_FILE), (json.dumps(want, indent=2, sort_keys=True) + "\n").encode())
    missing = [t for t in tb.TABLES if not os.path.exists(os.path.join(root, t, EMPTY_FILE))]
    if missing:  # written side by side: a new dataset's 16 fsyncs overlap
        with cf.ThreadPoolExecutor(max_workers=len(missing), thread_name_prefix="dpp-contract") as pool:
            list(pool.map(lambda table: _write_empty(root, table), missing))


def _write_empty(root: str, table: str) -> None:
    path = os.path.join(root, table, EMPTY_FILE)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    mf.write_parquet_atomic(tb.schema(table).empty_table(), path)


def remove_quietly(path: str) -> None:
    """Remove the file at ``path`` if it exists."""
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host still runs (a zombie counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
        return state not in (b"Z", b"X")
    except (OSError, IndexError):
        return True


def recover(root: str, state: mf.ManifestState) -> dict[str, int]:
    """Bring the folder in line with the manifest after a kill: roll forward renames of
    committed runs, forget runs whose files are lost (their inputs get re-ingested),
    remove files of runs no longer referenced and temporary files of dead processes of
    this host. Returns counts of what was done."""
    done = {"rolled_forward": 0, "lost_runs": 0, "removed_files": 0, "removed_temps": 0}
    lost = []
    for run_id in sorted(state.active):
        e = state.ingest_entry[run_id]
        temps = e.get("temps") or {}
        for table, rel in (e.get("files") or {}).items():
            final = os.path.join(root, rel)
            tmp = temps.get(table)
            # a committed entry's temporary file that still exists was never renamed (a
            # relocation rewrites the runs file of a run whose final file exists already)
            if tmp and os.path.exists(os.path.join(root, tmp)):
                os.replace(os.path.join(root, tmp), final)
                done["rolled_forward"] += 1
            elif not os.path.exists(final):
                lost.append(run_id)
                break
    for run_id in lost:
        done["lost_runs"] += 1
        state.ingest_entry.pop(run_id, None)
        for key in [k for k, e in state.latest.items() if e.get("run_id") == run_id]:
            del state.latest[key]
    state.recompute()
    for run_id, e in list(state.ingest_entry.items()):
        if run_id in state.active:
            continue
        for rel in (e.get("files") or {}).values():
            p = os.path.join(root, rel)
            if places.own_file(rel, run_id) and os.path.exists(p):  # a compacted file is compaction's to remove
                os.remove(p)
                done["removed_files"] += 1
    for table in tb.TABLES:
        done["removed_temps"] += remove_dead_temporaries(os.path.join(root, table))
    return done


def remove_dead_temporaries(folder: str) -> int:
    """Remove the hidden temporary files in ``folder`` (none when it does not exist) that processes of this
    host left when they died mid-write (a kill -9, a pool worker stopped at a Ctrl-C); another host's and a
    live process's are kept. Returns how many were removed."""
    if not os.path.isdir(folder):
        return 0
    me, removed = mf.host_token(), 0
    for name in os.listdir(folder):
        if not (name.startswith(".") and name.endswith(".tmp")):
            continue
        # .<table>.<host>-<pid>-<random>.parquet.tmp (a run's rows) or .<name>.parquet.<host>-<pid>-<random>.tmp
        # (atomic.temporary_name: the empty files open_dataset writes, a derived part); a host token has no '-'
        # (atomic.host_token)
        parts = name.split(".")
        token = next((p.split("-") for p in parts[2:4] if p.count("-") == 2), []) if len(parts) == 5 else []
        if len(token) == 3 and token[0] == me and token[1].isdigit() and not _pid_alive(int(token[1])):
            with contextlib.suppress(FileNotFoundError):  # (another sweep took it)
                os.remove(os.path.join(folder, name))
                removed += 1
    return removed


def remove_dead_derived_temporaries(root: str) -> int:
    """``remove_dead_temporaries`` in every derived table's folder of the dataset at ``root``."""
    base = os.path.join(root, DERIVED_DIR)
    try:
        names = sorted(os.listdir(base))
    except OSError:
        return 0
    return sum(remove_dead_temporaries(os.path.join(base, n)) for n in names)


__all__ = ["DATASET_FILE", "DERIVED_DIR", "EMPTY_FILE", "IngestError", "dataset_description", "open_dataset",
           "recover", "remove_dead_derived_temporaries", "remove_dead_temporaries", "remove_quietly"]
