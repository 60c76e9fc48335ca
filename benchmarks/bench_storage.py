"""Storage benchmark: dataset bytes of non-frame data against the recordings' bytes
(prints figures, asserts nothing).

``--files`` default no-frames recordings of ``--per-file`` episodes (seed ``--seed``) are
simulated, ingested and compacted. No-frames recordings hold the same samples as the
dataset's ingest tables (a recording with frames is mostly images, which the dataset only
indexes), so the ratio is the storage cost of the dataset's own encoding. Printed:

- the recordings' bytes (the baseline of the same run);
- the ingest tables' bytes (no manifest, no derived tables) on per-run files and after
  ``dpp compact``, with the ratio (goal <= 0.5x);
- bytes per table after compaction;
- the same compacted dataset with ``control_inputs`` at float64 (the dtype before
  ``tables.FLOAT32_COLUMNS`` listed it: the recordings' values, the same writer settings).

Usage: python benchmarks/bench_storage.py [--files 4] [--per-file 10] [--seed 5] [--keep]
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import pathlib
import shutil
import sys
import tempfile

import pyarrow as pa
import pyarrow.parquet as pq

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_scale import dataset_bytes, table_files  # noqa: E402

from ingest import tables as tb  # noqa: E402
from ingest.compact import compact  # noqa: E402
from ingest.dataset import Dataset  # noqa: E402
from ingest.ingest import ingest  # noqa: E402
from ingest.recording import channels as ch  # noqa: E402
from ingest.recording.reader import batch_columns  # noqa: E402
from ingest.stages.simulate import simulate_batch  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402


def _control_inputs_float64(ds: pathlib.Path) -> int:
    """Bytes of the compacted ``control_inputs`` table written with the recordings' float64
    values (read from each recording), in the dataset's row order and writer settings."""
    data = Dataset(str(ds))
    parts = []
    for run_id in data.run_ids:
        cols = batch_columns(data.recording_path(run_id), ch.CONTROL_INPUT)
        parts.append(pa.table({"run_id": pa.array([run_id] * len(cols["t_ns"]), pa.string()),
                               **{c: cols[c] for c in tb.columns("control_inputs")[1:]}}))
    t = pa.concat_tables(parts).sort_by([("run_id", "ascending"), ("episode", "ascending"), ("t_ns", "ascending")])
    buf = io.BytesIO()
    pq.write_table(t, buf, **tb.parquet_options(t.schema))
    return buf.tell()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--files", type=int, default=4, help="recordings (default 4)")
    ap.add_argument("--per-file", type=int, default=10, help="episodes per recording (default 10)")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--keep", action="store_true", help="keep the recordings and the dataset (else removed)")
    args = ap.parse_args()
    work = pathlib.Path(tempfile.mkdtemp(prefix="bench_storage-"))
    th = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()
    cfg = dataclasses.replace(SimConfig(), frames=False)
    sim = simulate_batch(work / "recs", args.files * args.per_file, args.seed, cfg, th, per_file=args.per_file)
    rec_bytes = sum(pathlib.Path(f).stat().st_size for f in sim.files)
    ds = work / "dataset"
    summary = ingest([str(f) for f in sim.files], str(ds))
    assert summary.exit_code == 0, summary.failed
    print(f"bench_storage: {len(sim.files)} default no-frames recordings of {args.per_file} episodes (seed {args.seed}, "
          f"{sim.simulated_s:.0f} simulated s): {rec_bytes / 1e6:.2f} MB")
    _, per_run, _ = dataset_bytes(ds)
    print(f"  dataset, per-run files: {per_run / 1e6:.2f} MB = {per_run / rec_bytes:.2f}x the recordings")
    compact(str(ds))
    _, packed, per = dataset_bytes(ds)
    print(f"  dataset, compacted:     {packed / 1e6:.2f} MB = {packed / rec_bytes:.2f}x the recordings (goal <= 0.5x)")
    print("  bytes per table, compacted: "
          + ", ".join(f"{t} {b / 1e6:.2f} MB ({b / packed:.0%})" for t, b in sorted(per.items(), key=lambda kv: -kv[1])
                      if b > 0.01 * packed))
    f64 = packed - per["control_inputs"] + _control_inputs_float64(ds)
    print(f"  the same with control_inputs at float64: {f64 / 1e6:.2f} MB = {f64 / rec_bytes:.2f}x")
    if args.keep:
        print(f"recordings and dataset kept in {work}")
    else:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()
