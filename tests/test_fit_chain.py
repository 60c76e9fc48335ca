"""The chain of a fitted composition: every prepares edge, the handovers, bypassed and
unreachable behaviours (pipeline.composition.chain_report), and the report's drawing of it."""

from pipeline.chain import chain_report
from pipeline.composition import default_behaviours
from pipeline.params import Thresholds
from reports.sections.fits import prepares_block as _prepares_block


def test_hand_tuned_chain_goes_through_catch():
    r = chain_report(default_behaviours(Thresholds()))
    assert r.holds and r.handovers == {"palm": None, "catch": "palm", "juggle": "catch"}
    assert ("juggle", "catch") in r.edges and ("juggle", "palm") not in r.edges
    assert r.sentences()[-1].startswith("the chain holds")


def test_k1_above_juggles_goal_bypasses_catch_and_says_so():
    # the demo's old fit: K1 = 8.10 J/kg above juggle's goal (8.04 J/kg)
    r = chain_report(default_behaviours(Thresholds(8.10, 0.135, 0.42, 11.7)))
    assert ("juggle", "palm") in r.edges and r.handovers["juggle"] == "palm"
    assert r.bypassed == ("catch",) and not r.holds and not r.problems
    text = " ".join(r.sentences())
    assert "juggle -> palm" in text and "catch is bypassed" in text and "the chain holds" not in text


def test_catch_inside_palm_is_unreachable():
    r = chain_report(default_behaviours(Thresholds(9.0, 0.1, 0.3, 8.5)))
    assert "catch" in r.unreachable and "K4=8.5" in r.unreachable["catch"] and "K1=9" in r.unreachable["catch"]
    assert r.bypassed == () and not r.holds


def test_report_draws_the_bypass_and_never_says_the_chain_holds():
    html, warnings = _prepares_block(Thresholds(8.10, 0.135, 0.42, 11.7)._asdict(), "{}", "Fitted")
    assert "catch (bypassed)" in html and "juggle prepares palm" in html.replace(", catch", "")
    assert "The chain holds" not in html and any("catch is bypassed" in w for w in warnings)
    assert "<title>juggle prepares palm</title>" in html
    html, warnings = _prepares_block(Thresholds()._asdict(), "{}", "Hand-tuned")
    assert "The chain holds" in html and warnings == []
