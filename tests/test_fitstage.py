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
    rc = main(["fit", str(probe_dataset / "ds"), "--out", str(out), "--target", "0.8", "--json", "--bootstrap", "40"])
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
    # no broken link; the chain is reported edge by edge, with the route to the task goal
    assert ev["prepares_chain_problems"] == []
    assert ["catch", "palm"] in ev["prepares_edges"] and res["route"] == ev["route"]
    juggle_to = ev["handovers"]["juggle"]
    assert (res["route"], juggle_to) in (("juggle -> catch -> palm", "catch"), ("juggle -> palm", "palm"))
    if juggle_to == "palm":
        assert ev["bypassed"] == ["catch"] and ev["bypass_evidence"]["supported"]
        assert any("bypassed" in line for line in res["chain"])
    # the labelled invocations are a derived table with provenance; every probe episode has a
    # row (its one invocation, or the ball lost during the lock-on), whatever its duration
    ds = Dataset(probe_dataset / "ds")
    inv = ds.load("invocations")
    assert set(inv.behaviour) <= {"palm", "catch", "hold"}
    assert len(inv) == ev["palm"]["invocations"] + ev["catch"]["invocations"] + sum(ev["lockon_losses"].values())
    assert len(inv) == len(ds.episodes()) and inv.groupby(["run_id", "episode"]).size().max() == 1
    assert set(ev["lockon_losses"]) <= {"probe palm", "probe catch"}
    assert not inv[inv.ends_in_loss & (inv.behaviour != "hold")].success.any()
    for b in ("palm", "catch"):
        e = ev[b]
        assert e["evidence"] == e["invocations"] - e["starts_in_target"] - e["no_state_at_start"]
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


@pytest.mark.parametrize("flag,value,allowed", [
    ("--target", "1.5", "strictly between 0 and 1"), ("--target", "nan", "strictly between 0 and 1"),
    ("--confidence", "0.3", "strictly between 0.5 and 1"), ("--confidence", "inf", "strictly between 0.5 and 1"),
    ("--near-goal", "-1", "(0, 1]"), ("--near-goal", "nan", "(0, 1]"), ("--near-goal", "0", "(0, 1]"),
    ("--bootstrap", "-1", "from 10 to 100000"), ("--bootstrap", "0", "from 10 to 100000"),
    ("--seed", "-1", ">= 0")])
def test_fit_bad_option_is_a_usage_error_naming_the_range(probe_dataset, capsys, flag, value, allowed):
    out = probe_dataset / "x.json"
    rc = main(["fit", str(probe_dataset / "ds"), "--out", str(out), flag, value])
    err = capsys.readouterr().err
    assert rc == 2 and flag in err and allowed in err and not out.exists()
