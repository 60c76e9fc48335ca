"""benchmarks/palm_pair.py: the README's p-value from the shared exact McNemar test
(pipeline.stats, tested in tests/test_stats.py), and a file paired with itself."""

from __future__ import annotations

import os
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import palm_pair  # noqa: E402
from pipeline.stats import mcnemar_exact  # noqa: E402


def test_the_readme_p_value_is_the_shared_exact_mcnemar():
    assert palm_pair.mcnemar_exact is mcnemar_exact  # one implementation (review15a: it had its own)
    assert mcnemar_exact(26, 11) == pytest.approx(0.0201, abs=5e-5)  # README "Palm near rest"
    assert mcnemar_exact(11, 26) == mcnemar_exact(26, 11)


def test_a_file_paired_with_itself_has_no_discordant_probe(capsys):
    path = os.path.join(ROOT, "fixtures", "deployment_contain.json")
    assert palm_pair.main(["--a", path, "--b", path, "--config", os.path.join(ROOT, "fixtures", "sim_contain.toml"),
                           "--probes", "12", "--seed", "3", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "differing by more than 0.01: 0 of" in out
    assert "only A won 0, only B won 0, exact McNemar p = 1" in out


def test_config_b_runs_b_in_its_own_rig(capsys):
    """The same file in the rig and in the rig without pokes (--config-b; since session 17 the rig also
    has poke detection in contact, which sim_contain_nopokes.toml has not), the same 40 draws:
    B's run is the other rig's (it differs from A's somewhere: without pokes B wins probes A
    loses), and the header names both rigs."""
    path = os.path.join(ROOT, "fixtures", "deployment_contain.json")
    rig, nopokes = (os.path.join(ROOT, "fixtures", f) for f in ("sim_contain.toml", "sim_contain_nopokes.toml"))
    assert palm_pair.main(["--a", path, "--b", path, "--config", rig, "--config-b", nopokes, "--probes", "40",
                           "--seed", "3", "--box", "inf", "inf", "inf", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert f"(A in {rig}, B in {nopokes})" in out
    won_b = int(out.split("only B won ")[1].split(",")[0])
    assert won_b > 0
