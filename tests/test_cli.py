"""The command line as a user meets it: strict JSON from every --json, no abbreviated
flags, close-match suggestions, help texts, argument errors before file errors, failed
commands that leave no output folder, the packaged defaults, and simulate --resume after
a SIGKILL (byte-identical to an uninterrupted run)."""

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dpp.cli import build_parser, main
from dpp.resources import HAND_TUNED, SIM_EXAMPLE, default_path, default_text

ROOT = Path(__file__).resolve().parent.parent


def strict_loads(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity (as JavaScript's JSON.parse does)."""

    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    p = build_parser()
    return next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices


def _json_of(capsys, argv, ok=(0,)):
    rc = main(argv)
    out = capsys.readouterr().out
    assert rc in ok, (argv, rc, out)
    return strict_loads(out)


def test_strict_parser_refuses_nan():
    with pytest.raises(ValueError):
        strict_loads('{"a": NaN}')
    with pytest.raises(ValueError):
        strict_loads('[-Infinity]')


def test_every_json_output_is_standard_json(tmp_path, capsys):
    """Every subcommand that has --json, on a tiny batch, parsed with a strict parser."""
    with_json = {name for name, sp in _subcommands().items()
                 if any("--json" in a.option_strings for a in sp._actions)}
    seen = set()

    def run(argv, ok=(0,)):
        seen.add(argv[0])
        return _json_of(capsys, argv, ok)

    # the throws (with frames) are ingested, compacted, re-estimated and relabelled; the probes go
    # into a dataset of their own, fitted from their observer states: re-estimating 480 probe
    # episodes took 200-450 s of this test and printed nothing the throws' estimate does not
    rec, probes, ds, pds = tmp_path / "rec", tmp_path / "probes", tmp_path / "ds", tmp_path / "pds"
    throws = run(["simulate", "--episodes", "2", "--seed", "3", "--per-file", "1", "--out", str(rec), "--json"])
    assert throws["episodes"] == 2
    # juggle probes never come to rest: the median time to rest is missing -> null, not NaN
    jug = run(["simulate", "--probe", "juggle", "--episodes", "2", "--seed", "1", "--out", str(probes / "juggle"),
               "--no-frames", "--json"])
    assert jug["outcomes"]["success"] == 0 and jug["median_time_to_rest_s"] is None
    for b, n in (("palm", 160), ("catch", 320)):
        run(["simulate", "--probe", b, "--episodes", str(n), "--seed", "4", "--out", str(probes / b),
             "--no-frames", "--per-file", "80", "--workers", "2", "--json"])
    first = sorted(rec.glob("*.mcap"))[0]
    info = run(["info", str(first), "--json"])
    assert info["episodes"]
    ing = run(["ingest", str(rec), "--out", str(ds), "--json"])
    assert ing["ingested"] == ing["files"] == 2
    comp = run(["compact", str(ds), "--json"])  # the stages below read the compacted dataset
    assert comp["runs"] == ing["ingested"] and comp["files_after"] < comp["files_before"]
    est = run(["estimate", str(ds), "--json"])
    rel = run(["relabel", str(ds), "--json"])
    assert est["done"] == rel["done"] == 2 and not est["failed"] and not rel["failed"]
    ping = run(["ingest", str(probes), "--out", str(pds), "--json"])
    assert ping["ingested"] == ping["files"] == 7
    fitted = tmp_path / "th.json"
    fit = run(["fit", str(pds), "--out", str(fitted), "--target", "0.8", "--bootstrap", "10", "--json"])
    assert set(fit["thresholds"]) == {"k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"}
    from ingest.stages.fit import FIT_STEPS, fit_dataset
    from pipeline.fit import FitConfig

    ticks = []  # what the CLI's progress bar is given: one tick per step, FIT_STEPS in all
    again = fit_dataset(pds, tmp_path / "th2.json", FitConfig(target=0.8, bootstrap=10), progress=ticks.append)
    assert ticks == [1] * FIT_STEPS and again["thresholds"] == fit["thresholds"]
    with default_path(HAND_TUNED) as hand:
        ev = run(["evaluate", "--thresholds", str(hand), "--vs", str(hand), "--episodes", "2", "--seed", "5",
                  "--out", str(tmp_path / "ev"), "--no-frames", "--json"])
    assert ev["paired"]["a_only_success"] == ev["paired"]["b_only_success"] == 0
    strict_loads((tmp_path / "ev" / "evaluation.json").read_text())
    rep = run(["report", str(ds), "--out", str(tmp_path / "report"), "--fit", str(fitted), "--traces", "2", "--json"])
    assert Path(rep["index"]).is_file()
    strict_loads((tmp_path / "report" / "summary.json").read_text())
    view = run(["view", str(first), "--dataset", str(ds), "--out", str(tmp_path / "v.rrd"), "--json"])
    assert Path(view["path"]).is_file()
    fixtures = Path(__file__).resolve().parent.parent / "fixtures"
    dep = run(["deploy", "--deployment", str(fixtures / "deployment_cup.json"), "--config",
               str(fixtures / "workspace_cup.toml"), "--trials", "1", "--throws", "1", "--seed", "2", "--out",
               str(tmp_path / "deploy"), "--json"])
    assert dep["trials"] == dep["ran"] == 1 and (tmp_path / "deploy" / "deployment.json").is_file()
    warm = run(["warmup", "--json"])
    assert warm["kernels_compiled"] >= 0
    assert seen == with_json, f"subcommands with --json not covered here: {sorted(with_json - seen)}"


def test_no_abbreviated_flags_and_close_match_suggestions(tmp_path, capsys):
    for argv, hint in ((["simulate", "--episode", "2", "--seed", "1", "--out", str(tmp_path / "x")],
                        "--episode: did you mean --episodes?"),
                       (["simulate", "--episodes", "2", "--seed", "1", "--out", str(tmp_path / "x"), "--no-frame"],
                        "--no-frame: did you mean --no-frames?"),
                       (["simulat", "--episodes", "2"], "did you mean 'simulate'?"),
                       (["simulate", "--probe", "jugle", "--episodes", "1", "--seed", "1", "--out", "x"],
                        "did you mean 'juggle'?"),
                       (["ingest", str(tmp_path), "--out", str(tmp_path / "d"), "--wrkers", "2"],
                        "--wrkers: did you mean --workers?")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert hint in err, (argv, err)
        if argv[0] != "simulat":  # the subcommand's own usage, not the top-level one
            assert f"usage: dpp {argv[0]}" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "d").exists()


def test_help_texts_have_no_literal_percent_escapes(capsys):
    for name, sp in _subcommands().items():
        text = sp.format_help()
        assert "%%" not in text, name
    assert "95 %" in _subcommands()["simulate"].format_help()


def test_argument_errors_come_before_file_errors(tmp_path, capsys):
    rc = main(["simulate", "--episodes", "0", "--seed", "1", "--out", str(tmp_path / "o"),
               "--thresholds", str(tmp_path / "missing.json"), "--config", str(tmp_path / "missing.toml")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--episodes: expected at least 1, got 0" in err and "missing" not in err
    rc = main(["simulate", "--episodes", "1", "--seed", "1", "--out", str(tmp_path / "o"), "--pokes", "-1",
               "--config", str(tmp_path / "missing.toml")])
    assert rc == 2 and "--pokes" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_failed_ingest_creates_no_dataset(tmp_path, capsys):
    out = tmp_path / "X"
    assert main(["ingest", str(tmp_path / "nonexistent"), "--out", str(out)]) == 1
    assert "no such file or directory" in capsys.readouterr().err
    assert not out.exists()


def test_failed_ingest_with_an_unusable_executor_creates_no_dataset(tmp_path, capsys, monkeypatch):
    """An executor refused before any work (here: Ray made unimportable) leaves no dataset."""
    rec = tmp_path / "rec"
    assert main(["simulate", "--episodes", "1", "--seed", "1", "--out", str(rec), "--no-frames", "--quiet"]) == 0
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    out = tmp_path / "X"
    assert main(["ingest", str(rec), "--out", str(out), "--executor", "ray", "--quiet"]) == 2
    assert "Ray is not installed" in capsys.readouterr().err
    assert not out.exists()


def test_packaged_defaults_are_the_fixtures_and_load():
    from pipeline.controller import load_thresholds
    from pipeline.params import config_from_toml

    for name in (HAND_TUNED, SIM_EXAMPLE):
        fixture = ROOT / "fixtures" / name
        assert fixture.read_text(encoding="utf-8") == default_text(name)
        # one copy: the fixture is a link to the package's file
        with default_path(name) as p:
            assert fixture.resolve() == p.resolve()
    load_thresholds(default_text(HAND_TUNED))
    config_from_toml(default_text(SIM_EXAMPLE), source=SIM_EXAMPLE)


def _names(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def test_resume_after_sigkill_is_byte_identical(tmp_path, capsys):
    args = ["--episodes", "8", "--seed", "11", "--per-file", "1", "--quiet"]
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert main(["simulate", *args, "--out", str(ref), "--json"]) == 0
    full = strict_loads(capsys.readouterr().out)
    proc = subprocess.Popen([sys.executable, "-m", "dpp.cli", "simulate", *args, "--out", str(cut)],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    killed_at = None
    while time.monotonic() < deadline and proc.poll() is None:
        done = list(cut.glob("*.mcap")) if cut.exists() else []
        partial = list(cut.glob("*.mcap.partial")) if cut.exists() else []
        if len(done) >= 2 and partial:
            os.kill(proc.pid, signal.SIGKILL)
            killed_at = (len(done), len(partial))
            break
        time.sleep(0.005)
    proc.wait(timeout=60)
    assert killed_at is not None, f"the sweep ended before it could be killed: {proc.stderr.read()!r}"
    assert proc.returncode == -signal.SIGKILL
    names = _names(cut)
    assert any(n.endswith(".partial") for n in names) and len(names) - 1 < 8, names
    kept = {p.name: p.stat().st_mtime_ns for p in cut.glob("*.mcap")}

    # without --resume the folder is refused; a resume with other arguments too
    assert main(["simulate", *args, "--out", str(cut)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["simulate", "--episodes", "8", "--seed", "12", "--per-file", "1", "--quiet", "--resume",
                 "--out", str(cut)]) == 2
    assert "not part of this batch" in capsys.readouterr().err

    assert main(["simulate", *args, "--out", str(cut), "--resume", "--json"]) == 0
    res = strict_loads(capsys.readouterr().out)
    assert res["resumed_files"] == len(kept) and res["episodes"] == 8
    assert _names(cut) == _names(ref)  # no .partial left
    for p in sorted(ref.iterdir()):
        assert (cut / p.name).read_bytes() == p.read_bytes(), p.name
    for name, mtime in kept.items():  # the complete files were kept, not rewritten
        assert (cut / name).stat().st_mtime_ns == mtime
    # the summary counts the kept files' episodes as the uninterrupted run does
    for k in ("outcomes", "success_rate", "success_interval", "median_time_to_rest_s"):
        assert res[k] == full[k], k
    assert res["simulated_s"] == pytest.approx(full["simulated_s"], abs=1e-6)


@pytest.mark.parametrize("rig", [["--config", "fixtures/workspace_window.toml", "--pokes", "1.0"],
                                 ["--config", "fixtures/sim_contain.toml", "--deployment",
                                  "dpp/defaults/deployment_contain_fitted.json"]],
                         ids=["window-pokes", "contain-fitted"])
def test_an_episode_resumed_on_its_own_gives_the_same_bytes(tmp_path, capsys, rig):
    """No-frames runs of rigs other than the default (obstacles and pokes; the containment
    rig with its fitted deployment, the writer thread on): an episode resumed on its own
    (its file deleted, the others kept), and one resumed without the episode before it,
    gives the file of the uninterrupted run, so no state (scratch, caches, the writer)
    carries from one episode to the next."""
    root = Path(__file__).resolve().parent.parent
    rig = [str(root / a) if a.startswith(("fixtures/", "dpp/")) else a for a in rig]
    args = ["--episodes", "4", "--seed", "1711", "--per-file", "1", "--no-frames", "--quiet", *rig]
    ref = tmp_path / "ref"
    assert main(["simulate", *args, "--out", str(ref)]) == 0
    files = sorted(p.name for p in ref.glob("*.mcap"))
    assert len(files) == 4
    for cut, drop in (("second", [1]), ("last-alone", [0, 1, 3])):
        out = tmp_path / cut
        out.mkdir()
        for k, name in enumerate(files):
            if k not in drop:
                (out / name).write_bytes((ref / name).read_bytes())
        assert main(["simulate", *args, "--out", str(out), "--resume"]) == 0
        for name in files:
            assert (out / name).read_bytes() == (ref / name).read_bytes(), (cut, name)
    capsys.readouterr()


def test_resume_refuses_a_file_recorded_with_other_thresholds(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["simulate", "--episodes", "2", "--seed", "1", "--per-file", "1", "--out", str(out),
                 "--no-frames", "--quiet"]) == 0
    other = tmp_path / "other.json"
    doc = json.loads(default_text(HAND_TUNED))
    doc["thresholds"]["k1_jpkg"] *= 1.1
    other.write_text(json.dumps(doc))
    (out / "sim-s1-e000001.mcap").unlink()
    assert main(["simulate", "--episodes", "2", "--seed", "1", "--per-file", "1", "--out", str(out),
                 "--no-frames", "--quiet", "--resume", "--thresholds", str(other)]) == 2
    err = capsys.readouterr().err
    assert "sim-s1-e000000.mcap was recorded with another thresholds" in err
    assert not (out / "sim-s1-e000001.mcap").exists()


def test_compile_notice_on_a_cold_kernel_and_silence_on_a_cached_one():
    """The numba compile event of one of dpp's functions prints the notice once and marks
    an attached bar; a function of another package is ignored."""
    import io

    import numba

    from dpp import firstrun

    w = firstrun.install(announce=False)  # the process-wide listener (idempotent)
    stream = io.StringIO()
    watch = firstrun.CompileWatch(stream, announce=True)
    saved = firstrun._WATCH
    firstrun._WATCH = watch  # route this test's events to a watch of our own
    try:
        def double(x):
            return 2 * x

        double.__module__ = "pipeline._test_firstrun"
        other = numba.njit(lambda x: x + 1)
        bar = firstrun.progress_bar(3, "test", "ep", disable=True)
        watch._bars.append(bar)
        assert numba.njit(double)(21) == 42
        assert other(1) == 2
        bar.close()
    finally:
        firstrun._WATCH = saved
    assert watch.compiled == 1 and watch.seconds > 0
    assert stream.getvalue().count("first run only") == 1
    assert w is firstrun.install()
