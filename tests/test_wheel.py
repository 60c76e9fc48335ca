"""The installed tool: the sdist is built from the checkout, the wheel from the sdist, the
wheel installed into a fresh virtual environment, and the pipeline run by that
environment's ``dpp`` from a temporary folder outside the checkout.

No network: the wheel is built without build isolation (setuptools comes with the dev
extras) and installed with --no-index --no-deps; its dependencies are the ones make
setup installed, reached through a .pth line naming the checkout venv's site-packages
(a plain path line: the checkout's editable-install hook there is not run, so dpp,
pipeline, ingest and reports can only come from the wheel; the test checks where they
were imported from). The numba kernels the checkout already compiled are copied into
the new install's __pycache__ (numba's cache index is keyed by the source's content, which
the wheel copies byte for byte), as the dependencies are reused rather than downloaded;
the cold compile itself is timed in benchmarks/bench_firstrun.py."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("dpp", "pipeline", "ingest", "reports")


def _run(cmd, cwd, env, timeout=900):
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{cmd}: exit {p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p


def _source_snapshot(dst: Path) -> Path:
    """A copy of the checkout's source files (tracked and untracked-but-not-ignored, as git
    lists them; outside git every file but the venv, caches and outputs) to build the sdist
    from: the build stages its release tree in the folder it runs in, and the tests running
    beside this one (pytest -n) create and remove temporary files in the checkout, which a
    build there could list and then not find."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, check=True).stdout
        names = [n for n in out.decode().split("\0") if n]
    except (OSError, subprocess.CalledProcessError):
        skip = {".venv", ".git", ".cache", "demo-out", "__pycache__", "build", "dist"}
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                 if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]
    for name in names:
        (dst / name).parent.mkdir(parents=True, exist_ok=True)
        try:
            shutil.copy2(ROOT / name, dst / name)
        except (FileNotFoundError, IsADirectoryError):
            pass  # a temporary file of a test running beside this one, gone already
    return dst


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    # sdist from (a snapshot of) the checkout, then the wheel from the sdist (the sdist holds
    # what a build needs)
    src = _source_snapshot(tmp / "src")
    sdist_dir = tmp / "sdist"
    code = f"from setuptools import build_meta as b; print(b.build_sdist({str(sdist_dir)!r}))"
    sdist = sdist_dir / _run([sys.executable, "-c", code], src, env).stdout.strip().splitlines()[-1]
    with tarfile.open(sdist) as t:
        names = t.getnames()
    top = names[0].split("/")[0]
    for need in ("LICENSE", "pyproject.toml", "dpp/defaults/thresholds_hand_tuned.json", "fixtures/sim_example.toml",
                 "ingest/recording/schemas/dpp.proto", "reports/assets/report.js", "tests/test_wheel.py"):
        assert f"{top}/{need}" in names, need
    wheelhouse = tmp / "wheelhouse"
    build = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                  "-w", str(wheelhouse), str(sdist)], tmp, env)
    assert "warning" not in build.stderr.lower(), build.stderr
    wheel = next(wheelhouse.glob("dpp-*.whl"))
    # a fresh venv; dependencies from the checkout venv's site-packages via a .pth path line
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, env)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp,
                     env).stdout.strip())
    (site / "zz-checkout-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", str(wheel)], tmp, env)
    # reuse the kernels the checkout compiled (see the module docstring), from every __pycache__
    # of the packages: when only the top folders' were copied, pipeline/reestimate's and
    # ingest/recording's kernels compiled afresh in the new install (~100 s of this test)
    for pkg in PACKAGES:
        for src in sorted((ROOT / pkg).rglob("__pycache__")):
            dst = site / src.relative_to(ROOT)
            if not dst.parent.is_dir():
                continue  # a folder the wheel does not install
            dst.mkdir(exist_ok=True)
            for f in src.iterdir():
                if f.suffix in (".nbi", ".nbc"):
                    shutil.copy2(f, dst / f.name)
    env = dict(env, PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    work = tmp / "work"
    work.mkdir()
    return {"venv": venv, "py": py, "site": site, "env": env, "work": work}


def test_the_installed_package_comes_from_the_wheel(installed):
    code = "import json, dpp, pipeline, ingest, reports; print(json.dumps({m.__name__: m.__file__ for m in " \
           "(dpp, pipeline, ingest, reports)}))"
    where = json.loads(_run([str(installed["py"]), "-c", code], installed["work"], installed["env"]).stdout)
    for name, path in where.items():
        assert Path(path).resolve().is_relative_to(installed["site"].resolve()), (name, path)
        assert not Path(path).resolve().is_relative_to(ROOT), (name, path)


def test_pipeline_runs_from_the_wheel_outside_the_checkout(installed):
    env, w = installed["env"], installed["work"]
    dpp = str(installed["venv"] / "bin" / "dpp")

    def run(*args, **kw):
        return _run([dpp, *args], w, env, **kw)

    assert run("--version").stdout.strip() == "dpp 0.1.0"
    # the default thresholds come from the package: no --thresholds, no fixtures/ around
    s = json.loads(run("simulate", "--episodes", "2", "--seed", "1", "--out", "rec", "--per-file", "1", "--json").stdout)
    assert s["episodes"] == 2 and len(list((w / "rec").glob("*.mcap"))) == 2
    for b, n in (("palm", 160), ("catch", 320)):
        run("simulate", "--probe", b, "--episodes", str(n), "--seed", "4", "--out", f"probes/{b}", "--no-frames",
            "--per-file", "80", "--workers", "2", "--quiet")
    assert len(list((w / "probes").rglob("*.mcap"))) == 6
    first = sorted((w / "rec").glob("*.mcap"))[0]
    info = json.loads(run("info", str(first), "--json").stdout)
    assert info["complete"] and len(info["episodes"]) == 1
    # the throws (with frames) are re-estimated and relabelled; the probes, fitted from their
    # observer states, keep the test short on a loaded machine
    ing = json.loads(run("ingest", "rec", "--out", "ds", "--json").stdout)
    assert ing["ingested"] == 2 and not ing["failed"]
    ing = json.loads(run("ingest", "probes", "--out", "probe-ds", "--json").stdout)
    assert ing["ingested"] == 6 and not ing["failed"]
    est = json.loads(run("estimate", "ds", "--json").stdout)
    assert est["done"] == 2 and not est["failed"] and est["frames"] > 0
    rel = json.loads(run("relabel", "ds", "--json").stdout)
    assert rel["done"] == 2 and not rel["failed"]
    assert len(list((w / "ds" / "derived" / "states").glob("*.parquet"))) == 2
    assert len(list((w / "ds" / "derived" / "relabel").glob("*.parquet"))) == 2
    fit = json.loads(run("fit", "probe-ds", "--out", "th.json", "--target", "0.8", "--bootstrap", "10",
                         "--json").stdout)
    doc = json.loads((w / "th.json").read_text())
    assert doc["thresholds"] == fit["thresholds"] and doc["format"] == "dpp.thresholds"
    rep = json.loads(run("report", "ds", "--out", "report", "--fit", "th.json", "--traces", "2", "--json").stdout)
    assert (w / "report" / "index.html").stat().st_size > 10_000
    for asset in ("plotly-cartesian.min.js", "report.js", "report.css"):  # package data of reports.assets
        assert (w / "report" / "assets" / asset).stat().st_size > 0
    assert rep["n_episodes"] == 2
    view = json.loads(run("view", str(first), "--dataset", "ds", "--out", "v.rrd", "--json").stdout)
    assert (w / "v.rrd").stat().st_size > 100_000 and view["frames"]
    # ROS 2: the dpp_msgs definitions and the example topic map are package data
    exp = json.loads(run("export", "ros2", str(first), "--out", "bag", "--json").stdout)
    assert exp["messages"]["/dpp/observer/state"] > 0
    code = "from dpp.resources import default_text; print(default_text('ros2_map.toml'), end='')"
    (w / "map.toml").write_text(_run([str(installed["py"]), "-c", code], w, env).stdout)
    ing = json.loads(run("ingest", "--map", "map.toml", "bag", "--out", "ros-ds", "--json").stdout)
    assert ing["ingested"] == 1 and not ing["failed"]
    est = json.loads(run("estimate", "ros-ds", "--json").stdout)
    assert est["done"] == 1 and est["frames"] > 0
    # the demo finds its default thresholds in the package too
    demo_help = _run([str(installed["py"]), "-m", "dpp.demo", "--help"], w, env).stdout
    assert "--probes" in demo_help
    code = ("from dpp.resources import HAND_TUNED, default_path\n"
            "with default_path(HAND_TUNED) as p: print(p.is_file())")
    assert _run([str(installed["py"]), "-c", code], w, env).stdout.strip() == "True"
    # nothing was written into the checkout or next to it
    assert not any((w / n).exists() for n in ("fixtures", "pyproject.toml"))
