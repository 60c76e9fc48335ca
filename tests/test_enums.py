"""Modes and outcomes are defined once: the IntEnums, the name tuples the recording
contract uses and the plain int constants the compiled code reads agree."""
from ingest.recording import channels as ch
from pipeline import modes, outcomes


def test_mode_enum_matches_the_names_and_the_constants():
    assert [m.name.lower() for m in modes.Mode] == list(modes.MODE_NAMES) == list(ch.MODE_NAMES)
    assert (modes.JUGGLE, modes.CATCH, modes.PALM, modes.HOLD) == (0, 1, 2, 3)
    assert modes.Mode(2) is modes.Mode.PALM and type(modes.PALM) is int


def test_outcome_enum_matches_the_names_and_the_constants():
    assert [o.name.lower() for o in outcomes.Outcome] == list(outcomes.OUTCOMES) == list(ch.OUTCOME_NAMES)
    assert outcomes.Outcome(outcomes.HIT_OBSTACLE).name == "HIT_OBSTACLE"
    assert set(outcomes.LOSS_OUTCOMES) <= set(outcomes.OUTCOMES)
    assert type(outcomes.SUCCESS) is int
