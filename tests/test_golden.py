"""Byte-identity across refactors: a seeded run of every recording stage, pinned.

A structural change (moving modules, splitting files, typing hand-offs) must not change
what dpp produces. This test runs simulate (with frames, with pokes), ingest, estimate
and relabel on a fixed seed and compares

* the sha256 of every recording's bytes, and
* a content digest of every dataset table (column names, Arrow types and values, in row
  order; independent of the Parquet writer's metadata and of the dpp version string),

with the values pinned in ``fixtures/golden_digests.json``. The no-frames recording path
(its own writer code) and the N-behaviour, workspace and probe runs are pinned apart, as
the sha256 of each recording of a few small seeded runs, in
``fixtures/golden_noframes.json``. A failure after a pure
refactor means behaviour changed. Re-pin (``python tests/test_golden.py --pin``) only
for an intended change of behaviour, and say so in the commit.

The recordings and every ingested table are pinned byte for byte on any machine. The
floating-point columns of the derived tables (estimate's and relabel's outputs) are not:
numpy's vector kernels of exp, sin and the like differ in their last bits between CPUs
(AVX-512 machines take other kernels than AVX2 ones) and the re-estimate's fits carry
those bits on. Those columns are pinned as values (``fixtures/golden_floats.npz``) and
compared within ``FLOAT_RTOL`` relative / ``FLOAT_ATOL`` absolute; every other column of
a derived table (integers, labels, flags, which samples are NaN) stays byte-exact. A
behaviour change moves values by far more than that tolerance.
"""
from __future__ import annotations

import hashlib
import json
import pathlib
import sys

import numpy as np
import pyarrow as pa

from dpp.cli import main
from ingest.dataset import Dataset

PINNED = pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "golden_digests.json"
PINNED_FLOATS = PINNED.with_name("golden_floats.npz")
PINNED_NOFRAMES = PINNED.with_name("golden_noframes.json")
#: small seeded no-frames runs, each into its own folder: pokes; a deployment of N behaviours
#: in the beam workspace; a probe; the containment rig with its bat and outward pokes
NOFRAMES_RUNS = {
    "plain": ["--episodes", "3", "--seed", "7", "--per-file", "2", "--pokes", "0.3"],
    "beam": ["--episodes", "2", "--seed", "8", "--per-file", "2", "--config", "fixtures/workspace_beam.toml",
             "--deployment", "fixtures/deployment_ferry_far_fitted.json"],
    "probe": ["--episodes", "2", "--seed", "9", "--per-file", "2", "--probe", "catch"],
    "contain": ["--episodes", "2", "--seed", "10", "--per-file", "1", "--config", "fixtures/sim_contain.toml",
                "--deployment", "fixtures/deployment_contain.json"],
    # the cup: rows with other goals than the task goal, place's moving goal and the toss (review15c 1)
    "cup": ["--episodes", "3", "--seed", "11", "--per-file", "1", "--config", "fixtures/workspace_cup.toml",
            "--deployment", "fixtures/deployment_cup.json"],
}
FLOAT_RTOL, FLOAT_ATOL = 1e-9, 1e-12  # see the module's docstring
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


def table_digest(t: pa.Table, floats: dict[str, np.ndarray] | None = None, prefix: str = "") -> dict[str, str]:
    """Digest of each column; with ``floats`` given, a float column's values go there
    (keyed ``prefix + name``) and its digest covers only its type and where it is null/NaN."""
    out = {}
    for name in t.column_names:
        if name in _VOLATILE:
            continue
        col = t.column(name)
        if floats is not None and pa.types.is_floating(col.type):
            v = col.to_numpy(zero_copy_only=False).astype(np.float64)
            floats[prefix + name] = v
            h = hashlib.sha256(str(col.type).encode())
            h.update(col.is_null().to_numpy(zero_copy_only=False).tobytes())
            h.update(np.isnan(v).tobytes())
            out[name] = "values:" + h.hexdigest()
        else:
            out[name] = _column_digest(col)
    return out


def produce(work: pathlib.Path, floats: dict[str, np.ndarray] | None = None) -> dict[str, dict[str, str] | str]:
    """The digests of a seeded run; the derived tables' float columns go into ``floats``."""
    floats = {} if floats is None else floats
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
    derived = set(d.derived_tables())
    for name in sorted(set(d.tables()) | derived):
        t = d.load(name, as_="arrow")
        out[f"table/{name}"] = table_digest(t, floats if name in derived else None, f"table/{name}/")
    return out


def produce_noframes(work: pathlib.Path) -> dict[str, str]:
    """The sha256 of every recording of ``NOFRAMES_RUNS``, keyed ``run/file``."""
    root = PINNED.parent.parent
    out = {}
    for name, args in NOFRAMES_RUNS.items():
        args = [str(root / a) if a.startswith("fixtures/") else a for a in args]
        rec = work / name
        rc = main(["simulate", *args, "--no-frames", "--out", str(rec), "--quiet"])
        assert rc == 0, f"dpp simulate {' '.join(args)} exited {rc}"
        for f in sorted(rec.glob("*.mcap")):
            out[f"{name}/{f.name}"] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def float_differences(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> dict[str, str]:
    """Each pinned float column whose values moved beyond the tolerance, with how far."""
    bad = {}
    for key in sorted(set(got) | set(want)):
        if key not in got or key not in want or got[key].shape != want[key].shape:
            bad[key] = "missing or of another length"
            continue
        g, w = got[key], want[key]
        ok = np.isclose(g, w, rtol=FLOAT_RTOL, atol=FLOAT_ATOL, equal_nan=True)
        if not ok.all():
            i = int(np.argmax(~ok))
            bad[key] = f"{int((~ok).sum())} of {len(w)} values differ, first at row {i}: {g[i]!r}, pinned {w[i]!r}"
    return bad


def test_seeded_outputs_are_byte_identical_to_the_pinned_digests(tmp_path):
    floats: dict[str, np.ndarray] = {}
    got = produce(tmp_path, floats)
    want = json.loads(PINNED.read_text())
    assert sorted(got) == sorted(want), "the set of recordings and tables changed"
    diff = [k for k in want if got[k] != want[k]]
    detail = {k: ([c for c in want[k] if got[k].get(c) != want[k][c]] if isinstance(want[k], dict) else "bytes")
              for k in diff}
    assert not diff, f"outputs differ from fixtures/golden_digests.json: {detail}"
    with np.load(PINNED_FLOATS) as z:
        pinned = {k: z[k] for k in z.files}
    bad = float_differences(floats, pinned)
    assert not bad, f"derived float columns differ from fixtures/golden_floats.npz: {bad}"


def test_no_frames_recordings_are_byte_identical_to_the_pinned_digests(tmp_path):
    got = produce_noframes(tmp_path)
    want = json.loads(PINNED_NOFRAMES.read_text())
    assert sorted(got) == sorted(want), "the set of no-frames recordings changed"
    diff = sorted(k for k in want if got[k] != want[k])
    assert not diff, f"no-frames recordings differ from fixtures/golden_noframes.json: {diff}"


def test_the_float_comparison_catches_a_moved_value_and_passes_last_bits():
    w = {"table/states/x_m": np.array([0.5, np.nan, -1.25, 3e-7])}
    ulps = {"table/states/x_m": np.array([np.nextafter(0.5, 1.0), np.nan, -1.25 * (1 + 4e-16), 3e-7 + 1e-18])}
    assert float_differences(ulps, w) == {}
    moved = {"table/states/x_m": np.array([0.5, np.nan, -1.25 + 1e-4, 3e-7])}
    assert "1 of 4 values differ, first at row 2" in float_differences(moved, w)["table/states/x_m"]
    nan_moved = {"table/states/x_m": np.array([0.5, 0.0, -1.25, 3e-7])}
    assert "table/states/x_m" in float_differences(nan_moved, w)
    assert "missing" in float_differences({}, w)["table/states/x_m"]


if __name__ == "__main__":
    import tempfile
    if sys.argv[1:] != ["--pin"]:
        sys.exit("usage: python tests/test_golden.py --pin   (re-pin after an intended behaviour change)")
    floats: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory() as d:
        PINNED.write_text(json.dumps(produce(pathlib.Path(d), floats), indent=1, sort_keys=True) + "\n")
    np.savez_compressed(PINNED_FLOATS, **floats)
    with tempfile.TemporaryDirectory() as d:
        PINNED_NOFRAMES.write_text(json.dumps(produce_noframes(pathlib.Path(d)), indent=1, sort_keys=True) + "\n")
    print(f"pinned {PINNED.name}, {PINNED_FLOATS.name} and {PINNED_NOFRAMES.name}")
