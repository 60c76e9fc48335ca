"""The stage contract, one test module over every stage of dpp.

Each stage (simulate, ingest, estimate, relabel, fit, evaluate, report, view) is run
through the command line on tiny seeded inputs and must keep four promises:

1. **same inputs and seed, same outputs**: two runs into the same place give the same
   bytes (recordings, JSON files), the same content digests (dataset tables:
   ``test_golden.table_digest``; Rerun recordings: their chunks without row ids);
2. **outputs match their declared schemas**: every dataset table a stage writes has
   exactly the Arrow schema of ``ingest.tables`` (recorded tables and registered derived
   ones), a recording holds only the channels of ``ingest.recording.channels`` with
   their schemas, the thresholds file of ``dpp fit`` loads;
3. **values finite where declared**: the columns of ``ingest.tables.FINITE``;
4. **re-running writes nothing**: the same command again leaves every file (bytes and
   mtime) as it was, or, for the stages that refuse to write over their own output
   (``dpp evaluate``), is refused and writes nothing.

What a stage writes that is not a result (the report page's making time, a Rerun
recording's start time and row ids) is left out of the comparison of two runs (promise
1); a re-run that makes the same content writes nothing at all (promise 4: the report and
the view compare the content before they replace a file).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import shutil
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from dpp.cli import main
from ingest import tables as tb
from ingest.dataset import Dataset
from ingest.recording import channels as ch
from ingest.thresholds import read_thresholds
from reports.rerun_export import rrd_content_digest
from test_golden import table_digest

SEED = 11
NO_FRAMES = ["--no-frames"]


def _dpp(argv: list[str]) -> int:
    return main([str(a) for a in argv])


def _run(argv: list[str]) -> None:
    rc = _dpp(argv)
    assert rc == 0, f"dpp {' '.join(map(str, argv))} exited {rc}"


# ---------------------------------------------------------------------------------------
# the inputs, made once per module (each stage asks only for those it reads)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("contract")


@pytest.fixture(scope="module")
def recordings(root) -> Path:
    out = root / "rec"
    _run(["simulate", "--episodes", 2, "--seed", SEED, "--per-file", 1, "--pokes", 0.3, "--out", out, "--quiet",
          *NO_FRAMES])
    return out


@pytest.fixture(scope="module")
def ingested(root, recordings) -> Path:
    _run(["ingest", recordings, "--out", root / "ds_ingested", "--quiet"])
    return root / "ds_ingested"


@pytest.fixture(scope="module")
def estimated(root, ingested) -> Path:
    d = _copy_dataset(ingested, root / "ds_estimated")
    _run(["estimate", d, "--quiet"])
    return d


@pytest.fixture(scope="module")
def relabelled(root, estimated) -> Path:
    d = _copy_dataset(estimated, root / "ds_relabelled")
    _run(["relabel", d, "--quiet"])
    return d


@pytest.fixture(scope="module")
def probes(root) -> Path:
    """A dataset of palm and catch probes, just enough for a fit at a low target."""
    for b, n in (("palm", 16), ("catch", 24)):
        _run(["simulate", "--probe", b, "--episodes", n, "--seed", 4, "--out", root / "probes" / b, "--per-file", 40,
              "--quiet", *NO_FRAMES])
    _run(["ingest", root / "probes", "--out", root / "ds_probes", "--quiet"])
    return root / "ds_probes"


def _copy_dataset(src: Path, dst: Path) -> Path:
    """A copy of a dataset (its runs keep the recordings' absolute paths)."""
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------------------------------
# what a run produced


def _files(folder: Path) -> dict[str, tuple[int, int, str]]:
    """Every file below ``folder``: relative path -> (size, mtime_ns, sha256)."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


_MADE_ON = re.compile(rb"made by dpp [^<]* on \d{4}-\d\d-\d\d \d\d:\d\d:\d\d")


def _file_digest(p: Path) -> str:
    """A file's content: a Rerun recording by its chunks, the report page without the time
    it was made, anything else by its bytes."""
    if p.suffix == ".rrd":
        return rrd_content_digest(p)
    data = p.read_bytes()
    if p.suffix == ".html":
        data = _MADE_ON.sub(b"made by dpp", data)
    return hashlib.sha256(data).hexdigest()


def _digests(folder: Path) -> dict[str, object]:
    """What a stage wrote below ``folder``: a dataset's tables by content
    (``test_golden.table_digest``), every other file by ``_file_digest``."""
    got: dict[str, object] = {}
    datasets = sorted(p.parent for p in folder.rglob("dataset.json"))
    for d in datasets:
        ds = Dataset(d)
        for n in sorted(set(ds.tables()) | set(ds.derived_tables())):
            got[f"{d.relative_to(folder)}/table/{n}"] = table_digest(ds.load(n, as_="arrow"))
    for rel in _files(folder):
        p = folder / rel
        if not any(d in p.parents for d in datasets):
            got[rel] = _file_digest(p)
    return got


# ---------------------------------------------------------------------------------------
# the stages


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage under the contract.

    ``run(inputs, folder, again)``: run the stage into ``folder`` (``again``: the re-run)
    and return its exit code; ``inputs``: the fixtures it reads; ``copy``: the fixture
    dataset it writes into (copied to ``folder/ds`` first); ``tables``: the dataset tables
    it writes; ``rerun``: "unchanged" (a re-run writes nothing) or "refused" (exit 2,
    nothing written); ``rewrites``: files a re-run writes again with the same content,
    and why."""

    name: str
    run: Callable[[dict[str, Path], Path, bool], int]
    inputs: tuple[str, ...] = ()
    copy: str | None = None
    tables: tuple[str, ...] = ()
    rerun: str = "unchanged"


def _simulate(i, folder, again):
    return _dpp(["simulate", "--episodes", 2, "--seed", SEED, "--per-file", 1, "--pokes", 0.3, "--out", folder / "rec",
                 "--quiet", *NO_FRAMES, *(["--resume"] if again else [])])


def _fit(i, folder, again):
    """Through the stage function: the command line has no --min-evidence, and the tiny
    probe dataset needs a small one."""
    from ingest.stages.fit import fit_dataset
    from pipeline.fit import FitConfig

    fit_dataset(folder / "ds", folder / "thresholds.json", FitConfig(target=0.25, min_evidence=5, min_shell=1,
                                                                     bootstrap=5, grid=8, refine_rounds=0),
                seed=3, allow_broken_chain=True)
    return 0


def _evaluate(i, folder, again):
    from dpp.resources import HAND_TUNED, default_path

    with default_path(HAND_TUNED) as hand:
        return _dpp(["evaluate", "--thresholds", hand, "--vs", hand, "--episodes", 2, "--seed", SEED,
                     "--out", folder / "ev", "--quiet", *NO_FRAMES])


STAGES = [
    Stage("simulate", _simulate),
    Stage("ingest", lambda i, f, again: _dpp(["ingest", i["recordings"], "--out", f / "ds", "--quiet"]),
          inputs=("recordings",), tables=tb.TABLES),
    Stage("estimate", lambda i, f, again: _dpp(["estimate", f / "ds", "--quiet"]), copy="ingested",
          tables=("states", "impacts_reestimated")),
    Stage("relabel", lambda i, f, again: _dpp(["relabel", f / "ds", "--quiet"]), copy="estimated",
          tables=("relabel", "relabel_episodes")),
    Stage("fit", _fit, copy="probes", tables=("invocations",)),
    Stage("evaluate", _evaluate, rerun="refused"),
    Stage("report", lambda i, f, again: _dpp(["report", i["relabelled"], "--out", f / "rep", "--quiet"]),
          inputs=("relabelled",)),
    Stage("view", lambda i, f, again: _dpp(["view", sorted(i["recordings"].glob("*.mcap"))[0], "--dataset",
                                            i["relabelled"], "--out", f / "run.rrd", "--json"]),
          inputs=("recordings", "relabelled")),
]
BY_NAME = {s.name: s for s in STAGES}


def _produce(stage: Stage, request, base: Path) -> tuple[Path, dict[str, Path]]:
    """Run ``stage`` into a fresh folder ``base/<stage>``; returns it and the inputs."""
    inputs = {n: request.getfixturevalue(n) for n in stage.inputs}
    folder = base / stage.name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    if stage.copy:
        _copy_dataset(request.getfixturevalue(stage.copy), folder / "ds")
    rc = stage.run(inputs, folder, False)
    assert rc == 0, f"{stage.name} exited {rc}"
    return folder, inputs


@pytest.mark.parametrize("name", list(BY_NAME))
def test_same_inputs_and_seed_give_the_same_outputs(name, request, root):
    stage = BY_NAME[name]
    runs = [_digests(_produce(stage, request, root / "same")[0]) for _ in range(2)]
    assert runs[0], f"{name}: wrote nothing"
    diff = sorted(k for k in set(runs[0]) | set(runs[1]) if runs[0].get(k) != runs[1].get(k))
    assert not diff, f"{name}: outputs differ between two runs with the same inputs and seed: {diff}"


def _check_tables(stage: Stage, d: Path) -> None:
    import pyarrow.parquet as pq

    ds = Dataset(d)
    for name in stage.tables:
        derived = name not in tb.TABLES
        want = tb.derived_schema(name) if derived else tb.schema(name)
        files = sorted((d / "derived" / name if derived else d / name).glob("*.parquet"))
        assert files, f"{stage.name}: no files of table {name}"  # (an ingest table has its empty file)
        for path in files:
            got = pq.read_schema(path)
            assert [(f.name, f.type) for f in got] == [(f.name, f.type) for f in want], \
                f"{stage.name}: {path.relative_to(d)} does not have the schema of {name} in ingest.tables"
        t = ds.load(name, as_="arrow")
        rows = np.ones(t.num_rows, bool)
        if name in tb.FINITE_WHERE:
            rows = t.column(tb.FINITE_WHERE[name]).to_numpy(zero_copy_only=False).astype(bool)
        for col in tb.FINITE.get(name, ()):
            v = t.column(col).to_numpy(zero_copy_only=False).astype(np.float64)[rows]
            assert np.isfinite(v).all(), f"{stage.name}: {name}.{col} has {int((~np.isfinite(v)).sum())} values " \
                                         "that are not finite (declared finite in ingest.tables.FINITE)"


def _check_recordings(folder: Path) -> None:
    from ingest.recording.reader import read_info

    files = sorted(folder.rglob("*.mcap"))
    assert files
    for f in files:
        info = read_info(f)
        assert info.complete and info.damaged is None, f
        for c in info.channels:
            if c.topic in ch.VISUAL_TOPICS:
                continue
            assert c.topic in ch.CHANNELS, f"{f.name}: channel {c.topic} is not in ingest.recording.channels"
            declared = ch.CHANNELS[c.topic].schema_name
            assert c.schema_name == declared or {c.schema_name, declared} <= set(ch.IMAGE_SCHEMAS), \
                f"{f.name}: {c.topic} has schema {c.schema_name}, declared {declared}"
        assert {c.topic for c in info.channels} >= set(ch.REQUIRED_TOPICS), f.name


@pytest.mark.parametrize("name", list(BY_NAME))
def test_outputs_match_their_declared_schemas_and_are_finite_where_declared(name, request, root):
    stage = BY_NAME[name]
    folder, _inputs = _produce(stage, request, root / "schemas")
    if stage.tables:
        _check_tables(stage, folder / "ds")
    if name in ("simulate", "evaluate"):
        _check_recordings(folder)
    if name == "fit":
        th = read_thresholds(folder / "thresholds.json").thresholds
        assert all(np.isfinite(v) and v > 0 for v in th)
    if name == "evaluate":
        doc = json.loads((folder / "ev" / "evaluation.json").read_text())
        assert doc["A"]["episodes"] == doc["B"]["episodes"] == doc["paired"]["paired_episodes"] == 2
    if name == "report":
        summary = json.loads((folder / "rep" / "summary.json").read_text())
        assert summary and (folder / "rep" / "index.html").stat().st_size > 0
    if name == "view":
        from rerun.chunk import RrdReader

        assert any(c.entity_path.startswith("/world") for c in RrdReader(folder / "run.rrd").store().stream())


@pytest.mark.parametrize("name", list(BY_NAME))
def test_running_again_writes_nothing(name, request, root, capsys):
    stage = BY_NAME[name]
    folder, inputs = _produce(stage, request, root / "rerun")
    before = _files(folder)
    capsys.readouterr()
    rc = stage.run(inputs, folder, True)
    if stage.rerun == "refused":
        assert rc == 2 and "refusing to overwrite" in capsys.readouterr().err
    else:
        assert rc == 0
    after = _files(folder)
    assert sorted(after) == sorted(before), f"{name}: a re-run added or removed files"
    changed = sorted(k for k in before if before[k] != after[k])
    assert not changed, f"{name}: a re-run wrote {changed}"
