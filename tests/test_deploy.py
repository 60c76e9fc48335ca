"""Automatic deployment (issue 15, item 3): the search space, candidates, the score and
``dpp deploy`` (a tiny fixed-budget study, resumed)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pandas as pd
import pytest

from ingest.deployment import read_deployment
from ingest.stages.deploy import CANDIDATES, CHOSEN, STUDY, deploy
from pipeline import deploy as dp
from pipeline.deployment import dump_deployment, load_deployment
from pipeline.errors import DeploymentError
from pipeline.params import config_from_toml

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
BASE = read_deployment(FIXTURES / "deployment_cup.json").spec
CFG = config_from_toml((FIXTURES / "workspace_cup.toml").read_text())


def test_the_search_space_names_the_keys_of_the_laws_present():
    space = dp.search_space(BASE)
    assert {"toss.apex_m", "toss.pop_mps", "place.step_m", "palm.kp_radpm", "catch.apex_m", "juggle.apex_m"} <= set(space)
    assert "palm.apex_m" not in space and "toss.kp_radpm" not in space  # keys the law does not have
    assert all(lo < hi for lo, hi in space.values())


def test_a_candidate_replaces_the_named_keys_and_is_a_valid_file():
    c = dp.candidate(BASE, {"toss.apex_m": 0.55, "palm.kp_radpm": 0.2})
    by = {b.name: b for b in c.behaviours}
    assert by["toss"].apex_m == 0.55 and by["palm"].kp_radpm == 0.2
    assert by["catch"] == {b.name: b for b in BASE.behaviours}["catch"]  # the rest untouched
    with pytest.raises(DeploymentError, match="not searched"):
        dp.candidate(BASE, {"toss.kappa1_kgpj": 0.1})
    with pytest.raises(DeploymentError, match="apex_m"):
        dp.candidate(BASE, {"toss.apex_m": 50.0})


def test_palms_follow_through_is_searched_and_the_first_point_is_the_base():
    from pipeline.params import Robot

    assert "palm.follow_through_tau_s" in dp.search_space(BASE) and "catch.follow_through_tau_s" not in dp.search_space(BASE)
    c = dp.candidate(BASE, {"palm.follow_through_tau_s": 0.22})
    assert {b.name: b for b in c.behaviours}["palm"].follow_through_tau_s == 0.22
    assert '"follow_through_tau_s": 0.22' in dump_deployment(c)  # written to the candidate's file
    first = dp.base_point(BASE, Robot())
    assert set(first) == set(dp.search_space(BASE))
    assert dp.candidate(BASE, first) == BASE  # the first candidate is the base itself
    # a palm that leaves its follow-through to the robot starts the search at the robot's own
    loose = dataclasses.replace(BASE, behaviours=tuple(
        dataclasses.replace(b, follow_through_tau_s=None) if b.law == "palm" else b for b in BASE.behaviours))
    assert dp.base_point(loose, Robot(follow_through_tau_s=0.1))["palm.follow_through_tau_s"] == 0.1
    # the robot's own 0.03 s lies below SEARCH's range: the study's space is widened to hold it
    lo, hi = dp.SEARCH["palm"]["follow_through_tau_s"]
    robot = Robot()
    assert robot.follow_through_tau_s < lo
    assert dp.search_space(loose, robot)["palm.follow_through_tau_s"] == (robot.follow_through_tau_s, hi)
    assert dp.search_space(BASE, robot) == dp.search_space(BASE)  # a base inside the ranges: unchanged
    first = dp.base_point(loose, robot)
    assert all(a <= first[k] <= b for k, (a, b) in dp.search_space(loose, robot).items())


def test_a_study_resumes_only_with_its_search_space(tmp_path, monkeypatch):
    from pipeline.errors import ConfigError

    deploy(CFG, BASE, tmp_path / "s", trials=1, throws=2, seed=3)
    monkeypatch.setitem(dp.SEARCH, "palm", {"kp_radpm": (0.1, 0.6), "kd_radspm": (0.1, 0.5)})
    with pytest.raises(ConfigError, match="started with space"):
        deploy(CFG, BASE, tmp_path / "s", trials=2, throws=2, seed=3)


def test_a_study_of_some_keys_searches_only_those_and_refuses_unknown_ones(tmp_path):
    from pipeline.errors import ConfigError

    keys = ("palm.kp_radpm", "palm.follow_through_tau_s")
    deploy(CFG, BASE, tmp_path / "k", trials=2, throws=2, seed=3, keys=keys)
    table = pd.read_parquet(tmp_path / "k" / CANDIDATES)
    assert sorted(c for c in table.columns if c.startswith("param.")) == sorted(f"param.{k}" for k in keys)
    chosen = read_deployment(tmp_path / "k" / CHOSEN).spec
    by, base = {b.name: b for b in chosen.behaviours}, {b.name: b for b in BASE.behaviours}
    assert by["palm"].kd_radspm == base["palm"].kd_radspm and by["toss"] == base["toss"]  # the rest kept
    with pytest.raises(ConfigError, match="started with space"):
        deploy(CFG, BASE, tmp_path / "k", trials=3, throws=2, seed=3)  # resumed with every key
    with pytest.raises(ConfigError, match=r"--keys: \['palm.apex_m'\]"):
        deploy(CFG, BASE, tmp_path / "u", trials=1, throws=2, seed=3, keys=("palm.apex_m",))


def test_the_score_puts_one_more_success_before_any_time_gain():
    slow = dp.score(CFG, [(0, "placed", 29.0), (1, "placed", 29.0), (2, "dropped", 3.0)])
    fast = dp.score(CFG, [(0, "placed", 0.5), (1, "dropped", 2.0), (2, "dropped", 3.0)])
    assert slow.value > fast.value and slow.successes == 2 and slow.median_time_s == 29.0
    quicker = dp.score(CFG, [(0, "placed", 20.0), (1, "placed", 20.0), (2, "dropped", 3.0)])
    assert quicker.value > slow.value  # same successes: the shorter median time wins
    none = dp.score(CFG, [(0, "dropped", 1.0)])
    assert none.value == 0.0 and math.isnan(none.median_time_s)
    assert dp.task_success(CFG) == "placed" and dp.task_success(CFG.__class__()) == "success"


def test_the_time_to_goal_objective_counts_time_at_equal_success_and_a_failure_as_the_timeout():
    t = CFG.episode.timeout_s
    rows = [(0, "placed", 6.0), (1, "placed", 9.0), (2, "dropped", 3.0)]
    sc = dp.score(CFG, rows, "time-to-goal")
    assert sc.value == pytest.approx(((1 - 6.0 / t) + (1 - 9.0 / t) + 0.0) / 3)  # by hand
    assert (sc.successes, sc.median_time_s) == (2, 7.5)  # the same counts as the default objective
    faster = dp.score(CFG, [(0, "placed", 5.0), (1, "placed", 6.0), (2, "dropped", 3.0)], "time-to-goal")
    assert faster.value > sc.value
    # one more success is worth more than any time gain a failure could hide behind
    more = dp.score(CFG, [(0, "placed", 6.0), (1, "placed", 9.0), (2, "placed", 0.5 * t)], "time-to-goal")
    assert more.value > faster.value
    with pytest.raises(DeploymentError, match="objective"):
        dp.score(CFG, rows, "fastest")


def test_a_study_resumes_only_with_its_objective(tmp_path):
    from pipeline.errors import ConfigError

    deploy(CFG, BASE, tmp_path / "t", trials=1, throws=2, seed=3, objective="time-to-goal")
    with pytest.raises(ConfigError, match="started with objective = 'time-to-goal', not None"):
        deploy(CFG, BASE, tmp_path / "t", trials=2, throws=2, seed=3)
    deploy(CFG, BASE, tmp_path / "d", trials=1, throws=2, seed=3)
    with pytest.raises(ConfigError, match="started with objective = None, not 'time-to-goal'"):
        deploy(CFG, BASE, tmp_path / "d", trials=2, throws=2, seed=3, objective="time-to-goal")


def test_a_fixed_budget_study_records_every_candidate_and_resumes(tmp_path):
    out = tmp_path / "deploy"
    r = deploy(CFG, BASE, out, trials=2, throws=2, seed=3)
    assert (r.trials, r.ran) == (2, 2)
    table = pd.read_parquet(out / CANDIDATES)
    assert list(table["trial"]) == [0, 1] and set(table["n"]) == {2}
    first = table.iloc[0]
    assert first["param.toss.apex_m"] == {b.name: b for b in BASE.behaviours}["toss"].apex_m  # the base first
    chosen, _sha = load_deployment((out / CHOSEN).read_text())
    assert json.loads((out / CHOSEN).read_text())["evidence"]["trials"] == 2
    assert [b.name for b in chosen.behaviours] == [b.name for b in BASE.behaviours]
    again = deploy(CFG, BASE, out, trials=3, throws=2, seed=3)  # resumed: only the missing trial runs
    assert (again.trials, again.ran) == (3, 1)
    assert list(pd.read_parquet(out / CANDIDATES)["trial"]) == [0, 1, 2]
    kept = {n: (out / n).stat().st_mtime_ns for n in (CANDIDATES, CHOSEN)}
    done = deploy(CFG, BASE, out, trials=3, throws=2, seed=3)
    assert done.ran == 0 and (out / STUDY).exists()
    assert {n: (out / n).stat().st_mtime_ns for n in (CANDIDATES, CHOSEN)} == kept  # a finished search writes nothing


def test_candidates_score_the_same_on_two_worker_processes(tmp_path):
    one = deploy(CFG, BASE, tmp_path / "one", trials=1, throws=4, seed=5)
    two = deploy(CFG, BASE, tmp_path / "two", trials=1, throws=4, seed=5, workers=2)
    assert (one.best_value, one.best_rate) == (two.best_value, two.best_rate)
    cols = ["trial", "n", "successes", "rate", "median_time_s", "value"]
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "one" / CANDIDATES)[cols],
                                  pd.read_parquet(tmp_path / "two" / CANDIDATES)[cols])


def test_the_local_ray_gives_the_same_candidates_as_the_local_pool(tmp_path):
    """dpp deploy's throws as Ray tasks (a local Ray here; a cluster with ray_address) score
    every candidate exactly as the local process pool does."""
    pytest.importorskip("ray")
    pool = deploy(CFG, BASE, tmp_path / "pool", trials=2, throws=4, seed=5, workers=2)
    ray = deploy(CFG, BASE, tmp_path / "ray", trials=2, throws=4, seed=5, workers=2, executor="ray")
    assert (pool.best_trial, pool.best_value) == (ray.best_trial, ray.best_value)
    a, b = (pd.read_parquet(tmp_path / d / CANDIDATES).drop(columns="wall_s") for d in ("pool", "ray"))
    assert len(a) == 2
    pd.testing.assert_frame_equal(a, b)
    assert (tmp_path / "pool" / CHOSEN).read_text() == (tmp_path / "ray" / CHOSEN).read_text()


@pytest.mark.parametrize("name,base", [("deployment_searched_plain.json", "deployment_default.json"),
                                       ("deployment_searched_beam.json", None),
                                       ("deployment_searched_plain_absorb.json", None),
                                       ("deployment_searched_beam_fitted.json", None)])
def test_the_shipped_searched_deployments_are_candidates_of_the_search(name, base):
    from pipeline.params import Robot

    doc = json.loads((FIXTURES / name).read_text())
    searched = read_deployment(FIXTURES / name).spec
    space = dp.search_space(searched)
    values = dp.base_point(searched, Robot())
    assert all(lo <= values[k] <= hi for k, (lo, hi) in space.items())  # inside the searched ranges
    ev = doc["evidence"]
    assert ev["search"] == "optuna TPE" and ev["best_trial"] != ev["base_trial"] == 0  # the search beat its base
    if base is not None:  # the same deployment as the base but for the searched keys
        assert dp.candidate(read_deployment(FIXTURES / base).spec, values) == searched


def test_fit_domains_refits_each_bounded_behaviour_from_its_probes():
    from pipeline.domainfit import chain_floor, fit_behaviour, probe_behaviour
    from pipeline.fit import FitConfig

    plain = read_deployment(FIXTURES / "deployment_default.json").spec
    cfg = config_from_toml("frames = false")
    spec, what = dp.fit_domains(plain, cfg, dp.DomainRefit(probes=400, seed=9, target=0.9))
    assert set(what) == {"palm", "catch"}  # juggle's domain is unbounded: nothing to fit
    by = {b.name: b for b in spec.behaviours}
    for name, how in what.items():  # the same fit done by hand from the same probes
        probes = probe_behaviour(plain, name, cfg, 400, 9)
        shape = ("eta_jpkg",) if name == "palm" else ("eta_jpkg", "phi_m", "kappa_mps")
        if how == "fitted":
            box, _ = fit_behaviour(probes, shape, FitConfig(target=0.9), chain_floor(plain, name, cfg))
            assert by[name].domain.upper() == box.upper()
        else:
            assert how.startswith("kept: ") and by[name].domain == {b.name: b for b in plain.behaviours}[name].domain
    assert "fitted" in what.values()


def test_a_refit_study_records_fitted_candidates_and_refuses_other_settings(tmp_path):
    from pipeline.errors import ConfigError

    plain = read_deployment(FIXTURES / "deployment_default.json").spec
    cfg = config_from_toml("frames = false")
    refit = dp.DomainRefit(probes=400, seed=9, target=0.9)
    res = deploy(cfg, plain, tmp_path / "s", trials=2, throws=3, seed=9, refit=refit)
    cand = pd.read_parquet(tmp_path / "s" / CANDIDATES)
    assert len(cand) == 2 and (cand["domains_fitted"] >= 1).all()
    chosen = read_deployment(tmp_path / "s" / CHOSEN).spec
    # the chosen file carries the best candidate's fitted domains, not the base's
    expected, _ = dp.fit_domains(dp.candidate(plain, _best_params(tmp_path / "s" / CANDIDATES, res.best_trial)), cfg,
                                 refit)
    assert chosen == expected
    assert "fitted for every candidate" in json.loads((tmp_path / "s" / CHOSEN).read_text())["evidence"]["domains"]
    base_scored, _ = dp.fit_domains(plain, cfg, refit)  # trial 0: the base, refitted by the same rule
    assert read_deployment(tmp_path / "s" / "base_deployment.json").spec == base_scored
    with pytest.raises(ConfigError, match="started with refit"):
        deploy(cfg, plain, tmp_path / "s", trials=3, throws=3, seed=9)  # resumed without the refit


def _best_params(path, trial: int) -> dict:
    row = pd.read_parquet(path).set_index("trial").loc[trial]
    return {k[len("param."):]: float(v) for k, v in row.items() if k.startswith("param.")}


def _spec_differences(got, want, path: str = "") -> list[str]:
    """Where two deployment specs differ: every field equal, floats within 1e-9 relative (a
    domain edge is a probe's feature, whose last bits follow the CPU's vector math: the README's
    determinism note); anything else exactly."""
    if dataclasses.is_dataclass(want) and type(got) is type(want):
        return [d for f in dataclasses.fields(want)
                for d in _spec_differences(getattr(got, f.name), getattr(want, f.name), f"{path}.{f.name}")]
    if isinstance(want, (tuple, list)) and isinstance(got, (tuple, list)) and len(got) == len(want):
        return [d for i, (g, w) in enumerate(zip(got, want)) for d in _spec_differences(g, w, f"{path}[{i}]")]
    if isinstance(want, float) and isinstance(got, float):
        same = (math.isnan(got) and math.isnan(want)) or math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12)
        return [] if same else [f"{path}: {got!r}, shipped {want!r}"]
    return [] if got == want else [f"{path}: {got!r}, shipped {want!r}"]


def assert_same_spec(got, want, name: str) -> None:
    bad = _spec_differences(got, want)
    assert not bad, f"the refit differs from {name}: {bad}"


def test_the_spec_comparison_passes_last_bits_and_catches_a_moved_edge():
    spec = read_deployment(FIXTURES / "deployment_default_fitted.json").spec
    b = spec.behaviours[0]
    box = b.domain
    last_bits = dataclasses.replace(box, eta_jpkg=math.nextafter(box.eta_jpkg, math.inf))
    moved = dataclasses.replace(box, eta_jpkg=box.eta_jpkg * (1 + 1e-6))
    with_box = lambda d: dataclasses.replace(spec, behaviours=(dataclasses.replace(b, domain=d),) + spec.behaviours[1:])
    assert _spec_differences(with_box(last_bits), spec) == []
    assert _spec_differences(with_box(moved), spec) == [f".behaviours[0].domain.eta_jpkg: {moved.eta_jpkg!r}, shipped {box.eta_jpkg!r}"]
    assert _spec_differences(dataclasses.replace(spec, behaviours=spec.behaviours[1:]), spec) != []


@pytest.mark.parametrize("source,config,seed,pair", [
    ("deployment_default.json", None, 4, (("deployment_searched_plain_fitted.json", 26),
                                          ("deployment_default_fitted.json", 0))),
    ("deployment_default.json", None, 8, (("deployment_searched_plain_absorb.json", 29),
                                          ("deployment_default_fitted_seed8.json", 0))),
    ("deployment_safe.json", "workspace_beam.toml", 10, (("deployment_searched_beam_fitted.json", 13),
                                                         ("deployment_safe_fitted_seed10.json", 0)))])
def test_the_shipped_fitted_pairs_are_the_search_and_its_base_refitted_by_one_rule(source, config, seed, pair):
    """Each shipped searched file with fitted domains (dpp deploy --fit-probes 1000 --seed S
    --objective time-to-goal, its best trial) and its base (that search's trial 0): each is the
    source deployment's laws with the searched keys set, and its domains are exactly the refit
    of those laws from the same probes (README); trial 0 is the hand-tuned laws (the passive
    palm, absorb_kappa 0)."""
    from pipeline.params import Robot

    plain = read_deployment(FIXTURES / source).spec
    cfg = dataclasses.replace(config_from_toml("" if config is None else (FIXTURES / config).read_text()), frames=False)
    refit = dp.DomainRefit(probes=1000, seed=seed, target=0.9, pokes_hz=cfg.pokes.rate_hz)
    for name, trial in pair:
        shipped = read_deployment(FIXTURES / name).spec
        ev = json.loads((FIXTURES / name).read_text())["evidence"]
        assert ev.get("best_trial", ev.get("trial")) == trial and f"seed {seed}," in ev["domains"]
        laws = dp.candidate(plain, dp.base_point(shipped, Robot()))
        assert_same_spec(dp.fit_domains(laws, cfg, refit)[0], shipped, name)
    base = read_deployment(FIXTURES / pair[1][0]).spec
    assert dp.base_point(base, Robot()) == dp.base_point(plain, Robot())  # trial 0 is the hand-tuned laws
    assert base.behaviours[0].absorb_kappa == 0.0
