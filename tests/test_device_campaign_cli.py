"""The campaign CLI's cases: every study carries the pulp options to each case (so its cached
records are named and built with them), and a drain without pulp is refused naming the field."""
import pytest

from experiments.device_campaign import SWEEPS, cases
from jaxdem.device.runner import Case
from jaxdem.device.separator import PRODUCTION
import dataclasses
from jaxdem.errors import ConfigError


@pytest.mark.parametrize("study", ["centre", "strength", "sweeps", "cohesion"])
def test_pulp_options_reach_every_case(study):
    todo = cases(study, [5e3], [0, 2], None, "slice-closed", 0.0, 0.0, 0.01068)
    assert todo and all(c.pulp_cohesion == 0.0 and c.pulp_drain == 0.01068 for c in todo)
    assert all(c.name.endswith("_pulp0_drain10.68mm") for c in todo)
    if study == "sweeps":
        assert [(c.speed, c.gap, c.angle) for c in todo[::2]] == SWEEPS and [c.plan for c in todo[:2]] == [0, 2]


def test_without_pulp_options_the_names_are_the_production_models():
    (c,) = cases("centre", [5e3], [1], None, "slice-closed")
    assert c == Case(110.0, 3.0, 5.0, plan=1, flesh_strength=5e3, config="slice-closed")
    assert c.name == "slice-closed_A110_B3_C5_p1_s5000"


def test_a_drain_without_pulp_is_refused_naming_it():
    with pytest.raises(ConfigError, match="pulp_drain"):
        dataclasses.replace(PRODUCTION, pulp_drain=0.01).validate()
