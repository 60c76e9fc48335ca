"""dpp report: statistics tables, escaping, sections present or left out with a note, CLI."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dpp.cli import main
from reports import tables as T
from reports.html import REPORT_STEPS, build_report, json_for_script
from reports.source import MemorySource, open_source
from test_report_data import XSS, make_dataset, make_xss_recording


# --------------------------------------------------------------------------------------
# statistics on hand-made tables


def _modes(episode_modes: dict[int, list[int]], dt_ns: int = 100_000_000) -> pd.DataFrame:
    rows = []
    for ep, ms in episode_modes.items():
        for i, m in enumerate(ms):
            rows.append({"run_id": "r", "episode": ep, "t_ns": i * dt_ns, "mode": m})
    return pd.DataFrame(rows)


def test_switch_stats_counts_transitions_dwell_and_time():
    # episode 0: juggle x3, catch x2, palm x5; episode 1: juggle, catch, juggle, catch, palm
    m = _modes({0: [0, 0, 0, 1, 1, 2, 2, 2, 2, 2], 1: [0, 1, 0, 1, 2]})
    st = T.switch_stats(m)
    assert st.n_switches == 2 + 4
    tr = np.array(st.transitions)
    assert tr[0, 1] == 3 and tr[1, 2] == 2 and tr[1, 0] == 1 and tr.sum() == 6
    assert st.per_episode["values"][:5] == [0, 1, 2, 3, 4] and st.per_episode["counts"][2] == 1
    assert st.per_episode["counts"][4] == 1
    assert math.isclose(sum(st.time_share_s.values()), 1.5)  # 15 samples x 0.1 s
    d = st.dwell.set_index("mode")
    assert d.loc["juggle", "intervals"] == 3 and d.loc["palm", "intervals"] == 2
    # dwells under 0.1 s that a switch ended: none (every dwell lasts >= one 0.1 s step)
    assert d["short_lt_0.1s"].sum() == 0


def test_relabel_audit_finds_spurious_switches_and_causes():
    n = 40
    t = np.arange(n) * 16_666_667
    online = np.zeros(n, int)
    online[10:14] = 1  # a brief catch that the relabelled trace never takes: spurious
    online[25:] = 1  # a switch that the relabelled trace takes 2 samples later: latency
    relab = np.zeros(n, int)
    relab[27:] = 1
    df = pd.DataFrame({"run_id": "r", "episode": 0, "t_ns": t, "mode_online": online, "mode_relabelled": relab})
    df["agree"] = df.mode_online == df.mode_relabelled
    df["cause"] = np.where(df.agree, None, np.where(df.t_ns < t[20], "observer error", "latency"))
    a = T.relabel_audit(df)
    assert a.n_online_switches == 3  # 0->1, 1->0, 0->1
    # the switch into the brief catch is spurious; the return to juggle agrees with the
    # relabelled mode, and the late switch is within the 50 ms tolerance
    assert a.n_spurious == 1
    assert a.spurious_per_episode["spurious_switches"].tolist() == [1]
    causes = a.by_cause.set_index("cause")["samples"].to_dict()
    assert causes == {"observer error": 4, "latency": 2}
    assert math.isclose(a.agreement, (n - 6) / n)
    assert np.array(a.confusion)[1, 0] == 6


def test_overview_success_interval_and_time_to_rest():
    runs = pd.DataFrame({"run_id": ["a", "b"], "source": ["sim", "rig"], "duration_s": [10.0, 5.0],
                         "path": ["x", "y"]})
    ep = pd.DataFrame({"run_id": ["a"] * 3 + ["b"] * 2, "episode": [0, 1, 2, 0, 1],
                       "outcome": ["success", "success", "dropped", "success", "timeout"],
                       "time_to_rest_s": [2.0, 4.0, np.nan, 3.0, np.nan], "complete": [True] * 5})
    ov = T.overview(runs, ep)
    assert ov.n_episodes == 5 and ov.successes == 3 and ov.outcomes["dropped"] == 1
    assert ov.outcomes["out_of_reach"] == 0  # every outcome is listed, also with no episode
    lo, hi = ov.success_interval
    assert lo < 0.6 < hi and ov.time_to_rest["median_s"] == 3.0
    assert ov.sources == {"sim": 1, "rig": 1}
    assert ov.per_run.set_index("run_id").loc["a", "successes"] == 2


def test_estimate_errors_are_zero_for_a_perfect_estimate_and_grow_with_noise():
    t = np.arange(200) * 16_666_667
    truth = pd.DataFrame({"run_id": "r", "episode": 0, "t_ns": t, "x_m": 0.6, "y_m": 0.0,
                          "z_m": 0.5 - 0.5 * 9.81 * (t / 1e9) ** 2, "vx_mps": 0.0, "vy_mps": 0.0,
                          "vz_mps": -9.81 * t / 1e9})
    noisy = truth.copy()
    noisy["z_m"] += np.random.default_rng(1).normal(0, 0.003, len(t))
    imp = pd.DataFrame({"run_id": ["r"], "episode": [0], "t_ns": [t[50]]})
    es = T.estimate_errors(truth, {"perfect": truth, "noisy": noisy}, imp)
    s = es.summary.set_index("estimator")
    assert s.loc["perfect", "pos_rmse_m"] == 0 and s.loc["perfect", "vel_rmse_mps"] == 0
    assert 0.002 < s.loc["noisy", "pos_rmse_m"] < 0.004
    assert sum(es.curve["noisy"]["n"]) == 25 + 5  # samples within 0.5 s after the impact, ~30
    assert es.ecdf["noisy"]["p"][0] == 0 and es.ecdf["noisy"]["p"][-1] == 1


def _close(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15)
    return a == b


def test_errors_added_run_by_run_equal_one_pass_over_all_runs():
    """The report streams the errors in batches of runs (ErrorAccumulator): the same figures."""
    rng = np.random.default_rng(4)
    t = np.arange(120) * 16_666_667
    truths, obs, imps = [], [], []
    for r in range(5):
        for ep in range(2):
            tr = pd.DataFrame({"run_id": f"r{r}", "episode": ep, "t_ns": t, "x_m": 0.6, "y_m": 0.01 * r,
                               "z_m": 0.5 - 0.5 * 9.81 * (t / 1e9) ** 2, "vx_mps": 0.0, "vy_mps": 0.0,
                               "vz_mps": -9.81 * t / 1e9})
            ob = tr.copy()
            ob[["x_m", "z_m", "vz_mps"]] += rng.normal(0, 0.004 * (r + 1), (len(t), 3))
            ob["valid"] = rng.uniform(size=len(t)) > 0.1
            truths.append(tr)
            obs.append(ob)
            imps.append(pd.DataFrame({"run_id": [f"r{r}"], "episode": [ep], "t_ns": [t[10 * (r + 1)]]}))
    truth, ob, imp = (pd.concat(x, ignore_index=True) for x in (truths, obs, imps))
    kinds = {f"r{r}": "probe palm" if r % 2 else "throws" for r in range(5)}
    whole = T.estimate_errors(truth, {"observer": ob, "perfect": truth}, imp, run_kinds=kinds)
    acc = T.ErrorAccumulator()
    for r in (3, 0, 4, 1, 2):
        sel = lambda df: df[df["run_id"] == f"r{r}"]  # noqa: E731
        acc.add(sel(truth), {"observer": sel(ob), "perfect": sel(truth)}, sel(imp), kinds)
    part = acc.result()
    assert whole.n_runs == part.n_runs == 5 and whole.own_samples == part.own_samples
    for a, b in ((whole.summary, part.summary), (whole.breakdown, part.breakdown)):
        assert list(a.columns) == list(b.columns) and len(a) == len(b) > 0
        for ra, rb in zip(a.to_dict("records"), b.to_dict("records")):
            assert all(_close(ra[k], rb[k]) for k in ra), (ra, rb)
    assert set(whole.breakdown["group"]) == {"probe palm", "throws"}
    for name in ("observer", "perfect"):
        assert whole.curve[name]["n"] == part.curve[name]["n"]
        assert all(_close(x, y) for x, y in zip(whole.curve[name]["pos"], part.curve[name]["pos"]))
        assert whole.ecdf[name] == part.ecdf[name]


def test_errors_in_batches_compare_only_samples_every_estimator_has():
    """Runs without a re-estimate add no compared sample, whichever batch they fall in."""
    rng = np.random.default_rng(5)
    t = np.arange(90) * 16_666_667
    truth = pd.concat([pd.DataFrame({"run_id": f"r{r}", "episode": 0, "t_ns": t, "x_m": 0.6, "y_m": 0.0,
                                     "z_m": 0.5 - 0.5 * 9.81 * (t / 1e9) ** 2, "vx_mps": 0.0, "vy_mps": 0.0,
                                     "vz_mps": -9.81 * t / 1e9}) for r in range(4)], ignore_index=True)
    ob = truth.assign(z_m=truth["z_m"] + rng.normal(0, 0.005, len(truth)), valid=True)
    st = truth[truth["run_id"].isin(["r0", "r2"])].assign(x_m=lambda d: d["x_m"] + rng.normal(0, 0.002, len(d)))
    whole = T.estimate_errors(truth, {"observer": ob, "states": st}, None)
    sel = lambda df, r: df[df["run_id"] == r]  # noqa: E731
    for required, same in ((["observer", "states"], True), (None, False)):
        acc = T.ErrorAccumulator(estimators=required)
        for r in ("r0", "r1", "r2", "r3"):
            acc.add(sel(truth, r), {"observer": sel(ob, r), "states": sel(st, r)}, None)
        part = acc.result()
        a, b = whole.summary.set_index("estimator"), part.summary.set_index("estimator")
        assert a.loc["states", "samples"] == b.loc["states", "samples"] == 2 * len(t)
        assert (a.loc["observer", "samples"] == b.loc["observer", "samples"]) == same
        if same:
            assert all(_close(float(a.loc[n, c]), float(b.loc[n, c])) for n in a.index for c in a.columns
                       if c.endswith(("_m", "_mps")))
        assert part.own_samples == whole.own_samples


def test_fit_curves_rate_band_and_shell():
    rng = np.random.default_rng(0)
    eta = rng.uniform(0, 4, 4000)
    inv = pd.DataFrame({"behaviour": "palm", "eta_jpkg": eta, "phi_m": 0.0, "kappa_mps": 0.0,
                        "success": rng.uniform(size=eta.size) < np.where(eta < 2, 0.98, 0.2)})
    c = T.fit_curves(inv, {"k1_jpkg": 2.0, "k2_m": 0.06, "k3_mps": 0.25, "k4_jpkg": 9.0})["k1_jpkg"]
    x, rate, lo, hi = (np.asarray(c[k], float) for k in ("x", "rate", "lo", "hi"))
    inside = (x > 0.5) & (x < 1.9)
    assert np.all(rate[inside] > 0.93) and np.all(rate[x > 3.5] < 0.75)
    ok = np.isfinite(lo)
    assert np.all(lo[ok] <= rate[ok]) and np.all(rate[ok] <= hi[ok])
    sh = np.asarray(c["shell_rate"], float)
    assert np.nanmin(sh[x > 3]) < 0.4  # the shell of a too-large domain is bad even if the whole is not
    assert c["chosen"] == 2.0 and c["label"] == "K1"
    # invocations that start inside their target are not evidence: failing ones added there
    # change nothing
    extra = pd.DataFrame({"behaviour": "palm", "eta_jpkg": rng.uniform(0, 1.5, 500), "phi_m": 0.0,
                          "kappa_mps": 0.0, "success": False, "starts_in_target": True})
    both = pd.concat([inv.assign(starts_in_target=False), extra], ignore_index=True)
    c2 = T.fit_curves(both, {"k1_jpkg": 2.0})["k1_jpkg"]
    assert c2["n"] == c["n"] and c2["rate"] == c["rate"]


def test_deployments_from_evaluate_and_simulate_results():
    ev = {"A": {"name": "A", "episodes": 10, "outcomes": {"success": 9, "dropped": 1}, "success_rate": 0.9,
                "success_interval": [0.6, 0.98], "median_time_to_rest_s": 3.0, "time_to_rest_quartiles_s": [2, 4],
                "switches_per_episode": 4.0, "thresholds": "a.json"},
          "B": {"name": "B", "episodes": 10, "outcomes": {"success": 7, "dropped": 3}, "success_rate": 0.7,
                "success_interval": [0.4, 0.9], "median_time_to_rest_s": 3.5}, "paired": {"mcnemar_p": 0.5}}
    deps, paired = T.deployments_from_json(ev, "e.json")
    assert [d["label"] for d in deps] == ["e.json A", "e.json B"] and paired["mcnemar_p"] == 0.5
    assert deps[0]["ttr_q25_s"] == 2 and math.isnan(deps[1]["ttr_q25_s"])
    sim = {"episodes": 4, "outcomes": {"success": 3, "timeout": 1}, "success_rate": 0.75,
           "success_interval": [0.3, 0.95], "median_time_to_rest_s": 5.0}
    deps, paired = T.deployments_from_json(sim, "s.json")
    assert len(deps) == 1 and paired is None and deps[0]["episodes"] == 4
    with pytest.raises(ValueError, match="not a dpp evaluate or simulate result"):
        T.deployments_from_json({"x": 1}, "bad.json")


def test_json_in_script_cannot_close_the_block():
    s = json_for_script({"a": XSS[2], "b": "<!-- & -->", "c": float("nan")})
    assert "<" not in s and ">" not in s and "&" not in s
    assert json.loads(s) == {"a": XSS[2], "b": "<!-- & -->", "c": None}


# --------------------------------------------------------------------------------------
# whole reports


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    d = make_dataset(root)
    d["xss"] = make_xss_recording(root)
    d["root"] = root
    return d


def _text(html_text: str) -> str:
    return re.sub(r"<[^>]+>", " ", html_text)


def test_full_report_has_every_section_and_figure(data, tmp_path):
    r = build_report(open_source(data["ds"]), tmp_path / "rep", fit=data["fit"], compare=[data["eval"]])
    assert r.missing_sections == []
    assert r.sections == ["overview", "traces", "switches", "errors", "fits", "compare", "about"]
    page = Path(r.index).read_text()
    for sid in r.sections:
        assert f'<section id="{sid}"' in page and f'href="#{sid}"' in page
    for fid in r.figures:  # every figure: a container, its data, a caption, a TOC entry
        assert f'<figure id="{fid}"' in page and f'id="{fid}-data"' in page and f'href="#{fid}"' in page
    assert page.count("<figcaption>") >= len(r.figures) and len(r.figures) >= 20
    # the traced episodes include the episode with the spurious switch of the test data
    assert any("spurious" in why for _, _, why in r.traced_episodes)
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["overview"]["episodes"] == 10 and summary["relabel"]["spurious_switches"] >= 1
    est = {e["estimator"]: e for e in summary["errors"]}
    assert est["re-estimated"]["pos_rmse_m"] < est["online observer"]["pos_rmse_m"]
    # no network: every script and stylesheet is a relative file beside the page
    srcs = re.findall(r'(?:src|href)="([^"#]+)"', page)
    assert srcs and all(not re.match(r"^[a-z]+:", s) for s in srcs), srcs
    assert "Content-Security-Policy" in page
    for a in ("plotly-cartesian.min.js", "report.js", "report.css"):
        assert (tmp_path / "rep" / "assets" / a).stat().st_size > 0
    # assets are written once: a second build into the same folder leaves them untouched
    before = (tmp_path / "rep" / "assets" / "plotly-cartesian.min.js").stat().st_mtime_ns
    ticks = []  # the CLI's progress bar: one tick per step, REPORT_STEPS in all
    build_report(open_source(data["ds"]), tmp_path / "rep", progress=ticks.append)
    assert ticks == [1] * REPORT_STEPS
    assert (tmp_path / "rep" / "assets" / "plotly-cartesian.min.js").stat().st_mtime_ns == before


def test_error_section_streamed_one_run_at_a_time_is_the_same(data, tmp_path, monkeypatch):
    from reports.sections import errors as error_section

    def errors_of(folder):
        build_report(open_source(data["ds"]), folder)
        s = json.loads((folder / "summary.json").read_text())
        return s["errors"], s["errors_breakdown"]

    whole = errors_of(tmp_path / "a")
    monkeypatch.setattr(error_section, "BATCH_RUNS", 1)
    part = errors_of(tmp_path / "b")
    assert len(whole[0]) == 2 and whole[0][0]["runs"] >= 2  # both estimators, several runs
    for a, b in zip(whole, part):
        assert len(a) == len(b)
        for ra, rb in zip(a, b):
            assert ra.keys() == rb.keys() and all(_close(ra[k], rb[k]) for k in ra), (ra, rb)


def test_error_section_compares_the_observer_alone_when_no_state_is_supported(data, tmp_path, monkeypatch):
    """A re-estimate with no measured or bridged state anywhere is left out, as one pass did
    (the test data's states, made without a support column, are marked extrapolated here)."""
    from reports.source import DatasetSource

    table, columns = DatasetSource.table, DatasetSource.columns

    def extrapolated_only(self, name, runs=None, episodes=None, columns=None):
        want = [c for c in columns if c != "support"] if columns is not None else None
        df = table(self, name, runs=runs, episodes=episodes, columns=want)
        return df.assign(support="extrapolated") if name == "states" and df is not None else df

    def with_support(self, name):
        return columns(self, name) + (["support"] if name == "states" else [])

    monkeypatch.setattr(DatasetSource, "table", extrapolated_only)
    monkeypatch.setattr(DatasetSource, "columns", with_support)
    build_report(open_source(data["ds"]), tmp_path / "rep")
    errors = json.loads((tmp_path / "rep" / "summary.json").read_text())["errors"]
    assert [e["estimator"] for e in errors] == ["online observer"] and errors[0]["samples"] > 100


def test_missing_tables_leave_sections_out_with_a_note(data, tmp_path):
    # recordings read directly: no derived tables, no fit, nothing to compare
    r = build_report(open_source([data["nf"]]), tmp_path / "rep")
    assert set(r.missing_sections) == {"compare"}
    page = Path(r.index).read_text()
    text = _text(page)
    assert "No relabel table: run dpp estimate and dpp relabel" in text
    assert "No invocations table" in text and "No deployments to compare" in text
    assert "No re-estimated states (table states)" in text
    # a rig-like source (no truth) leaves the error section out
    with open_source([str(sorted(Path(data["nf"]).glob("*.mcap"))[0])]) as one:
        tabs = {n: one.table(n) for n in one.names() if n != "truth"}
    tabs["runs"]["source"] = "rig"
    r2 = build_report(MemorySource(tabs, "rig"), tmp_path / "rig")
    assert "errors" in r2.missing_sections
    assert "No simulated runs with ground truth" in _text(Path(r2.index).read_text())


def test_runs_selection_by_prefix(data, tmp_path):
    src = open_source(data["ds"])
    rid = src.table("runs")["run_id"].iloc[0]
    r = build_report(src, tmp_path / "one", runs=[rid[:6]])
    n = int((src.table("episodes")["run_id"] == rid).sum())
    assert r.n_episodes == n
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="no run id starts with"):
        build_report(src, tmp_path / "none", runs=["zzzz"])


def test_untrusted_strings_are_escaped_in_the_page(data, tmp_path):
    xss = data["xss"]
    evil_cmp = tmp_path / (XSS[1] + ".json")
    evil_cmp.write_text(Path(data["eval"]).read_text())
    r = build_report(open_source([xss]), tmp_path / "rep", compare=[evil_cmp])
    page = Path(r.index).read_text()
    for s in XSS:
        assert s not in page  # never written raw
    assert html_escaped(XSS[0]) in page and html_escaped(XSS[1]) in page
    # parse the page: the only elements are the report's own (no <img>, no event handler
    # attribute, no script but the two assets and the JSON data blocks)
    tags = _tags(page)
    assert not [t for t, _ in tags if t == "img"]
    assert not [(t, a) for t, attrs in tags for a, _ in attrs if a.lower().startswith("on")]
    scripts = [dict(attrs) for t, attrs in tags if t == "script"]
    assert all(sc.get("src") in ("assets/plotly-cartesian.min.js", "assets/report.js") or sc.get("type") == "application/json"
               for sc in scripts), scripts
    # the JSON blocks decode back to the untrusted strings (shown as text by plotly)
    blocks = re.findall(r'<script type="application/json" id="[^"]+">(.*?)</script>', page, flags=re.S)
    assert blocks and all(json.loads(b) is not None for b in blocks)


def _tags(page: str) -> list[tuple[str, list[tuple[str, str | None]]]]:
    from html.parser import HTMLParser

    out = []

    class P(HTMLParser):
        def handle_starttag(self, tag, attrs):
            out.append((tag, attrs))

    P().feed(page)
    return out


def html_escaped(s: str) -> str:
    import html

    return html.escape(s, quote=True)


# --------------------------------------------------------------------------------------
# CLI


def test_cli_report_json_and_errors(data, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["report", str(data["ds"]), "--out", str(out), "--fit", str(data["fit"]), "--compare",
               str(data["eval"]), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["index"] == str(out / "index.html") and res["missing_sections"] == []
    assert res["size_bytes"] < 20e6
    assert main(["report", str(tmp_path / "nope"), "--out", str(out)]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["report", str(data["ds"]), "--out", str(out), "--compare", str(bad)]) == 2
    bad.write_text('{"x": 1}')
    assert main(["report", str(data["ds"]), "--out", str(out), "--compare", str(bad)]) == 2
    assert main(["report", str(data["ds"]), "--out", str(out), "--fit", str(tmp_path / "missing.json")]) == 2
    lenient = tmp_path / "lenient.json"  # K1-K4 without the document's format: refused by the one strict reader
    lenient.write_text('{"thresholds": {"K1": 8.0, "K2": 0.1, "K3": 0.5, "K4": 2.0}}')
    assert main(["report", str(data["ds"]), "--out", str(out), "--fit", str(lenient)]) == 2
    err = capsys.readouterr().err
    assert f"{lenient}: " in err and "format" in err
    assert "no such file or folder" in err and "not JSON" in err and "not a dpp evaluate or simulate" in err
    assert main(["report", str(data["ds"]), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"report: {out / 'index.html'}" in printed and "note:" in printed
