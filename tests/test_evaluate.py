"""dpp evaluate: paired closed-loop comparison of two thresholds files."""

import json
from pathlib import Path

from dpp.cli import main
from ingest.stages.evaluate import compare
from ingest.stages.simulate import EpisodeRecord
from pipeline.controller import dump_thresholds
from pipeline.params import Thresholds

HAND = str(Path(__file__).resolve().parent.parent / "fixtures" / "thresholds_hand_tuned.json")


def test_compare_counts_discordant_pairs():
    a = [EpisodeRecord(i, "success", 5.0, 3.0, 2, 1) for i in range(10)]
    b = [EpisodeRecord(i, "success" if i < 4 else "timeout", 5.0, 4.0, 2, 1) for i in range(10)]
    r = compare(a, b)
    assert (r["a_only_success"], r["b_only_success"], r["both_success"]) == (6, 0, 4)
    assert abs(r["mcnemar_p"] - 2 / 64) < 1e-12 and r["median_rest_diff_s"] == -1.0


def test_same_thresholds_give_identical_arms_and_a_broken_file_loses(tmp_path, capsys):
    rc = main(["evaluate", "--thresholds", HAND, "--vs", HAND, "--episodes", "6", "--seed", "3",
               "--out", str(tmp_path / "same"), "--no-frames", "--json", "--quiet"])
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    assert r["A"]["outcomes"] == r["B"]["outcomes"] and r["paired"]["a_only_success"] == 0
    assert r["paired"]["b_only_success"] == 0 and r["paired"]["mcnemar_p"] == 1.0
    # identical throws, identical controller: identical recordings
    fa = sorted((tmp_path / "same" / "A").glob("*.mcap"))
    fb = sorted((tmp_path / "same" / "B").glob("*.mcap"))
    assert [p.read_bytes() for p in fa] == [p.read_bytes() for p in fb]
    # one pool of two workers serves both arms; the recordings do not change
    rc = main(["evaluate", "--thresholds", HAND, "--vs", HAND, "--episodes", "6", "--seed", "3", "--workers", "2",
               "--out", str(tmp_path / "pool"), "--no-frames", "--json", "--quiet"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["paired"] == r["paired"]
    assert [p.read_bytes() for p in sorted((tmp_path / "pool" / "A").glob("*.mcap"))] == [p.read_bytes() for p in fa]
    # domains too small to ever be entered: the ball is juggled until the timeout
    bad = tmp_path / "bad.json"
    bad.write_text(dump_thresholds(Thresholds(k1_jpkg=1e-3, k2_m=1e-4, k3_mps=1e-4)))
    cfg = tmp_path / "short.toml"
    cfg.write_text("[episode]\ntimeout_s = 8.0\n")
    rc = main(["evaluate", "--thresholds", HAND, "--vs", str(bad), "--episodes", "8", "--seed", "3",
               "--out", str(tmp_path / "diff"), "--no-frames", "--json", "--quiet", "--config", str(cfg)])
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    assert r["B"]["outcomes"]["success"] == 0 and r["A"]["success_rate"] > 0.6
    assert r["paired"]["a_only_success"] >= 5 and r["paired"]["mcnemar_p"] < 0.07
    saved = json.loads((tmp_path / "diff" / "evaluation.json").read_text())
    assert saved["paired"] == r["paired"]


def test_bad_thresholds_file_is_refused_before_simulating(tmp_path, capsys):
    bad = tmp_path / "t.json"
    bad.write_text('{"format": "dpp.thresholds", "version": 1, "thresholds": {"k1_jpkg": 1.5}}')
    rc = main(["evaluate", "--thresholds", str(bad), "--vs", HAND, "--episodes", "2", "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "k2_m" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_simulate_and_evaluate_warn_on_a_broken_prepares_chain(tmp_path, capsys):
    broken = tmp_path / "k4low.json"
    broken.write_text(dump_thresholds(Thresholds(k4_jpkg=7.0)))  # juggle's goal (eta ~8) is outside catch
    cfg = tmp_path / "short.toml"
    cfg.write_text("[episode]\ntimeout_s = 1.0\n")
    rc = main(["simulate", "--thresholds", str(broken), "--episodes", "1", "--seed", "1",
               "--out", str(tmp_path / "s"), "--no-frames", "--quiet", "--json", "--config", str(cfg)])
    err = capsys.readouterr().err
    assert rc == 0
    assert "warning: " + str(broken) in err and "juggle does not prepare catch" in err and "K4=7.0" in err
    rc = main(["evaluate", "--thresholds", HAND, "--vs", str(broken), "--episodes", "1", "--out",
               str(tmp_path / "e"), "--no-frames", "--quiet", "--json", "--config", str(cfg)])
    err = capsys.readouterr().err
    assert rc == 0 and err.count("juggle does not prepare catch") == 1 and str(broken) in err
    assert HAND not in err  # the hand-tuned thresholds compose: no warning for them
