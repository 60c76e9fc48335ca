"""benchmarks/palm_pair.py: the exact McNemar test and a file paired with itself."""

from __future__ import annotations

import os
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import palm_pair  # noqa: E402


def test_exact_mcnemar_is_the_two_sided_binomial_at_one_half():
    assert palm_pair.exact_mcnemar(0, 0) == 1.0
    assert palm_pair.exact_mcnemar(5, 5) == 1.0
    assert palm_pair.exact_mcnemar(0, 6) == pytest.approx(2 / 64)
    assert palm_pair.exact_mcnemar(26, 11) == pytest.approx(0.0201, abs=5e-5)  # README "Palm near rest"
    assert palm_pair.exact_mcnemar(11, 26) == palm_pair.exact_mcnemar(26, 11)


def test_a_file_paired_with_itself_has_no_discordant_probe(capsys):
    path = os.path.join(ROOT, "fixtures", "deployment_contain.json")
    assert palm_pair.main(["--a", path, "--b", path, "--config", os.path.join(ROOT, "fixtures", "sim_contain.toml"),
                           "--probes", "12", "--seed", "3", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "differing by more than 0.01: 0 of" in out
    assert "only A won 0, only B won 0, exact McNemar p = 1" in out
