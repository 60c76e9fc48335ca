"""The report's place task (a workspace with a cup) and deployment search (issue 15, item 4).

Checked against what the simulator says of the same runs (its own outcome counts), against
the cup's geometry (a ball that ends in the cup came down through the rim's plane over the
cup) and against a flight whose crossing point is known in closed form; the search section
against the DeployResult and the candidates table of the same study.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dpp.cli import main
from dpp.resources import HAND_TUNED, default_text
from ingest.deployment import read_deployment
from ingest.stages.deploy import deploy
from pipeline.params import config_from_toml
from reports.html import build_report
from reports.source import open_source
from reports.tables import place as P
from reports.tables import search as S

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
CFG = config_from_toml((FIXTURES / "workspace_cup.toml").read_text())
SPEC = read_deployment(FIXTURES / "deployment_cup.json")


@pytest.fixture(scope="module")
def cup_runs(tmp_path_factory):
    from ingest.stages.simulate import simulate_batch

    root = tmp_path_factory.mktemp("cup")
    summ = simulate_batch(root / "rec", 8, 15, CFG, default_text(HAND_TUNED), deployment=SPEC)  # frames off
    return root, summ


def test_a_cup_report_counts_placed_as_the_task_success(cup_runs, tmp_path):
    root, summ = cup_runs
    r = build_report(open_source([str(root / "rec")]), tmp_path / "rep")
    assert "place" in r.sections and "search" not in r.sections
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    n, placed = sum(summ.outcomes.values()), summ.outcomes["placed"]
    assert placed >= 1 and s["overview"]["episodes"] == n == s["place"]["episodes"]
    assert s["overview"]["success_rate"] == pytest.approx(placed / n) == pytest.approx(summ.success_rate)
    assert s["place"]["placed"] == placed and s["place"]["tossed"] >= placed
    assert s["place"]["time_to_placed"]["n"] == placed
    causes = {c["cause"]: c["episodes"] for c in s["place"]["failures_by_cause"]}
    assert causes == {k: v for k, v in summ.outcomes.items() if v and k != "placed"}
    page = Path(r.index).read_text()
    assert "Toss arcs in the cup&#x27;s meridian plane" in page and "Landing points" in page


def test_placed_balls_came_down_over_the_cup(cup_runs):
    root, summ = cup_runs
    with open_source([str(root / "rec")]) as src:
        runs, ep = src.table("runs"), src.table("episodes")
        starts = P.toss_starts(src.table("modes"))
        landing = P.landing_points(src.table("truth"), starts, P.run_cups(runs), ep)
    cup = CFG.workspace.cup
    outer = cup.inner_radius_m + cup.wall_m + CFG.physics.ball_radius_m
    placed = landing[landing["outcome"] == "placed"]
    assert len(placed) == summ.outcomes["placed"]
    assert (placed["r_m"] < outer).all(), placed  # inside the cup only through its opening


def test_landing_point_and_meridian_of_a_known_flight():
    cups = pd.DataFrame([["r", 1.0, 2.0, -0.5, 0.08, 0.1, 0.005]], columns=P.CUP_COLUMNS)
    t = np.arange(0, 0.6, 0.01)
    x, y = 0.7 + 0.5 * t, 2.1 - 0.1 * t
    z = 1.0 - 0.5 * 9.81 * t ** 2  # crosses the rim plane z = -0.4 at t* = sqrt(2.8 / 9.81)
    ball = pd.DataFrame({"run_id": "r", "episode": 0, "t_ns": (t * 1e9).astype(np.int64), "x_m": x, "y_m": y,
                         "z_m": z})
    starts = pd.DataFrame({"run_id": ["r"], "episode": [0], "toss_t_ns": [0], "place_t_ns": [np.nan]})
    ep = pd.DataFrame({"run_id": ["r"], "episode": [0], "outcome": ["dropped"]})
    (row,) = P.landing_points(ball, starts, cups, ep).itertuples()
    ts = np.sqrt(2.8 / 9.81)
    assert row.t_s == pytest.approx(ts, abs=2e-4)  # linear interpolation over 10 ms of a parabola
    assert row.dx_m == pytest.approx(0.7 + 0.5 * ts - 1.0, abs=1e-4)
    assert row.dy_m == pytest.approx(2.1 - 0.1 * ts - 2.0, abs=1e-4)
    rho, h = P.meridian_arcs(ball, starts, cups)[("r", 0)]
    assert np.allclose(rho, np.hypot(x - 1.0, y - 2.0)) and np.allclose(h, z + 0.5)


def test_search_progress_keeps_the_first_best():
    cand = pd.DataFrame({"trial": [0, 1, 2, 3], "value": [0.5, 0.7, 0.7, 0.6], "rate": [0.5, 0.7, 0.7, 0.6],
                         "median_time_s": [3.0, 2.0, 1.0, 2.0]})
    prog = S.search_progress(cand)
    assert list(prog["best_value"]) == [0.5, 0.7, 0.7, 0.7] and list(prog["best_trial"]) == [0, 1, 1, 1]
    top = S.best_candidates(cand.assign(n=1), k=1)
    assert list(top["trial"]) == [1, 0]  # the best, then the base deployment's candidate


def test_the_search_section_draws_the_study(cup_runs, tmp_path):
    root, _ = cup_runs
    res = deploy(CFG, SPEC.spec, tmp_path / "study", trials=3, throws=2, seed=4)
    imp = json.loads((tmp_path / "study" / "importance.json").read_text())
    assert set(imp["importance"]) and imp["trials"] == 3
    r = build_report(open_source([str(root / "rec")]), tmp_path / "rep", search=[tmp_path / "study"])
    assert "search" in r.sections
    (rec,) = json.loads((tmp_path / "rep" / "summary.json").read_text())["search"]
    cand = pd.read_parquet(tmp_path / "study" / "candidates.parquet")
    assert rec["candidates"] == res.trials == 3 and rec["best_trial"] == res.best_trial
    assert rec["best_rate"] == pytest.approx(res.best_rate)
    assert rec["base_rate"] == pytest.approx(float(cand.loc[cand["trial"] == 0, "rate"].iloc[0]))
    assert {f"param.{k}" for k in rec["importance"]} == {c for c in cand.columns if c.startswith("param.")}
    page = Path(r.index).read_text()
    assert "Search progress" in page and "Parameter slices" in page


def test_a_refit_study_reads_with_its_parameters_only(tmp_path):
    from ingest.deploystudy import read_study
    from pipeline.deploy import DomainRefit

    plain = read_deployment(FIXTURES / "deployment_default.json").spec
    deploy(config_from_toml("frames = false"), plain, tmp_path / "s", trials=2, throws=2, seed=9,
           refit=DomainRefit(probes=200, seed=9))
    st = read_study(tmp_path / "s")
    assert "domains_fitted" in st.candidates.columns and "domains_fitted" not in st.parameters
    assert st.parameters and all(p.startswith("param.") for p in st.parameters)


def test_a_bad_search_folder_is_a_usage_error(cup_runs, tmp_path, capsys):
    root, _ = cup_runs
    rec = str(root / "rec")
    assert main(["report", rec, "--out", str(tmp_path / "r1"), "--search", str(tmp_path / "nope"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "dpp deploy output folder" in err and "Traceback" not in err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "candidates.parquet").write_bytes(b"not parquet")
    assert main(["report", rec, "--out", str(tmp_path / "r2"), "--search", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "candidates.parquet" in err and "Parquet" in err and "Traceback" not in err
