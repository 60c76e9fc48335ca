"""dpp fit on a dataset of probe recordings: thresholds file, evidence, refusals."""

import json
from pathlib import Path

import pytest

from dpp.cli import main
from ingest.dataset import Dataset
from ingest.thresholds import read_thresholds
from pipeline.controller import Controller


def _run(argv):
    assert main(argv) == 0, argv


@pytest.fixture(scope="module")
def probe_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fit")
    for b, n in (("palm", 160), ("catch", 320)):
        _run(["simulate", "--probe", b, "--episodes", str(n), "--seed", "4", "--out", str(root / b),
              "--no-frames", "--quiet", "--per-file", "40", "--workers", "2"])
    _run(["ingest", str(root / "palm"), str(root / "catch"), "--out", str(root / "ds"), "--quiet"])
    _run(["ingest", str(root / "palm"), "--out", str(root / "palm_only"), "--quiet"])
    return root


def test_fit_writes_a_file_the_controller_loads(probe_dataset, capsys):
    out = probe_dataset / "th.json"
    rc = main(["fit", str(probe_dataset / "ds"), "--out", str(out), "--target", "0.8", "--json", "--bootstrap", "20"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    th = read_thresholds(Path(out)).thresholds
    assert th._asdict() == res["thresholds"]
    Controller(th)  # loads unchanged
    doc = json.loads(out.read_text())
    assert doc["dataset_sha256"] == res["dataset_sha256"] and len(doc["dataset_sha256"]) == 64
    ev = doc["evidence"]
    for b in ("palm", "catch"):
        e = ev[b]
        assert e["successes"] <= e["inside"] <= e["invocations"] and e["shell"] <= e["inside"]
        assert e["lower_bound"] >= 0.8 and e["shell_lower_bound"] >= 0.8
    assert set(doc["intervals"]) <= {"k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"}
    for k, (lo, hi) in doc["intervals"].items():
        assert lo <= hi
    # the chain holds (juggle's apex inside the catch box or palm domain; catch's goal in palm)
    assert ev["prepares_chain_problems"] == []
    # the labelled invocations are a derived table with provenance
    ds = Dataset(probe_dataset / "ds")
    inv = ds.load("invocations")
    assert set(inv.behaviour) == {"palm", "catch"} and len(inv) == ev["palm"]["invocations"] + ev["catch"]["invocations"]
    assert ds.provenance("invocations", "all")["parameters"]["k1_for_catch_labels"] == th.k1_jpkg


def test_fit_refuses_without_catch_probes_and_writes_nothing(probe_dataset, capsys):
    out = probe_dataset / "none.json"
    rc = main(["fit", str(probe_dataset / "palm_only"), "--out", str(out), "--target", "0.85"])
    assert rc == 1 and not out.exists()
    assert "no catch invocations" in capsys.readouterr().err


def test_fit_refuses_too_strict_a_target_and_writes_nothing(probe_dataset, capsys):
    out = probe_dataset / "strict.json"
    rc = main(["fit", str(probe_dataset / "ds"), "--out", str(out), "--target", "0.999"])
    assert rc == 1 and not out.exists()
    assert "target" in capsys.readouterr().err


def test_fit_refuses_an_empty_dataset(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc = main(["ingest", str(tmp_path / "empty"), "--out", str(tmp_path / "ds"), "--quiet"])
    out = tmp_path / "th.json"
    rc = main(["fit", str(tmp_path / "ds"), "--out", str(out)])
    assert rc != 0 and not out.exists()
    err = capsys.readouterr().err
    assert "no runs" in err or "not a dpp dataset" in err


def test_fit_bad_target_is_a_usage_error(probe_dataset, capsys):
    rc = main(["fit", str(probe_dataset / "ds"), "--out", str(probe_dataset / "x.json"), "--target", "1.5"])
    assert rc == 2 and "target" in capsys.readouterr().err
