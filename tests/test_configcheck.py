"""Stage configurations are validated declaratively (pipeline.configcheck): every field of
every configuration refuses NaN, a bool for a number and values outside its declared
range, with a message that names the field and the value; the defaults pass."""
import dataclasses
import math

import pytest

from pipeline.configcheck import Range, check
from pipeline.errors import DppError
from pipeline.fit import FitConfig
from pipeline.invocations import LabelConfig
from pipeline.reestimate import EstimateConfig, EstimateError
from pipeline.relabel import RelabelConfig

CONFIGS = [FitConfig, LabelConfig, EstimateConfig, RelabelConfig]


def _outside(r: Range) -> list[float]:
    out = []
    if r.lo != -math.inf:
        out.append(r.lo if r.open_lo else r.lo - (1 if r.integer else 1e-9))
    if r.hi != math.inf:
        out.append(r.hi if r.open_hi else r.hi + (1 if r.integer else 1e-9))
    return out


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_field_refuses_bad_values_naming_itself(cls):
    cls()  # the defaults are valid
    for f in dataclasses.fields(cls):
        if f.type in ("bool", bool):
            continue
        r = cls.RANGES.get(f.name, Range())
        bad = [math.nan, math.inf, True, "1"] + _outside(r) + ([2.5] if r.integer and r.holds(2.5) else [])
        for v in bad:
            with pytest.raises(DppError) as e:
                cls(**{f.name: v})
            assert f.name in str(e.value) and repr(v) in str(e.value), (cls.__name__, f.name, v, str(e.value))


def test_ranges_name_fields_and_say_what_is_allowed():
    @dataclasses.dataclass(frozen=True)
    class C:
        RANGES = {"nope": Range(0, 1)}
        x: float = 0.5

    with pytest.raises(TypeError, match="nope"):
        check(C())
    assert Range(0, 1, open_lo=True).text() == "a number in (0, 1]"
    assert Range(3, integer=True).text() == "an integer >= 3"


def test_estimate_config_checks_the_fields_that_depend_on_each_other():
    with pytest.raises(EstimateError, match=r"blade_s_max_m: expected a number > blade_s_min_m \(0.5\), got 0.4"):
        EstimateConfig(blade_s_min_m=0.5, blade_s_max_m=0.4)
    with pytest.raises(EstimateError, match="support_bridge_s: expected a number >= support_measured_s"):
        EstimateConfig(support_measured_s=0.2, support_bridge_s=0.1)
