"""benchmarks/bench_domainfit.py writes a containing behaviour's fitted box only when the
held-out probes certify it (pipeline.containfit): synthetic paired probes in place of the
simulated ones, the rest of the benchmark as it runs."""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

import bench_domainfit  # noqa: E402

from pipeline.containfit import CERTIFY_STREAM, certify_split  # noqa: E402
from pipeline.domainfit import BehaviourProbes  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..")
ARGS = ["--deployment", os.path.join(ROOT, "fixtures", "deployment_contain.json"), "--behaviour", "contain",
        "--probes", "3000", "--seed", "3"]


def _fake(spoil_held_out: bool):
    """A probe_behaviour that returns synthetic paired probes (the bat 99 %, the chain 10 %,
    features inside the hand-set box); with ``spoil_held_out`` every probe the fit holds out
    (the split of the probes' seed) fails, so the search's box is not certified."""
    def probe(spec, name, cfg, n, seed, handover=None, throws=None):
        rng = np.random.default_rng([seed, 99])
        f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.uniform(0, 2.0, n)))
        bat, chain = rng.random(n) < 0.99, rng.random(n) < 0.10
        if spoil_held_out and seed < 1000:  # the fitted probes, not the fresh ones (seed + 1000)
            bat[certify_split(n, 0.5, np.random.default_rng([seed, CERTIFY_STREAM]))[1]] = False
        return BehaviourProbes(name, f, bat, 0, chain_success=chain, path_upper=f, seed=seed)
    return probe


def test_out_refuses_an_uncertified_box(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _fake(True))
    out = tmp_path / "fitted.json"
    assert bench_domainfit.main(ARGS + ["--out", str(out)]) == 1
    got = capsys.readouterr()
    assert "NOT certified" in got.out and "fails its certification" in got.out
    assert "not written" in got.err and "contain" in got.err
    assert not out.exists()


def test_out_writes_a_certified_box_with_both_figures(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _fake(False))
    out = tmp_path / "fitted.json"
    assert bench_domainfit.main(ARGS + ["--out", str(out)]) == 0
    ev = json.loads(out.read_text())["evidence"]["contain"]
    assert ev["certified"] is True and ev["certify_probes"] == ev["search_probes"] == 1500
    assert ev["lcb"] >= 0.9 and ev["n"] <= 1500 and ev["search_n"] <= 1500
    assert "certified" in capsys.readouterr().out


def _no_box(spec, name, cfg, n, seed, handover=None, throws=None):
    """Synthetic paired probes with which no box can meet the target: the bat 50 %."""
    rng = np.random.default_rng([seed, 98])
    f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.uniform(0, 2.0, n)))
    return BehaviourProbes(name, f, rng.random(n) < 0.5, 0, chain_success=rng.random(n) < 0.10, path_upper=f,
                           seed=seed)


def test_out_refuses_a_containing_behaviour_with_no_box(monkeypatch, tmp_path, capsys):
    """Session 12: with no box at all the file was written with the hand-set box, empty
    evidence and a note saying "domains fitted", and the command exited 0."""
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _no_box)
    out = tmp_path / "fitted.json"
    assert bench_domainfit.main(ARGS + ["--out", str(out)]) == 1
    got = capsys.readouterr()
    assert "contain: no fit" in got.out and "target NOT met" in got.out
    assert "not written" in got.err and "containing contain" in got.err
    assert not out.exists()


def _chain_as_good(spec, name, cfg, n, seed, handover=None, throws=None):
    """Synthetic paired probes on which the bat meets the target (96 %) and the chain does
    better (99 %): every box reaching the target fails its paired tests."""
    rng = np.random.default_rng([seed, 97])
    f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.uniform(0, 2.0, n)))
    return BehaviourProbes(name, f, rng.random(n) < 0.96, 0, chain_success=rng.random(n) < 0.99, path_upper=f,
                           seed=seed)


def test_a_refusal_is_printed_and_written_with_its_figures(monkeypatch, tmp_path, capsys):
    """The refusal names the stage, the failing paired tests of the largest box reaching the
    target with their counts, in the text and in --json (written although --out is not);
    --out's note names the failing tests (rule "beats", whose tests have a shell)."""
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _chain_as_good)
    out, js = tmp_path / "fitted.json", tmp_path / "result.json"
    assert bench_domainfit.main(ARGS + ["--edge", "beats", "--out", str(out), "--json", str(js)]) == 1
    got = capsys.readouterr()
    assert "contain: refused at [chain]" in got.out and "the largest box reaching the target" in got.out
    assert "face kappa_mps:" in got.out and "FAILS" in got.out and "only the bat / only the chain won" in got.out
    assert "refused at [chain], failing box" in got.err and not out.exists()
    res = json.loads(js.read_text())["behaviours"]["contain"]
    assert res["status"] == "no fit" and res["refusal"]["stage"] == "chain"
    big = res["refusal"]["candidates"][0]
    tests = {t["region"]: t for t in big["tests"]}
    assert set(tests) == {"box", "shell", "face eta_jpkg", "face phi_m", "face kappa_mps"}
    assert tests["box"]["losses"] > tests["box"]["wins"] and not tests["box"]["passed"]
    assert big["n"] > 1000 and big["lcb"] >= 0.9
    assert dict(res["refusal"]["failing"])["box"] == res["refusal"]["reach_target"] > 0


@pytest.mark.parametrize("edge, held_out", [
    ([], ["held-out target", "held-out box", "held-out face eta_jpkg", "held-out face phi_m",
          "held-out face kappa_mps"]),  # the default since session 16: "non-inferior"
    (["--edge", "beats"], ["held-out target", "held-out box"])])
def test_json_holds_a_certified_fit_s_tests(monkeypatch, tmp_path, capsys, edge, held_out):
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _fake(False))
    js = tmp_path / "result.json"
    assert bench_domainfit.main(ARGS + edge + ["--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    res = doc["behaviours"]["contain"]
    assert res["status"] == "fitted" and res["fit"]["certified"] is True
    assert doc["edge"] == (edge[1] if edge else "non-inferior")
    assert [t["region"] for t in res["fit"]["certify_tests"]] == held_out
    assert all(t["passed"] for t in res["fit"]["search_tests"])
    assert "held out:" in capsys.readouterr().out


def _strict(text: str):
    """json.loads that refuses NaN and infinities (RFC 8259)."""
    def bad(c):
        raise ValueError(f"not strict JSON: {c}")
    return json.loads(text, parse_constant=bad)


def test_probes_saved_then_loaded_give_the_same_fit_and_probes_only_shows_no_outcome(monkeypatch, tmp_path, capsys):
    """--probes-only --save-probes simulates and saves and prints nothing of the outcomes (no
    fit, no count); --load-probes then fits exactly as a run that simulates (same printout
    after the loaded line, same --json but for the file's name); a file drawn with other
    arguments is refused. --json is strict and records the edge rule."""
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _fake(False))
    saved, js1, js2 = tmp_path / "p.npz", tmp_path / "a.json", tmp_path / "b.json"
    assert bench_domainfit.main(ARGS + ["--save-probes", str(saved), "--probes-only"]) == 0
    out = capsys.readouterr().out
    assert saved.exists() and out.strip() == f"probes and fresh probes of contain saved to {saved}"
    assert bench_domainfit.main(ARGS + ["--json", str(js1), "--edge", "non-inferior"]) == 0
    direct = capsys.readouterr().out
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", None)  # never called when loading
    assert bench_domainfit.main(ARGS + ["--json", str(js2), "--edge", "non-inferior", "--load-probes",
                                        str(saved)]) == 0
    loaded = capsys.readouterr().out
    assert loaded.splitlines()[0].startswith("probes loaded from") and loaded.splitlines()[1:] == direct.splitlines()
    a, b = _strict(js1.read_text()), _strict(js2.read_text())
    assert a["edge"] == b["edge"] == "non-inferior" and b["loaded_from"] == str(saved) and a["loaded_from"] is None
    a.pop("loaded_from"), b.pop("loaded_from")
    assert a == b
    other = [x if x != "3" else "4" for x in ARGS]  # another seed
    assert bench_domainfit.main(other + ["--load-probes", str(saved)]) == 2
    assert "not of these arguments" in capsys.readouterr().err
    # the same name, another content: refused
    from ingest.probefile import load_probes, save_probes
    runs, meta = load_probes(saved)
    save_probes(saved, runs, dict(meta, deployment_sha256="0" * 64))
    assert bench_domainfit.main(ARGS + ["--load-probes", str(saved)]) == 2
    assert "deployment file's content differs" in capsys.readouterr().err


def test_a_missing_or_damaged_probe_file_is_a_clear_error(tmp_path, capsys):
    """--load-probes of a missing file, a text file, a cut-off archive or an .npz of other
    arrays: exit 2 and one line naming the file and what was expected (review15b 3: a
    traceback)."""
    good = tmp_path / "good.npz"
    from ingest.probefile import probes_bytes
    blob = probes_bytes({"contain": (BehaviourProbes("contain", np.zeros((2, 3)), np.zeros(2, bool), 0, seed=3),
                                     BehaviourProbes("contain", np.zeros((2, 3)), np.zeros(2, bool), 0, seed=1003))},
                        {"seed": 3})
    good.write_bytes(blob)
    cut, text, other = tmp_path / "cut.npz", tmp_path / "text.npz", tmp_path / "other.npz"
    cut.write_bytes(blob[: len(blob) // 2])
    text.write_text("not a probe file\n")
    np.savez(other, x=np.arange(3))
    for path, what in ((tmp_path / "missing.npz", "no such probe file"), (cut, "could not read it"),
                       (text, "could not read it"), (other, "got no format entry")):
        assert bench_domainfit.main(ARGS + ["--load-probes", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"--load-probes: {path}: ") and what in err and "Traceback" not in err, err


def test_json_is_strict_and_a_refusal_records_its_edge_rule(monkeypatch, tmp_path):
    """review14b 7, 10: an infinite bound or a NaN becomes null, and the refusal names its rule."""
    monkeypatch.setattr(bench_domainfit, "probe_behaviour", _chain_as_good)
    js = tmp_path / "result.json"
    bench_domainfit.main(ARGS + ["--json", str(js)])
    res = _strict(js.read_text())
    assert res["edge"] == "non-inferior" and res["behaviours"]["contain"]["refusal"]["edge"] == "non-inferior"
