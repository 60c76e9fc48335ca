"""Scale benchmark: one dataset of 10,000 recordings (100,000 episodes) (prints figures,
asserts nothing).

Building it fast: ``--bases`` small no-frames recordings of 10 short episodes each are
simulated once (episode timeout 0.2 s, 0.02 s gaps; ~120 KB each), then copied ``--n``
times with new run ids. A run id is the SHA-256 of the file's bytes, so each copy differs
in one place: the ``created_by`` value of its ``dpp.run`` metadata record (same length,
"bench_scale copy <i>"), which sits in the data section outside any chunk; the copy's
data-section CRC (the DataEnd record) is recomputed, every other byte (chunks and their
CRCs, the summary, its CRC) is the base's. So every copy is a valid recording that ingest
reads in full and checks (CRCs, counts). The copies are cached in
``.cache/bench_scale/recs-<n>``.

Then, each step in its own child process (wall time, and peak RSS from the child's
``rusage``), on this machine as it is:

1. ``dpp ingest`` of all copies into a fresh dataset (``--workers``);
2. a one-column scan over all runs (``Dataset.load("joints", columns=["phi_rad"])``) and
   ``Dataset.load`` with a filter (observer rows above 0.5 m, three columns), on the
   per-run files (the baseline: one file per run and table);
3. ``dpp compact``;
4. the same scan and load on the compacted dataset (median of ``--repeat`` child runs each;
   the time inside the child is split into opening the Dataset (the manifest) and the load);
5. ``dpp report`` of the dataset (wall, peak RSS, page size with its assets).

It also prints the dataset's bytes (the ingest tables, without the manifest and derived
tables) against the recordings' bytes: these recordings have no frames, so both sides
hold the same non-frame samples.

Usage: python benchmarks/bench_scale.py [--n 10000] [--quick] [--workers 2] [--repeat 3]
                                        [--keep DIR] [--skip-report]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
import zlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
# this process imports nothing heavy (no pyarrow, numba): a child's peak RSS (ru_maxrss from
# wait4) counts the image it was forked from, which must stay small to measure the child
CACHE = ROOT / ".cache" / "bench_scale"
EPISODES_PER_FILE = 10
MARK = b"dpp simulate (episodes 0..9)"  # the created_by value of a base recording


def bases(k: int) -> list[pathlib.Path]:
    """k distinct small no-frames recordings (simulated once, cached)."""
    folder = CACHE / f"bases-{k}"
    done = folder / ".complete"
    if not done.exists():
        shutil.rmtree(folder, ignore_errors=True)
        wall, _rss, _out = child([sys.executable, "-c", _SIMULATE, str(folder), str(k), str(EPISODES_PER_FILE)])
        print(f"  (simulated {k} base recordings in {wall:.1f} s)")
        done.write_text("ok\n")
    return sorted(folder.rglob("*.mcap"))


_SIMULATE = r"""
import dataclasses, pathlib, sys
from ingest.stages.simulate import simulate_batch
from pipeline.params import SimConfig
folder, k, per = pathlib.Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
thresholds = pathlib.Path("fixtures/thresholds_hand_tuned.json").read_text()
cfg = SimConfig()
cfg = dataclasses.replace(cfg, frames=False, episode=cfg.episode._replace(timeout_s=0.2, gap_s=0.02))
for i in range(k):
    simulate_batch(folder / f"b{i:03d}", per, 1000 + i, cfg, thresholds, per_file=per)
"""


def _data_end(data: bytes) -> int:
    """Offset of the DataEnd record (from the Footer's summary start)."""
    footer = len(data) - 8 - (1 + 8 + 20)
    op, length = struct.unpack_from("<BQ", data, footer)
    assert op == 0x02 and length == 20, "not an MCAP footer"
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    end = summary_start - (1 + 8 + 4)
    op, length = struct.unpack_from("<BQ", data, end)
    assert op == 0x0F and length == 4, "no DataEnd record before the summary"
    return end


def copy_with_new_run_id(data: bytes, i: int) -> bytes:
    """The recording ``data`` with created_by "bench_scale copy <i>" (same length) and its
    data-section CRC recomputed."""
    at = data.find(MARK)
    assert at > 0 and data.find(MARK, at + 1) < 0, "created_by value not found once"
    new = f"bench_scale copy {i}".encode().ljust(len(MARK))
    out = bytearray(data)
    out[at:at + len(MARK)] = new
    end = _data_end(data)
    assert at < end
    struct.pack_into("<I", out, end + 9, zlib.crc32(out[:end]))
    return bytes(out)


def copies(n: int, k: int) -> tuple[pathlib.Path, int]:
    """n copies (100 per folder), cached; returns (folder, total bytes)."""
    folder = CACHE / f"recs-{n}-{k}"
    done = folder / ".complete"
    srcs = [p.read_bytes() for p in bases(k)]
    if not done.exists():
        shutil.rmtree(folder, ignore_errors=True)
        t = time.perf_counter()
        for i in range(n):
            sub = folder / f"{i // 100:04d}"
            if i % 100 == 0:
                sub.mkdir(parents=True)
            (sub / f"copy-{i:06d}.mcap").write_bytes(copy_with_new_run_id(srcs[i % k], i))
        print(f"  (wrote {n} copies in {time.perf_counter() - t:.1f} s)")
        done.write_text("ok\n")
    total = sum(p.stat().st_size for p in folder.rglob("*.mcap"))
    return folder, total


def child(argv: list[str], cwd: pathlib.Path | None = None) -> tuple[float, float, str]:
    """(wall s, peak RSS MB, stdout) of one child process."""
    t = time.perf_counter()
    # output to files, not pipes: wait4 does not read a pipe, so a child writing more than
    # the pipe's buffer (e.g. --json of 10,000 files) would block forever
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        p = subprocess.Popen(argv, stdout=fo, stderr=fe, cwd=cwd or ROOT, text=True)
        _pid, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        why = f"killed by signal {-p.returncode}" if p.returncode < 0 else f"exit status {p.returncode}"
        raise SystemExit(f"{' '.join(argv)} failed ({why}) after {wall:.0f} s:\n{err[-3000:]}{out[-1000:]}")
    return wall, ru.ru_maxrss / 1024.0, out


_PROBE = r"""
import json, sys, time
t0 = time.perf_counter()
import pyarrow.compute as pc
from ingest.dataset import Dataset
t1 = time.perf_counter()
ds = Dataset(sys.argv[1])
t2 = time.perf_counter()
what = sys.argv[2]
if what == "scan":
    t = ds.load("joints", columns=["phi_rad"], as_="arrow")
    rows = t.num_rows
elif what == "filter":
    t = ds.load("observer", columns=["run_id", "t_ns", "z_m"], filter=pc.field("z_m") > 0.5, as_="arrow")
    rows = t.num_rows
elif what == "one_run":
    run = ds.run_ids[len(ds.run_ids) // 2]
    rows = len(ds.load("joints", runs=run)) + len(ds.load("observer", runs=run, episodes=[3]))
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "open_s": t2 - t1, "load_s": t3 - t2, "rows": rows, "runs": len(ds.run_ids)}))
"""


def probe(ds: pathlib.Path, what: str, repeat: int) -> dict:
    runs = []
    for _ in range(repeat):
        wall, rss, out = child([sys.executable, "-c", _PROBE, str(ds), what])
        d = json.loads(out)
        d.update(wall_s=wall, rss_mb=rss)
        runs.append(d)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    return med


def table_files(ds: str, table: str) -> list[str]:
    """The data files of a table folder (as ingest.compact.table_files: no temporary files,
    no empty.parquet)."""
    folder = os.path.join(ds, table)
    return [n for n in os.listdir(folder) if n.endswith(".parquet") and not n.startswith(".") and n != "empty.parquet"]


def tables(ds: pathlib.Path) -> list[str]:
    return json.loads((ds / "dataset.json").read_text())["tables"]


def dataset_bytes(ds: pathlib.Path) -> tuple[int, int, dict[str, int]]:
    """(files, bytes, bytes per table) of the ingest tables (no manifest, no derived)."""
    n, total, per = 0, 0, {}
    for t in tables(ds):
        b = 0
        for name in table_files(str(ds), t):
            n += 1
            b += (ds / t / name).stat().st_size
        per[t] = b
        total += b
    return n, total, per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10_000, help="recordings (default 10,000)")
    ap.add_argument("--quick", action="store_true", help="500 recordings")
    ap.add_argument("--bases", type=int, default=20, help="distinct simulated recordings copied")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3, help="child runs of each scan/load (median)")
    ap.add_argument("--keep", help="build the dataset in this folder and keep it")
    ap.add_argument("--skip-report", action="store_true")
    args = ap.parse_args()
    n = 500 if args.quick else args.n
    py = sys.executable
    recs, rec_bytes = copies(n, args.bases)
    work = pathlib.Path(args.keep) if args.keep else pathlib.Path(tempfile.mkdtemp(prefix="bench_scale-"))
    ds = work / "dataset"
    shutil.rmtree(ds, ignore_errors=True)
    print(f"bench_scale: {n} recordings ({n * EPISODES_PER_FILE} episodes, no frames), "
          f"{rec_bytes / 1e6:.1f} MB, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    try:
        wall, rss, out = child([py, "-m", "dpp.cli", "ingest", str(recs), "--out", str(ds), "--workers",
                                str(args.workers), "--quiet", "--json"])
        s = json.loads(out)
        print(f"ingest ({args.workers} workers): {wall:.1f} s, {n / wall:.0f} files/s, {s['simulated_s'] / wall:.0f} s of "
              f"recordings per wall s, driver peak RSS {rss:.0f} MB, worker peak {s['peak_worker_rss_mb']:.0f} MB; "
              f"ingested {s['ingested']}, failed {len(s['failed'])}")
        files0, bytes0, per0 = dataset_bytes(ds)
        per_table0 = max(len(table_files(str(ds), t)) for t in tables(ds))
        print(f"  per-run files: {files0} data files (max {per_table0} per table), {bytes0 / 1e6:.1f} MB "
              f"= {bytes0 / rec_bytes:.2f}x the recordings")
        base = {w: probe(ds, w, 1) for w in ("scan", "filter", "one_run")}
        wall, rss, out = child([py, "-m", "dpp.cli", "compact", str(ds), "--json"])
        c = json.loads(out)
        files1, bytes1, per1 = dataset_bytes(ds)
        per_table1 = max(len(table_files(str(ds), t)) for t in tables(ds))
        print(f"compact: {wall:.1f} s, peak RSS {rss:.0f} MB; {c['runs']} runs; {files0} -> {files1} data files "
              f"(max {per_table1} per table, goal <= 100), {bytes0 / 1e6:.1f} -> {bytes1 / 1e6:.1f} MB "
              f"= {bytes1 / rec_bytes:.2f}x the recordings (goal <= 0.5x)")
        print("  bytes per table after compaction: "
              + ", ".join(f"{t} {b / 1e6:.1f} MB" for t, b in sorted(per1.items(), key=lambda kv: -kv[1]) if b))
        man = sum(p.stat().st_size for p in (ds / "manifest").iterdir() if p.is_file())
        print(f"  manifest: {man / 1e6:.1f} MB")
        after = {w: probe(ds, w, args.repeat) for w in ("scan", "filter", "one_run")}
        names = {"scan": "one-column scan, joints.phi_rad, all runs (goal <= 5 s)",
                 "filter": "load observer z_m > 0.5 (3 columns)", "one_run": "load one run (joints, observer ep 3)"}
        print(f"{'':56s} {'per-run files':>24s} {'compacted':>24s}  (open + load s, child wall s, RSS MB)")
        for w in names:
            b, a = base[w], after[w]
            print(f"{names[w]:56s} {b['open_s']:5.2f}+{b['load_s']:5.2f} {b['wall_s']:5.1f} {b['rss_mb']:5.0f}   "
                  f"{a['open_s']:5.2f}+{a['load_s']:5.2f} {a['wall_s']:5.1f} {a['rss_mb']:5.0f}   "
                  f"load x{b['load_s'] / max(a['load_s'], 1e-9):.1f}; {a['rows']} rows")
        if not args.skip_report:
            rep = work / "report"
            shutil.rmtree(rep, ignore_errors=True)
            wall, rss, out = child([py, "-m", "dpp.cli", "report", str(ds), "--out", str(rep), "--quiet", "--json"])
            size = sum(p.stat().st_size for p in rep.rglob("*") if p.is_file())
            r = json.loads(out)
            print(f"report of {r.get('n_episodes')} episodes: {wall:.1f} s (goal <= 120 s), peak RSS {rss:.0f} MB "
                  f"(goal <= 2048), page {size / 1e6:.1f} MB with its assets (goal <= 20 MB)")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
