"""Byte-identity across refactors: a seeded run of every recording stage, pinned.

A structural change (moving modules, splitting files, typing hand-offs) must not change
what dpp produces. This test runs simulate (with frames, with pokes), ingest, estimate
and relabel on a fixed seed and compares

* the sha256 of every recording's bytes, and
* a content digest of every dataset table (column names, Arrow types and values, in row
  order; independent of the Parquet writer's metadata and of the dpp version string),

with the values pinned in ``fixtures/golden_digests.json``. A failure after a pure
refactor means behaviour changed. Re-pin (``python tests/test_golden.py --pin``) only
for an intended change of behaviour, and say so in the commit.
"""
from __future__ import annotations

import hashlib
import json
import pathlib
import sys

import pyarrow as pa

from dpp.cli import main
from ingest.dataset import Dataset

PINNED = pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "golden_digests.json"
# provenance columns that name this checkout's version or the machine's clock, not results
_VOLATILE = {"ingested_at", "dpp_version", "software_version", "created_by", "path", "rel_path",
             "mtime_ns", "ingest_wall_s"}


def _column_digest(col: pa.ChunkedArray) -> str:
    h = hashlib.sha256(str(col.type).encode())
    if pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_boolean(col.type):
        h.update(col.is_null().to_numpy(zero_copy_only=False).tobytes())
        h.update(col.fill_null(False if pa.types.is_boolean(col.type) else 0).to_numpy(zero_copy_only=False).tobytes())
    else:
        h.update(json.dumps(col.to_pylist(), default=str).encode())
    return h.hexdigest()


def table_digest(t: pa.Table) -> dict[str, str]:
    return {name: _column_digest(t.column(name)) for name in t.column_names if name not in _VOLATILE}


def produce(work: pathlib.Path) -> dict[str, dict[str, str] | str]:
    rec, ds = work / "rec", work / "ds"
    argv = [["simulate", "--episodes", "3", "--seed", "7", "--per-file", "2", "--pokes", "0.3",
             "--out", str(rec), "--quiet"],
            ["ingest", str(rec), "--out", str(ds), "--quiet"],
            ["estimate", str(ds), "--quiet"],
            ["relabel", str(ds), "--quiet"]]
    for a in argv:
        rc = main(a)
        assert rc == 0, f"dpp {' '.join(a)} exited {rc}"
    out: dict[str, dict[str, str] | str] = {}
    for f in sorted(rec.glob("*.mcap")):
        out[f"recording/{f.name}"] = hashlib.sha256(f.read_bytes()).hexdigest()
    d = Dataset(ds)
    for name in sorted(set(d.tables()) | set(d.derived_tables())):
        t = d.load(name, as_="arrow")
        out[f"table/{name}"] = table_digest(t)
    return out


def test_seeded_outputs_are_byte_identical_to_the_pinned_digests(tmp_path):
    got = produce(tmp_path)
    want = json.loads(PINNED.read_text())
    assert sorted(got) == sorted(want), "the set of recordings and tables changed"
    diff = [k for k in want if got[k] != want[k]]
    detail = {k: ([c for c in want[k] if got[k].get(c) != want[k][c]] if isinstance(want[k], dict) else "bytes")
              for k in diff}
    assert not diff, f"outputs differ from fixtures/golden_digests.json: {detail}"


if __name__ == "__main__":
    import tempfile
    if sys.argv[1:] != ["--pin"]:
        sys.exit("usage: python tests/test_golden.py --pin   (re-pin after an intended behaviour change)")
    with tempfile.TemporaryDirectory() as d:
        PINNED.write_text(json.dumps(produce(pathlib.Path(d)), indent=1, sort_keys=True) + "\n")
    print(f"pinned {PINNED.name}")
