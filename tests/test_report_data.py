"""Test data for the report and Rerun tests (helpers only, no tests here).

``make_dataset(root)`` simulates a small batch (no-frames and JPEG-frames recordings),
ingests it, and adds the derived tables the offline stages would write (``states`` from
the truth plus noise, ``relabel`` from the online modes with injected disagreements,
``invocations`` labelled by pipeline.invocations), a fitted thresholds file and a
closed-loop evaluation, so that every report section has its input.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from dpp.cli import main

XSS = ("<script>alert(1)</script>", '"><img src=x onerror=alert(1)>', "</script><script>alert(2)</script>")


def run_cli(argv: list[str]) -> None:
    rc = main(argv)
    assert rc == 0, (argv, rc)


def make_recordings(root: Path) -> dict[str, Path]:
    run_cli(["simulate", "--episodes", "8", "--seed", "3", "--out", str(root / "nf"), "--no-frames", "--quiet",
             "--per-file", "4"])
    run_cli(["simulate", "--episodes", "2", "--seed", "5", "--out", str(root / "fr"), "--quiet", "--per-file", "2"])
    return {"nf": root / "nf", "fr": root / "fr"}


def add_derived(ds_path: Path) -> None:
    from ingest.dataset import Dataset
    from pipeline.invocations import label_invocations
    from pipeline.params import Thresholds

    ds = Dataset(ds_path)
    rng = np.random.default_rng(0)
    truth = ds.load("truth")
    st = truth[["run_id", "episode", "t_ns", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]].copy()
    for c in ("x_m", "y_m", "z_m"):
        st[c] = st[c] + rng.normal(0, 0.002, len(st))
    for c in ("vx_mps", "vy_mps", "vz_mps"):
        st[c] = st[c] + rng.normal(0, 0.01, len(st))
    st["epoch"] = 0
    st["epoch_kind"] = "flight"
    ds.write_derived("states", st, {"inputs": {"tables": ["truth"]}, "parameters": {"noise": "test"}})
    modes = ds.load("modes").sort_values(["run_id", "episode", "t_ns"], kind="stable").reset_index(drop=True)
    # a relabel table with the columns of pipeline/relabel.py: the online modes with
    # injected disagreements: the first two samples after every third online switch
    # (latency), and in each run one switch between behaviours held back for 10 samples
    # (a spurious online switch, observer error)
    online = modes["mode"].to_numpy(np.int64)
    relab = online.copy()
    cause = np.array([""] * len(modes), dtype=object)
    ep_ = modes["episode"].to_numpy()
    run_ = modes["run_id"].to_numpy()
    sw = np.flatnonzero(np.r_[False, (online[1:] != online[:-1]) & (ep_[1:] == ep_[:-1]) & (run_[1:] == run_[:-1])])
    for k, i in enumerate(sw):
        if k % 3 == 0:
            for j in (i, i + 1):
                if j < len(relab) and ep_[j] == ep_[i] and run_[j] == run_[i]:
                    relab[j], cause[j] = online[i - 1], "latency"
    for rid in dict.fromkeys(run_):
        cand = [i for i in sw if run_[i] == rid and online[i] != 3 and online[i - 1] != 3]
        if cand:
            i = cand[0]
            j = i
            while j < min(i + 10, len(relab)) and ep_[j] == ep_[i] and online[j] == online[i]:
                relab[j], cause[j] = online[i - 1], "observer_error"
                j += 1
    rel = pd.DataFrame({"run_id": run_, "episode": ep_, "t_ns": modes["t_ns"].to_numpy(), "online_mode": online,
                        "relabel_mode": relab, "agree": online == relab, "cause": cause.astype(str),
                        "eta_online_jpkg": modes["eta_jpkg"], "phi_online_m": modes["phi_m"],
                        "kappa_online_mps": modes["kappa_mps"], "eta_jpkg": modes["eta_jpkg"],
                        "phi_m": modes["phi_m"], "kappa_mps": modes["kappa_mps"]})
    from reports.tables import relabel_audit

    audit = relabel_audit(rel)  # the spurious switches by the report's own rule
    rel["online_switch"] = False
    rel.loc[sw, "online_switch"] = True
    sp = rel.merge(audit.spurious_at[["run_id", "episode", "t_ns"]].assign(spurious=True), how="left",
                   on=["run_id", "episode", "t_ns"])["spurious"]
    rel["spurious"] = sp.notna().to_numpy()
    ds.write_derived("relabel", rel, {"inputs": {"tables": ["modes", "states"]}, "parameters": {}})
    eps = ds.episodes()
    inv = label_invocations(modes, st, eps, Thresholds())
    ds.write_derived("invocations", inv, {"inputs": {"tables": ["modes", "states"]}, "parameters": {}})


def fit_file(path: Path) -> Path:
    from pipeline.controller import dump_thresholds
    from pipeline.params import Thresholds

    text = dump_thresholds(Thresholds(1.4, 0.07, 0.3, 8.5), {
        "intervals": {"k1_jpkg": [1.2, 1.6], "k2_m": [0.05, 0.08], "k3_mps": [0.2, 0.35], "k4_jpkg": [7.5, 9.0]},
        "evidence": {"target": 0.9, "confidence": 0.95, "runs": 3,
                     "palm": {"inside": 40, "successes": 39, "lower_bound": 0.92},
                     "catch": {"inside": 55, "successes": 53, "lower_bound": 0.91}},
        "dpp_version": "0.1.0", "note": "test fit"})
    path.write_text(text)
    return path


def evaluation_file(root: Path) -> Path:
    from ingest.stages.evaluate import evaluate
    from pipeline.params import SimConfig

    hand = Path(__file__).resolve().parent.parent / "fixtures" / "thresholds_hand_tuned.json"
    fitted = fit_file(root / "fitted_for_eval.json")
    res = evaluate(fitted, hand, root / "eval", 4, 11, SimConfig(frames=False))
    return Path(res["path"])


def make_dataset(root: Path, derived: bool = True) -> dict[str, Path]:
    rec = make_recordings(root)
    run_cli(["ingest", str(rec["nf"]), str(rec["fr"]), "--out", str(root / "ds"), "--quiet"])
    if derived:
        add_derived(root / "ds")
    out = {"ds": root / "ds", **rec}
    out["fit"] = fit_file(root / "thresholds.json")
    out["eval"] = evaluation_file(root)
    return out


def make_xss_recording(root: Path) -> Path:
    """A short recording made with the Recorder whose file name, metadata, configuration and
    metadata record names carry HTML and script."""
    from ingest.recording.recorder import Recorder, RunMetadata

    d = root / "xss"
    d.mkdir(parents=True, exist_ok=True)
    path = d / '"><img src=x onerror=alert(1)>.mcap'
    md = RunMetadata(source="sim", software_version=XSS[0], seed="1", created_by=XSS[0] + XSS[1],
                     config_json=json.dumps({"note": XSS[2], "deployment": {"goal_x_m": 0.6}}),
                     thresholds_json=json.dumps({"format": "dpp.thresholds", "version": 1, "note": XSS[1],
                                                 "thresholds": {"k1_jpkg": 1.5, "k2_m": 0.06, "k3_mps": 0.25,
                                                                "k4_jpkg": 9.0}}))
    cal = {"width": 320, "height": 240, "K": [180, 0, 159.5, 0, 180, 119.5, 0, 0, 1],
           "P": [180, 0, 159.5, 0, 0, 180, 119.5, 0, 0, 0, 1, 0]}
    with Recorder.open(path, md, {"left": cal, "right": cal},
                       extra_metadata={XSS[0]: {XSS[1]: XSS[2]}}) as r:
        r.episode_start(0, 0, seed=1, pos_m=[0.6, 0, 0.5], vel_mps=[0, 0, 0])
        for i in range(60):
            t = i * 16_666_667
            z = 0.5 - 0.5 * 9.81 * (i / 60) ** 2
            r.ball_state("/observer/state", 0, t, [0.6, 0, z], [0, 0, -9.81 * i / 60], [1e-4] * 6, True, False)
            r.ball_state("/truth/state", 0, t, [0.6, 0, z], [0, 0, -9.81 * i / 60], [0.0] * 6, True, False)
            r.mode(0, t, 0 if i < 30 else 1, 5.0, 0.01, 0.0, thresholds_version=XSS[0], k1_jpkg=1.5, k2_m=0.06,
                   k3_mps=0.25, k4_jpkg=9.0)
            r.joint_state(0, t, [0, 0.1, 0], [0, 0.1, 0], [0, 0, 0], [0, 0, 0])
            for cam in ("left", "right"):
                r.blob(cam, 0, t, [160, 120], 10.0, True, [160, 120], 16.0)
        r.impact("/mic/impacts", 0, 500_000_000, 0.5)
        r.episode_end(0, 1_000_000_000, "dropped")
    return path


def chromium() -> str:
    """Path of a Chromium for the browser tests, installing Debian's package when missing
    (as root, with apt-get; serialised by a file lock so parallel workers install once)."""
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    if exe:
        return exe
    import fcntl

    import tempfile

    with open(os.path.join(tempfile.gettempdir(), "dpp-chromium-install.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if os.path.exists("/usr/bin/chromium"):
            return "/usr/bin/chromium"
        if os.geteuid() != 0 or not shutil.which("apt-get"):
            raise RuntimeError("the browser tests need Chromium: install Debian's chromium package "
                               "(apt-get install chromium) or run the tests as root so they install it")
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        for cmd in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "chromium"]):
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
            if p.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr[-2000:]}")
    return "/usr/bin/chromium"


BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-default-apps", "--disable-extensions"]


def python() -> str:
    return sys.executable


__all__ = ["BROWSER_ARGS", "XSS", "add_derived", "chromium", "evaluation_file", "fit_file", "make_dataset",
           "make_recordings", "make_xss_recording", "run_cli"]
