"""dpp ingest on one worker hands each file's Parquet writes over to the committer
(ingest.filetask.handing_over_writes / settle): the next file is read while they end, and
the committer waits for them before it fsyncs anything of the run. These tests check that
nothing of the commit guarantees depends on it: the same dataset bytes as a batch whose
tasks wait for their own writes (and as a process pool's), and a write that fails after
the hand-over fails its file with the error a waiting task gives, nothing of it visible,
no temporary file left, the rest of the batch ingested.
"""

from __future__ import annotations

import contextlib
import hashlib
import pathlib

import pyarrow.parquet as pq
import pytest

from ingest import filetask, rows
from ingest import ingest as ingest_module
from ingest.dataset import Dataset
from ingest.ingest import ingest
from ingest.stages.simulate import simulate_batch
from pipeline.params import SimConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


@pytest.fixture(scope="module")
def three_files(tmp_path_factory) -> list[str]:
    out = tmp_path_factory.mktemp("handover_sim")
    return sorted(simulate_batch(out, 3, 31, SimConfig(), THRESHOLDS, per_file=1).files)


def _bytes(root: pathlib.Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] != "manifest"}


def _waiting(monkeypatch) -> None:
    """Tasks wait for their own writes (as in a pool worker): no hand-over."""
    monkeypatch.setattr(ingest_module, "handing_over_writes", contextlib.nullcontext)


def test_handed_over_writes_give_the_same_dataset_bytes(three_files, tmp_path, monkeypatch):
    handed: list[int] = []
    settle = filetask.settle

    def counting(res):
        if res.pending_writes is not None:
            handed.append(len(res.pending_writes.pending))
        return settle(res)

    with monkeypatch.context() as m:
        m.setattr("ingest.commit.settle", counting)
        s = ingest(three_files, str(tmp_path / "handed"), workers=1)
    assert s.exit_code == 0 and s.ingested == 3
    assert len(handed) == 3 and all(n > 0 for n in handed)  # every file's writes were handed over
    with monkeypatch.context() as m:
        _waiting(m)
        m.setattr("ingest.commit.settle", counting)
        assert ingest(three_files, str(tmp_path / "waited"), workers=1).ingested == 3
    assert len(handed) == 3  # none handed over
    assert ingest(three_files, str(tmp_path / "pool"), workers=2).ingested == 3
    # every file in a worker forked from a forkserver (no help from the caller), and in a spawned one
    from ingest.executors import LocalExecutor

    for name, pool in (("forked", LocalExecutor(2, preload=ingest_module.PRELOAD)), ("spawned", LocalExecutor(2))):
        try:
            assert ingest(three_files, str(tmp_path / name), executor=pool).ingested == 3
        finally:
            pool.close()
    ref = _bytes(tmp_path / "waited")
    for name in ("handed", "pool", "forked", "spawned"):
        assert _bytes(tmp_path / name) == ref, name
    assert not list(tmp_path.rglob("*.tmp"))


def _failing_joints_write(monkeypatch, victim: str) -> None:
    """The writer thread's write of the joints table of the extraction of ``victim`` fails."""
    write = pq.write_table
    tokens: set[str] = set()
    real_extract = filetask.extract

    def extract(path, root, token, **kw):
        if path == victim:
            tokens.add(token)
        return real_extract(path, root, token, **kw)

    def write_table(table, where, **kw):
        if any(f".joints.{t}." in str(where) for t in tokens):
            raise OSError(28, "No space left on device (test)")
        return write(table, where, **kw)

    monkeypatch.setattr(filetask, "extract", extract)
    monkeypatch.setattr(rows.pq, "write_table", write_table)


@pytest.mark.parametrize("hand_over", [True, False], ids=["handed_over", "waited"])
def test_a_write_failing_after_the_hand_over_fails_its_file_only(three_files, tmp_path, monkeypatch, hand_over):
    victim = three_files[1]
    out = tmp_path / "ds"
    with monkeypatch.context() as m:
        _failing_joints_write(m, victim)
        if not hand_over:
            _waiting(m)
        s = ingest(three_files, str(out), workers=1)
    assert s.ingested == 2 and [f["path"] for f in s.failed] == [victim]
    (error,) = [r["errors"] for r in s.inputs if r["path"] == victim]
    assert error == ["internal error OSError: [Errno 28] No space left on device (test) "
                     "(test_ingest_handover.py:93)"], error  # the same line either way
    assert not list(out.rglob("*.tmp"))  # the failed run's temporary files were removed
    ds = Dataset(out)
    assert len(ds.run_ids) == 2
    visible = {p.name for p in out.rglob("*.parquet") if p.parent.name != "manifest" and p.name != "empty.parquet"}
    assert visible == {f"{r}.parquet" for r in ds.run_ids} and len(list((out / "joints").glob("*.parquet"))) == 3
    again = ingest(three_files, str(out), workers=1)  # the re-run ingests the failed file, skips the rest
    assert again.exit_code == 0 and again.ingested == 1 and again.skipped == 2
