"""The campaign CLI's cases: every study carries the pulp options to each case (so its cached
records are named and built with them), and a drain without pulp is refused naming the field."""
import pytest

from experiments.device_campaign import SWEEPS, cases
from jaxdem.device.runner import Case
from jaxdem.device.separator import PRODUCTION
import dataclasses
from jaxdem.errors import ConfigError


@pytest.mark.parametrize("study", ["centre", "strength", "sweeps", "cohesion", "table8"])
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


def test_table8_study_is_the_twelve_non_centre_box_behnken_points_in_table_order():
    """Table 8 runs 1-12 in natural units: run 1 is (70, 1, 5), run 2 (150, 1, 5), run 12 (110, 5, 10);
    every point has exactly two factors off the centre (Box-Behnken), each pair of factors at its
    four corners once."""
    import itertools

    from experiments.device_campaign import table8_points
    pts = table8_points()
    assert len(pts) == 12 and pts[0] == (70.0, 1.0, 5.0) and pts[1] == (150.0, 1.0, 5.0) and pts[11] == (110.0, 5.0, 10.0)
    centre = (110.0, 3.0, 5.0)
    for p in pts:
        assert sum(a != b for a, b in zip(p, centre)) == 2
    for i, j in itertools.combinations(range(3), 2):
        corners = {(p[i], p[j]) for p in pts if p[3 - i - j] == centre[3 - i - j]}
        assert len(corners) == 4
    todo = cases("table8", [5e3], [0, 1], None, "slice-closed", None, 0.0, 0.01068)
    assert len(todo) == 24 and [c.plan for c in todo[:12]] == [0] * 12  # plan 0 of every point first


def test_points_study_runs_the_given_designs_and_refuses_a_point_outside_the_ranges():
    from experiments.device_campaign import parse_points
    pts = parse_points("117.53,5,10; 70,5,2.457")
    assert pts == [(117.53, 5.0, 10.0), (70.0, 5.0, 2.457)]
    todo = cases("points", [5e3], [0, 1], None, "slice-closed", points=pts)
    assert [(c.speed, c.gap, c.angle, c.plan) for c in todo] == [(117.53, 5.0, 10.0, 0), (70.0, 5.0, 2.457, 0),
                                                                (117.53, 5.0, 10.0, 1), (70.0, 5.0, 2.457, 1)]
    with pytest.raises(SystemExit, match=r"--points: A = 160 outside \[70, 150\]"):
        parse_points("160,3,5")
    with pytest.raises(SystemExit, match="three numbers"):
        parse_points("110,3")
